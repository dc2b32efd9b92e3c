"""Jogs against the real cell's walls: a held jog halts before the wall, says why in the state,
and a jog away from it moves (a real-time cell: controller, seven drive processes, Zenoh)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from cellproc import Cell, wait_for

from agebot_core.checks.collision import CollisionModel
from agebot_core.units import joints_from_display
from server.bus.config import load_cell_config, load_robot_config
from server.client import Agebot, AgebotApiError

P, _ = load_robot_config()
MODEL = CollisionModel.for_cell(load_cell_config(), P)
WALL = "jog halted 10 mm before load entry wall: platform"
ABOVE_ENTRY_WALL = (210.0, 0.0, 80.0, 10.0, 63.6387, 63.6387, 63.6387)
"""Joints [mm, deg] with the wrist over the load station's entry wall, 0.1 m above it."""


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Agebot]:
    cell = Cell(Path(tmp_path_factory.mktemp("jog-guard")))
    try:
        cell.wait_ready(60.0).close()
        with cell.operator("jogger") as r:
            yield r
    finally:
        cell.stop()


def _clearance(state: dict) -> float:
    theta = joints_from_display(np.asarray(state["joints"], dtype=float))
    return float(MODEL.min_clearance(theta[None])[0])


def _standing(robot: Agebot) -> bool:
    state = robot.state()
    return state["state"] == "standby" and max(abs(v) for v in state["joint_velocities"]) < 0.05


def test_a_held_belt_jog_halts_before_the_wall_and_a_jog_back_moves(robot: Agebot) -> None:
    start = robot.state()
    assert start["joints"][0] == pytest.approx(100.0, abs=0.5)  # home: 41 mm over the wall
    with robot.jog("d1", 0.5):  # 190 mm/s for 1.5 s: far past the wall, were it not for it
        assert wait_for(lambda: robot.state()["jog_message"] == WALL, 3.0)
        time.sleep(1.0)  # still held against the wall
        held = robot.state()
    assert wait_for(lambda: _standing(robot), 3.0)
    state = robot.state()
    assert state["jog_message"] == WALL and held["jog_message"] == WALL
    assert 120.0 < state["joints"][0] < 150.0
    assert _clearance(state) >= 0.0095  # the margin, less the drives' following error
    with robot.jog("d1", -0.5):
        assert wait_for(lambda: robot.state()["joints"][0] < state["joints"][0] - 20.0, 3.0)
    assert wait_for(lambda: _standing(robot), 3.0)
    assert robot.state()["jog_message"] is None


def test_a_cartesian_jog_down_onto_a_wall_halts_above_it(robot: Agebot) -> None:
    robot.move_ptp(ABOVE_ENTRY_WALL, speed=0.5)
    above = robot.state()
    assert _clearance(above) > 0.05
    with robot.jog("y", -1.0, frame="MCS"):  # down at 250 mm/s
        assert wait_for(lambda: robot.state()["jog_message"] == WALL, 3.0)
    assert wait_for(lambda: _standing(robot), 3.0)
    state = robot.state()
    assert state["X"][1] < above["X"][1] - 20.0  # it went down
    assert _clearance(state) >= 0.0095


def test_a_move_through_a_wall_is_refused_before_it_moves(robot: Agebot) -> None:
    robot.move_ptp(ABOVE_ENTRY_WALL, speed=0.5)
    before = robot.state()
    target = list(before["X"])
    target[1] -= 300.0  # straight down through the load station's entry wall
    with pytest.raises(AgebotApiError, match=r"move refused: collision: platform hits load "
                       r"entry wall \(.*\), overlap .* mm at t = .* s into the move"):
        robot.move_lin(target, speed=200.0)
    after = robot.state()
    assert after["state"] == "standby"
    assert max(abs(a - b) for a, b in zip(after["joints"], before["joints"], strict=True)) < 0.05
