"""PTP, velocity (jog, brake) moves with ruckig: limits, synchronization, exact ends, errors."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agebot_core.errors import PlanningError
from agebot_core.frames import Frame
from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning.ptp import (
    jog_velocity,
    plan_ptp,
    plan_ptp_to,
    plan_velocity,
    resolve_target,
)

DT = 0.0005
TOL = 1.01
LO = P.min_position + np.array([0.1, 0.3, 0.3, 0.3, 0.03, 0.03, 0.03])
HI = P.max_position - np.array([0.1, 0.3, 0.3, 0.3, 0.03, 0.03, 0.03])


def _joints(values: list[float]) -> np.ndarray:
    return LO + np.asarray(values) * (HI - LO)


unit7 = st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7)
signed7 = st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7)


def _samples(traj: object, dt: float = DT) -> np.ndarray:
    n = math.ceil(traj.duration / dt - 1e-6)  # type: ignore[attr-defined]
    times = np.minimum(np.arange(n + 1) * dt, traj.duration)  # type: ignore[attr-defined]
    return traj.sample(times)[0]  # type: ignore[attr-defined]


def _assert_limits(pos: np.ndarray, dt: float = DT, v0: np.ndarray | None = None) -> None:
    """Finite differences of 2 kHz samples stay within the axis limits (1 %)."""
    assert np.all(np.isfinite(pos))
    vel = np.diff(pos, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt
    jerk = np.diff(acc, axis=0) / dt
    assert np.all(np.abs(vel) <= TOL * P.max_velocity + 1e-9)
    assert np.all(np.abs(acc) <= TOL * P.max_acceleration + 1e-6)
    assert np.all(np.abs(jerk) <= TOL * P.max_jerk + 1e-3)


@settings(max_examples=40, deadline=None)
@given(unit7, unit7, st.floats(0.05, 1.0))
def test_ptp_respects_limits_and_arrives_synchronized(a: list[float], b: list[float],
                                                      speed: float) -> None:
    q0, q1 = _joints(a), _joints(b)
    traj = plan_ptp(q0, q1, speed=speed, dt=DT)
    pos = _samples(traj)
    _assert_limits(pos)
    assert np.array_equal(pos[-1], q1) or np.abs(pos[-1] - q1).max() < 1e-12
    # every moving axis is still on its way one cycle before the end: all arrive together
    moving = np.flatnonzero(np.abs(q1 - q0) > 1e-4)
    if moving.size == 0:
        return
    assert np.all(pos[-2, moving] != q1[moving])
    assert np.all(np.abs(pos[-2, moving] - q0[moving]) < np.abs(q1[moving] - q0[moving]))
    # whole cycles: the move ends exactly on a cycle
    assert traj.duration / DT == pytest.approx(round(traj.duration / DT), abs=1e-6)


@settings(max_examples=40, deadline=None)
@given(unit7, unit7, signed7, signed7)
def test_ptp_from_a_moving_state(a: list[float], b: list[float], v: list[float],
                                 acc: list[float]) -> None:
    q0, q1 = _joints(a), _joints(b)
    v0 = 0.5 * np.asarray(v) * P.max_velocity
    a0 = 0.5 * np.asarray(acc) * P.max_acceleration
    try:
        traj = plan_ptp(q0, q1, current_velocity=v0, current_acceleration=a0)
    except PlanningError as exc:  # may overshoot a joint limit from such a start: refused
        assert "leave the joint range" in str(exc)
        return
    p0, vv0, aa0 = traj.at_time(0.0)
    assert np.allclose(p0, q0) and np.allclose(vv0, v0) and np.allclose(aa0, a0)
    pos = _samples(traj)
    # the first difference carries the start velocity; the limits hold from there on
    _assert_limits(pos[1:])
    end = traj.at_time(traj.duration)
    assert np.allclose(end[0], q1, atol=1e-12)
    assert np.allclose(end[1], 0.0, atol=1e-12) and np.allclose(end[2], 0.0, atol=1e-9)


def test_speed_scales_a_rest_to_rest_move_in_time() -> None:
    q0, q1 = _joints([0.1] * 7), _joints([0.8] * 7)
    full = plan_ptp(q0, q1).duration
    half = plan_ptp(q0, q1, speed=0.5).duration
    assert half == pytest.approx(2.0 * full, rel=1e-9)


def test_phase_synchronization_keeps_a_straight_line_in_joint_space() -> None:
    q0, q1 = _joints([0.1] * 7), _joints([0.9, 0.5, 0.3, 0.7, 0.2, 0.6, 0.4])
    traj = plan_ptp(q0, q1, synchronization="phase")
    pos = _samples(traj)
    frac = (pos - q0) / (q1 - q0)
    assert np.abs(frac - frac[:, :1]).max() < 1e-9


def test_mcs_and_pcs_targets_go_through_ik() -> None:
    q0 = inverse_kinematics([-1.3, 0.7, 1.5, math.pi / 2, 0.0, 0.0, 0.0])
    x1 = np.array([-1.1, 0.9, 2.5, math.pi / 2, 0.1, -0.05, 0.2])
    traj = plan_ptp_to(q0, x1, "MCS")
    assert np.allclose(forward_kinematics(traj.target_position), x1, atol=1e-10)
    frame = Frame("washing", (-1.3, 0.9, 1.7))
    q_pcs = resolve_target(np.array([0.2, 0.0, 0.8, math.pi / 2, 0.1, -0.05, 0.2]), "PCS", P,
                           frame)
    assert np.allclose(forward_kinematics(q_pcs), x1, atol=1e-10)


def test_bad_targets_are_refused_before_motion() -> None:
    q0 = inverse_kinematics([-1.3, 0.7, 1.5, math.pi / 2, 0.0, 0.0, 0.0])
    with pytest.raises(PlanningError, match=r"target X = \[-3000, .*unreachable"):
        plan_ptp_to(q0, [-3.0, 0.7, 1.5, math.pi / 2, 0, 0, 0], "MCS")
    with pytest.raises(PlanningError, match=r"target: th2 = 171\.9 deg is outside -150\.\.150 "
                                            r"deg"):
        plan_ptp(q0, [1.0, 0.0, 3.0, 0.0, 0.06, 0.06, 0.06])
    with pytest.raises(PlanningError, match=r"target: d1 = 6500\.0 mm is outside 0\.\.6000 mm"):
        resolve_target([6.5, 0.0, 1.0, 0.0, 0.06, 0.06, 0.06])
    with pytest.raises(PlanningError, match=r"speed = 0\.0 must be in \(0, 1\]"):
        plan_ptp(q0, q0, speed=0.0)
    with pytest.raises(PlanningError, match=r"speed = -0\.5 must be in \(0, 1\]"):
        plan_ptp(q0, q0, speed=-0.5)
    with pytest.raises(PlanningError, match=r"target_position has 6 values, expected 7"):
        plan_ptp(q0, q0[:6])
    with pytest.raises(PlanningError, match=r"frame = 'PCS' needs a pcs frame"):
        resolve_target(q0, "PCS")


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # 1e308 m in mm
def test_non_finite_input_is_refused_naming_the_field() -> None:
    q0 = inverse_kinematics([-1.3, 0.7, 1.5, math.pi / 2, 0.0, 0.0, 0.0])
    bad = q0.copy()
    bad[3] = math.nan
    with pytest.raises(PlanningError, match=r"current_position\[3\] = nan is not a finite"):
        plan_ptp(bad, q0)
    with pytest.raises(PlanningError, match=r"target_position\[3\] = nan is not a finite"):
        plan_ptp(q0, bad)
    with pytest.raises(PlanningError, match=r"current_velocity\[0\] = inf is not a finite"):
        plan_ptp(q0, q0, current_velocity=[math.inf, *[0.0] * 6])
    with pytest.raises(PlanningError, match=r"target\[6\] = -inf is not a finite"):
        plan_ptp_to(q0, [-1.1, 0.9, 2.5, math.pi / 2, 0.0, 0.0, -math.inf], "MCS")
    with pytest.raises(PlanningError, match=r"current_position\[3\] = nan is not a finite"):
        plan_ptp_to(bad, [-1.1, 0.9, 2.5, math.pi / 2, 0.0, 0.0, 0.0], "MCS")
    # huge but finite values overflow a sum: they are still numbers, refused by the range
    with pytest.raises(PlanningError, match=r"target: d1 = .* mm is outside 0\.\.6000 mm"):
        plan_ptp(q0, [1e308, 1e308, 0.0, 0.0, 0.06, 0.06, 0.06])


def test_the_elbow_branch_is_kept_or_taken_as_given() -> None:
    x1 = np.array([-1.1, 0.9, 2.5, math.pi / 2, 0.1, -0.05, 0.2])
    for elbow in (1, -1):
        q0 = inverse_kinematics([-1.3, 0.7, 1.5, math.pi / 2, 0.0, 0.0, 0.0], elbow=elbow)
        kept = plan_ptp_to(q0, x1, "MCS")
        assert np.sign(math.sin(kept.target_position[2])) == elbow
        np.testing.assert_array_equal(kept.target_position, inverse_kinematics(x1, elbow=elbow))
        assert kept.duration == plan_ptp(q0, kept.target_position).duration
        other = plan_ptp_to(q0, x1, "MCS", elbow=-elbow)
        assert np.sign(math.sin(other.target_position[2])) == -elbow
    with pytest.raises(PlanningError, match=r"elbow = 0 must be \+1 or -1"):
        plan_ptp_to(q0, x1, "MCS", elbow=0)
    with pytest.raises(PlanningError, match=r"elbow = 2 must be \+1 or -1"):
        resolve_target(x1, "MCS", elbow=2)


@settings(max_examples=30, deadline=None)
@given(unit7, signed7, signed7)
def test_brake_is_the_fastest_stop_within_limits(a: list[float], v: list[float],
                                                 acc: list[float]) -> None:
    q0 = _joints(a)
    v0 = 0.8 * np.asarray(v) * P.max_velocity
    a0 = 0.8 * np.asarray(acc) * P.max_acceleration
    # a reachable state: the speed would not pass its limit while the acceleration ramps down
    assume(np.all(np.abs(v0 + a0 * np.abs(a0) / (2 * P.max_jerk)) <= P.max_velocity))
    traj = plan_velocity(q0, v0, a0, np.zeros(7), P, "none")
    pos = _samples(traj)
    _assert_limits(pos[1:])
    end = traj.at_time(traj.duration)
    assert np.allclose(end[1], 0.0, atol=1e-9) and np.allclose(end[2], 0.0, atol=1e-9)
    # not synchronized: each axis stops on its own, no later than its single-axis optimum
    for k in range(7):
        single = np.zeros(7)
        single[k] = v0[k]
        alone = np.zeros(7)
        alone[k] = a0[k]
        one = plan_velocity(q0, single, alone, np.zeros(7), P, "none")
        t_k = one.duration
        assert np.allclose(traj.at_time(t_k + 1e-9)[1][k], 0.0, atol=1e-9)


def test_jog_velocity_slows_before_a_joint_limit() -> None:
    q = _joints([0.5] * 7)
    q[2] = P.max_position[2] - 0.01  # th2 10 mrad below its limit
    want = P.max_velocity.copy()
    got = jog_velocity(q, np.zeros(7), want)
    assert 0.0 < got[2] < 0.5 * want[2]
    assert np.allclose(got[[0, 1, 3]], want[[0, 1, 3]])
    # from that speed the axis still stops inside its range
    stop = plan_velocity(q, got, np.zeros(7), np.zeros(7), P, "none")
    assert stop.at_time(stop.duration)[0][2] < P.max_position[2]
    # at the limit it may only move away
    q[2] = P.max_position[2]
    assert jog_velocity(q, np.zeros(7), want)[2] == 0.0
    assert jog_velocity(q, np.zeros(7), -want)[2] == -want[2]


def test_a_plan_is_a_complete_frozen_trajectory() -> None:
    from dataclasses import FrozenInstanceError, fields

    q0, q1 = _joints([0.2] * 7), _joints([0.7] * 7)
    traj = plan_ptp(q0, q1)
    assert {f.name for f in fields(traj)} == set(vars(traj))
    assert traj.duration == traj.trajectory.duration > 0.0
    np.testing.assert_array_equal(traj.target_position, q1)
    np.testing.assert_array_equal(traj.target_velocity, np.zeros(7))
    with pytest.raises(FrozenInstanceError):
        traj.duration = 1.0  # type: ignore[misc]


_Start = tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, str]


def _random_starts(rng: np.random.Generator, trials: int, acc_share: float
                   ) -> Iterator[_Start]:
    """``(q0, q1, v0, a0, synchronization)`` for random PTPs: every second one from motion
    (up to 0.9 of each axis's velocity limit, up to ``acc_share`` of its acceleration limit),
    the three synchronizations in turn."""
    lo = np.array([a.min_position for a in P.axes])
    hi = np.array([a.max_position for a in P.axes])
    vmax = np.array([a.max_velocity for a in P.axes])
    amax = np.array([a.max_acceleration for a in P.axes])
    for trial in range(trials):
        q0 = lo + (hi - lo) * rng.uniform(0.2, 0.8, 7)
        q1 = lo + (hi - lo) * rng.uniform(0.2, 0.8, 7)
        moving = trial % 2 == 1
        v0 = vmax * rng.uniform(-0.9, 0.9, 7) if moving else None
        a0 = amax * rng.uniform(-acc_share, acc_share, 7) if moving else None
        yield q0, q1, v0, a0, ("time", "phase", "none")[trial % 3]


def test_sample_is_ruckigs_at_time_bit_for_bit() -> None:
    """The array evaluation of a PTP (the interpolator's batches) gives what ruckig's own
    at_time gives at each time, to the last bit: from rest and from motion (ruckig's brake
    first), all synchronizations, before the start and past the end (clamped)."""
    checked = braked = 0
    for q0, q1, v0, a0, sync in _random_starts(np.random.default_rng(3), 60, 0.5):
        try:
            traj = plan_ptp(q0, q1, P, current_velocity=v0, current_acceleration=a0,
                            speed=0.6, synchronization=sync)
        except PlanningError:
            continue
        braked += any(prof.brake.duration > 0 for prof in traj.trajectory.profiles[0])
        times = np.concatenate([np.linspace(-0.01, traj.duration + 0.01, 301),
                                [traj.duration, 0.0]])
        pos, vel, acc = traj.sample(times)
        for k, t in enumerate(times):
            want = traj.trajectory.at_time(min(max(float(t), 0.0), traj.duration))
            assert pos[k].tolist() == want[0] and vel[k].tolist() == want[1]
            assert acc[k].tolist() == want[2]
            checked += 1
    assert checked > 10_000 and braked > 5


def test_a_start_ruckig_cannot_plan_from_is_a_planning_error() -> None:
    """Starts with accelerations beyond the axis limits at a low speed: some make ruckig's
    binding raise a ValueError for a result it does not name (-101); plan_ptp refuses them
    as a PlanningError that says so, and plans the others."""
    rng = np.random.default_rng(3)
    refused = planned = 0
    for q0, q1, v0, a0, sync in _random_starts(rng, 80, 1.2):
        try:
            plan_ptp(q0, q1, P, current_velocity=v0, current_acceleration=a0,
                     speed=float(rng.uniform(0.1, 1.0)), synchronization=sync)
            planned += 1
        except PlanningError as exc:
            refused += "ruckig could not plan the PTP" in str(exc)
    assert refused >= 1 and planned >= 40
