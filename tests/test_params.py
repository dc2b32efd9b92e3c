"""Robot and cell configuration: defaults, loading, validation messages, PCS frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agebot_core import Cell, ConfigError, Frame, RobotParams, x_from_mcs, x_to_mcs
from agebot_core.params import DEFAULT_PARAMS
from server.bus.config import load_cell_config, load_robot_config, read_yaml


def test_default_robot_file_matches_the_core_defaults() -> None:
    p, raw = load_robot_config()
    for name in ("L1", "L2", "L3", "L4", "L5", "a1", "a2", "l", "v", "psi"):
        assert getattr(p, name) == pytest.approx(getattr(DEFAULT_PARAMS, name), abs=1e-12)
    np.testing.assert_allclose(p.max_velocity, DEFAULT_PARAMS.max_velocity, rtol=1e-6)
    np.testing.assert_allclose(p.max_jerk, DEFAULT_PARAMS.max_jerk, rtol=1e-6)
    np.testing.assert_allclose(p.min_position, DEFAULT_PARAMS.min_position, rtol=1e-9)
    assert p.tcp_max_velocity == pytest.approx(1.0)
    assert "axes" in raw


@pytest.mark.parametrize(("config", "message"), [
    ({"geometry": {"L2": -5}}, r"L2 = -0\.005 must be a positive"),
    ({"geometry": {"L9": 5}}, r"geometry\.L9: unknown parameter"),
    ({"geometry": {"L2": "long"}}, r"geometry\.L2 = 'long' must be a number"),
    ({"geometry": {"v": float("nan")}}, r"geometry\.v = nan must be finite"),
    ({"axes": {"th2": {"min": 10, "max": -10}}}, r"axes\.th2\.min_position = .* must be below"),
    ({"axes": {"th2": {"max_velocity": 0}}}, r"axes\.th2\.max_velocity = 0\.0 must be > 0"),
    ({"axes": {"th9": {}}}, r"axes\.th9: unknown axis"),
    ({"units": {"length": "m", "angle": "deg"}}, r"units = .*only"),
    ({"colour": "red"}, r"unknown key 'colour'"),
    ({"tool": {"z": True}}, r"tool\.z = True must be a number"),
])
def test_bad_robot_config_names_field_and_value(config: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        RobotParams.from_config(config)


def test_bad_config_file_names_the_file(tmp_path) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text("geometry: {L2: -1}\n")
    with pytest.raises(ConfigError, match=r"robot\.yaml: L2 = -0\.001"):
        load_robot_config(bad)
    with pytest.raises(ConfigError, match="No such file"):
        read_yaml(tmp_path / "missing.yaml")


def test_default_cell_frames() -> None:
    cell = load_cell_config()
    assert set(cell.frames) == {"load", "washing", "rinsing", "drying", "unload"}
    np.testing.assert_allclose(cell.frame("washing").origin, (-1.3, 0.9, 1.7), atol=1e-12)
    assert cell.places["washing"].kind == "chamber"
    assert cell.places["load"].kind == "station"
    with pytest.raises(ConfigError, match=r"pcs = 'attic' is not a known frame"):
        cell.frame("attic")


def test_pcs_round_trip_and_translation() -> None:
    washing = load_cell_config().frame("washing")
    x_pcs = np.array([0.1, -0.2, 0.05, 1.5, 0.1, 0.0, -0.2])
    x_mcs = x_to_mcs(x_pcs, washing)
    np.testing.assert_allclose(x_mcs[:3], [-1.2, 0.7, 1.75], atol=1e-12)
    np.testing.assert_allclose(x_mcs[3:], x_pcs[3:], atol=1e-12)
    np.testing.assert_allclose(x_from_mcs(x_mcs, washing), x_pcs, atol=1e-12)


def test_rotated_frame_rotates_the_tcp() -> None:
    from agebot_core.kinematics import tcp_pose

    frame = Frame("tilted", (-1.0, 0.5, 2.0), (0.0, 0.0, math.radians(30.0)))
    x_pcs = np.array([[0.1, -0.2, 0.05, 1.5, 0.1, 0.05, -0.2]] * 2)
    x_mcs = x_to_mcs(x_pcs, frame)
    np.testing.assert_allclose(x_from_mcs(x_mcs, frame), x_pcs, atol=1e-12)
    np.testing.assert_allclose(tcp_pose(x_mcs[0]), frame.matrix @ tcp_pose(x_pcs[0]), atol=1e-12)


def test_bad_cell_config() -> None:
    with pytest.raises(ConfigError, match=r"places\.washing\.x = \[1, 0\] must be \[min, max\]"):
        Cell.from_config({"places": {"washing": {"x": [1, 0], "y": [0, 1], "z": [0, 1]}}})
    with pytest.raises(ConfigError, match=r"places\.w\.kind = 'pool'"):
        Cell.from_config({"places": {"w": {"kind": "pool"}}})
