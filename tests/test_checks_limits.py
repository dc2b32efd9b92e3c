"""Limit checks on sampled trajectories: ranges, PM strokes, rates, jerk, wrist singularity."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.checks.limits import check_trajectory, pm_margins
from agebot_core.params import DEFAULT_PARAMS as P

DT = 0.0005
HOME = np.array([0.6, 0.0, math.radians(60), math.radians(30), 0.063639, 0.063639, 0.063639])


def smooth_move(delta: np.ndarray, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A minimum-jerk-like move (quintic) from HOME by ``delta`` in ``duration`` s."""
    t = np.arange(0.0, duration + DT / 2, DT) / duration
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    ds = (30 * t**2 - 60 * t**3 + 30 * t**4) / duration
    dds = (60 * t - 180 * t**2 + 120 * t**3) / duration**2
    return (HOME + s[:, None] * delta, ds[:, None] * delta, dds[:, None] * delta)


def test_a_slow_move_inside_the_ranges_passes() -> None:
    pos, vel, acc = smooth_move(np.array([0.5, 0.2, -0.2, 0.1, 0.01, 0.0, -0.01]), 3.0)
    assert check_trajectory(pos, DT, P, vel, acc, np.zeros((len(pos), 3))) == []
    # derivatives by finite differences give the same verdict
    assert check_trajectory(pos, DT, P) == []


def test_a_joint_out_of_its_range_names_axis_value_and_range() -> None:
    pos, vel, acc = smooth_move(np.array([0.0, 0.0, math.radians(111.0), 0.0, 0, 0, 0]), 4.0)
    out = check_trajectory(pos, DT, P, vel, acc)
    assert [(v.kind, v.axis) for v in out] == [("position", "th2")]
    assert out[0].message.startswith("th2 = 171.0 deg is outside -150..150 deg")
    assert out[0].sample == len(pos) - 1 and out[0].samples > 0


def test_a_pm_stroke_is_checked_as_a_range() -> None:
    pos, vel, acc = smooth_move(np.array([0, 0, 0, 0, 0.2, 0, 0]), 4.0)
    out = check_trajectory(pos, DT, P, vel, acc)
    assert out[0].kind == "position" and out[0].axis == "l1"
    assert "l1 = 263.6 mm is outside -100..250 mm (PM stroke)" in out[0].message


def test_too_fast_a_move_breaks_velocity_acceleration_and_jerk() -> None:
    pos, vel, acc = smooth_move(np.array([1.0, 0, 0, 0, 0, 0, 0]), 0.3)
    kinds = {(v.kind, v.axis) for v in check_trajectory(pos, DT, P, vel, acc)}
    assert {("velocity", "d1"), ("acceleration", "d1"), ("jerk", "d1")} <= kinds
    msg = next(v.message for v in check_trajectory(pos, DT, P, vel, acc) if v.kind == "velocity")
    assert msg.startswith("d1 velocity = ") and "mm/s is above the limit 1500 mm/s" in msg


def test_rotary_rates_are_reported_in_degrees() -> None:
    pos, vel, acc = smooth_move(np.array([0, 1.0, 0, 0, 0, 0, 0]), 0.5)
    msg = next(v.message for v in check_trajectory(pos, DT, P, vel, acc)
               if v.kind == "velocity")
    assert msg.startswith("th1 velocity = ") and "deg/s is above the limit 114.6 deg/s" in msg


def test_an_acceleration_step_is_a_jerk_violation() -> None:
    n = 200
    pos = np.tile(HOME, (n, 1))
    acc = np.zeros((n, 7))
    acc[100:, 0] = 1.0  # 1 m/s^2 in one 0.5 ms step: 2000 m/s^3
    out = check_trajectory(pos, DT, P, np.zeros((n, 7)), acc)
    assert [(v.kind, v.axis, v.sample) for v in out] == [("jerk", "d1", 99)]


def test_nan_samples_are_violations() -> None:
    pos, vel, acc = smooth_move(np.array([0.1, 0, 0, 0, 0, 0, 0]), 1.0)
    pos[10, 2] = np.nan
    out = check_trajectory(pos, DT, P, vel, acc)
    assert any(v.kind == "position" and v.axis == "th2" and v.sample == 10 for v in out)


def test_wrist_near_a_singularity_is_reported() -> None:
    # the reference wrist never gets there (|bd_xy| <= (a1 + a2)/sqrt(3) < l); a wider
    # platform does when it turns about its axis: a link then lies nearly horizontal
    p = P.__class__(a2=0.2)
    gammas = np.radians(np.arange(0.0, -180.0, -0.005))
    wrist = np.column_stack([np.zeros_like(gammas), np.zeros_like(gammas), gammas])
    margin, disc = pm_margins(wrist, p)
    need = p.singular_margin * p.l
    k = int(np.argmax(margin < need))
    assert k > 0 and disc[k] >= 0, 'the grid must land between singular and unreachable'
    sample = wrist[: k + 1]
    pos = np.tile(HOME, (k + 1, 1))
    pos[:, 4:] = 0.0
    zeros = np.zeros_like(pos)
    out = check_trajectory(pos, DT, p, zeros, zeros, wrist=sample, check_jerk=False)
    assert [v.kind for v in out] == ["singular"]
    assert "nearly horizontal" in out[0].message and out[0].sample == k
    assert check_trajectory(pos[:k], DT, p, zeros[:k], zeros[:k], wrist=sample[:k]) == []


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(-0.3, 0.3), min_size=7, max_size=7), st.floats(2.0, 6.0))
def test_slow_moves_never_report_and_scaled_limits_always_do(delta: list[float],
                                                            duration: float) -> None:
    d = np.array(delta) * np.array([1, 1, 1, 1, 0.1, 0.1, 0.1])
    pos, vel, acc = smooth_move(d, duration)
    assert check_trajectory(pos, DT, P, vel, acc) == []
    peak = float(np.max(np.abs(vel) / P.max_velocity))
    if peak > 0:
        tight = P.__class__(axes=tuple(
            a.__class__(a.name, a.min_position, a.max_position, a.max_velocity * peak / 1.5,
                        a.max_acceleration, a.max_jerk) for a in P.axes))
        kinds = {v.kind for v in check_trajectory(pos, DT, tight, vel, acc)}
        assert "velocity" in kinds


def test_violation_as_dict_is_json_ready() -> None:
    pos, vel, acc = smooth_move(np.array([1.0, 0, 0, 0, 0, 0, 0]), 0.3)
    d = check_trajectory(pos, DT, P, vel, acc)[0].as_dict()
    assert set(d) == {"kind", "axis", "sample", "value", "limit", "samples", "message"}
    assert isinstance(d["value"], float) and d["limit"] == pytest.approx(1.5)
