"""Interpolator: a ``wait`` marker is an exact stop that holds the motion until released.

Offline (``hold_at_waits`` off, the pre-flight check) a wait passes in no time; with it on the
robot stands at the wait, with standstill setpoints, until :meth:`release_wait`; pause, stop
and E-stop act at a wait as anywhere.
"""

from __future__ import annotations

import math

import numpy as np

from agebot_core.kinematics import inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import Interpolator, InterpStatus, IoEvent, Lin, sample_program

DT = 0.0005
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])
A = X0 + np.array([0.0, 0.0, 0.2, 0, 0, 0, 0])
B = A + np.array([0.15, 0.0, 0.0, 0, 0, 0, 0])
WAIT = IoEvent("wait", "part_present=on timeout=30")


def _program() -> list:
    return [Lin(tuple(A), speed=0.5, blend=0.03), WAIT, Lin(tuple(B), speed=0.5)]


def _holding() -> Interpolator:
    ip = Interpolator(P, DT, inverse_kinematics(X0))
    ip.hold_at_waits = True
    ip.load(_program())
    return ip


def _step_to_wait(ip: Interpolator, most: int = 20000) -> int:
    for k in range(most):
        ip.step()
        if ip.waiting is not None:
            return k
    raise AssertionError("the motion never reached the wait")


def test_offline_a_wait_takes_no_time_and_the_robot_stops_exactly_before_it() -> None:
    samples = sample_program(_program(), inverse_kinematics(X0), P, DT)
    at_a = np.flatnonzero(np.abs(samples.position - inverse_kinematics(A)).max(axis=1) < 1e-9)
    assert at_a.size, "the path does not reach A: the wait was blended over"
    # at A the robot stands (an exact stop, though the LIN has a blend)
    assert np.abs(samples.velocity[at_a]).max(axis=1).min() < 1e-9
    # with any other marker there, the blend flies past A
    blended = sample_program([Lin(tuple(A), speed=0.5, blend=0.03), IoEvent("io", "air=on"),
                              Lin(tuple(B), speed=0.5)], inverse_kinematics(X0), P, DT)
    assert np.abs(blended.position - inverse_kinematics(A)).max(axis=1).min() > 1e-4


def test_the_motion_stands_at_a_wait_until_released() -> None:
    ip = _holding()
    _step_to_wait(ip)
    events = ip.pop_events()
    assert [(e.segment, e.event.value) for e in events] == [(1, WAIT.value)]
    held = ip.q.copy()
    for _ in range(4000):  # 2 s of standstill setpoints
        sp = ip.step()
        assert np.array_equal(sp.position, held) and not np.any(sp.velocity)
        assert sp.status == InterpStatus.MOVING and sp.segment == 1
    assert ip.busy and ip.waiting == WAIT and not ip.pop_events()
    ip.release_wait()
    assert ip.waiting is None
    while ip.busy:
        ip.step()
    assert np.abs(ip.q - inverse_kinematics(B)).max() < 1e-9


def test_a_pause_at_a_wait_holds_after_the_release_until_resumed() -> None:
    ip = _holding()
    _step_to_wait(ip)
    ip.pause()
    assert ip.step().status == InterpStatus.PAUSED
    ip.release_wait()
    held = ip.q.copy()
    for _ in range(200):
        sp = ip.step()
        assert sp.status == InterpStatus.PAUSED and np.array_equal(sp.position, held)
    ip.resume()
    while ip.busy:
        ip.step()
    assert np.abs(ip.q - inverse_kinematics(B)).max() < 1e-9


def test_a_stop_at_a_wait_ends_the_program_where_the_robot_stands() -> None:
    ip = _holding()
    _step_to_wait(ip)
    held = ip.q.copy()
    ip.stop()
    sp = ip.step()
    assert not ip.busy and ip.status == InterpStatus.IDLE and ip.waiting is None
    assert np.array_equal(sp.position, held)


def test_an_estop_at_a_wait_latches_and_leaves_the_wait() -> None:
    ip = _holding()
    _step_to_wait(ip)
    ip.estop()
    for _ in range(10):
        ip.step()
    assert ip.status == InterpStatus.ESTOP and ip.waiting is None
    ip.reset()
    assert ip.status == InterpStatus.IDLE and not ip.busy


def test_a_batch_ends_at_the_wait_and_a_held_batch_is_standstill() -> None:
    ip = _holding()
    total = 0
    while ip.waiting is None:
        batch = ip.step_many(240)
        total += batch.cycles
        assert total < 20000
    assert ip.pop_events()
    held = ip.q.copy()
    batch = ip.step_many(240)
    assert np.all(batch.position == held) and not np.any(batch.velocity)
    assert ip.waiting is not None
