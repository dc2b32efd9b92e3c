"""The look-ahead: a long CP block runs window by window, within the limits, with O(window)
of plan held, and stops on its path when its next window does not come."""

from __future__ import annotations

import gc
import math
import weakref

import numpy as np
import pytest

from agebot_core.errors import PlanningError
from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import Interpolator, InterpStatus, Lin, sample_program
from agebot_core.planning.interpolator import _CpBlock, _plan_window
from agebot_core.planning.lookahead import LOOKAHEAD, SPAN, Window

DT = 0.0005
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])


def zigzag(legs: int) -> list[Lin]:
    """Blended LINs to and fro while moving along the carriage (MCS z, 0.1 m a leg): one CP
    block of ``legs`` * 0.22 m."""
    out = []
    for k in range(legs):
        x = -1.0 if k % 2 == 0 else -1.2
        out.append(Lin((x, 0.85, 2.5 + 0.1 * (k + 1), math.pi / 2, 0.0, 0.0, 0.0), speed=0.4,
                       blend=0.02))
    return out


def _limits(position: np.ndarray) -> tuple[float, float, float]:
    v = np.diff(position, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    return (float((np.abs(v) / P.max_velocity).max()),
            float((np.abs(a) / P.max_acceleration).max()),
            float((np.abs(j) / P.max_jerk).max()))


def _block(ip: Interpolator) -> _CpBlock:
    blk = ip._blocks[0]
    assert isinstance(blk, _CpBlock)
    return blk


def test_a_long_block_runs_window_by_window_within_the_limits_to_its_exact_end() -> None:
    program = zigzag(24)
    ip = Interpolator(P, DT, inverse_kinematics(X0))
    ip.load(program)
    blk = _block(ip)
    assert blk.path.length > 2 * (SPAN + LOOKAHEAD) and blk.plan.count >= 4
    samples = sample_program(program, inverse_kinematics(X0), P, DT)
    assert max(_limits(samples.position)) <= 1.01
    end = forward_kinematics(samples.position[-1])
    np.testing.assert_allclose(end[:3], program[-1].target[:3], atol=1e-9)
    assert set(samples.segment[samples.segment >= 0].tolist()) == set(range(len(program)))


def test_a_program_of_passing_segments_also_passes_repeated() -> None:
    # the grid of a window follows its own geometry: ten times the legs, the same limits
    short = sample_program(zigzag(4), inverse_kinematics(X0), P, DT)
    long = sample_program(zigzag(30), inverse_kinematics(X0), P, DT)
    assert max(_limits(short.position)) <= 1.01
    assert max(_limits(long.position)) <= 1.01


def test_the_interpolator_holds_the_window_it_runs_and_not_the_ones_before() -> None:
    alive: list[weakref.ref[Window]] = []
    most = 0

    def source(blk: _CpBlock, k: int) -> Window:
        nonlocal most
        window = _plan_window(blk, k)
        gc.collect()
        most = max(most, sum(ref() is not None for ref in alive))
        alive.append(weakref.ref(window))
        return window

    ip = Interpolator(P, DT, inverse_kinematics(X0), windows=source)
    ip.load(zigzag(24))
    alive.append(weakref.ref(_block(ip).first))
    while ip.busy:
        ip.step_many(240)
    assert ip.status == InterpStatus.IDLE and len(alive) >= 3
    assert most <= 2  # the window the feed runs in, and the one it asks for


@pytest.mark.parametrize("why", ["late", "failed"])
def test_a_window_that_does_not_come_stops_the_feed_on_its_path(why: str) -> None:
    def source(blk: _CpBlock, k: int) -> Window | None:
        if why == "failed":
            raise PlanningError("segment 7 (LIN) at 1234.0 mm along the path: out of reach")
        return None

    program = zigzag(24)
    ip = Interpolator(P, DT, inverse_kinematics(X0), windows=source)
    ip.load(program)
    blk = _block(ip)
    first = blk.first
    pos = [ip.q.copy()]
    while ip.busy and ip.status != InterpStatus.ERROR:
        pos.append(ip.step_many(240).position)
    assert ip.status == InterpStatus.ERROR
    text = "look-ahead ran dry" if why == "late" else "out of reach"
    assert "the motion stopped on its path" in ip.error and text in ip.error
    position = np.concatenate([p.reshape(-1, 7) for p in pos])
    assert max(_limits(position)) <= 1.01
    # at rest on the path, at the end of window 0
    np.testing.assert_allclose(position[-1], first.table.q_nodes[-1], atol=1e-9)
    assert not np.any(ip.qd)


def test_windows_planned_when_the_blocks_start_run_the_same_setpoints() -> None:
    # a run compiled without its first windows (the controller's, which starts at once) and
    # one compiled with them: bit for bit the same motion
    from agebot_core.planning import Ptp, compile_program, sample_blocks

    start = inverse_kinematics(X0)
    above = X0 + np.array([0.05, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0])
    program = [Ptp(tuple(inverse_kinematics(above)), blend=0.05),
               Lin(tuple(X0), speed=0.3), *zigzag(8)]
    eager, end = compile_program(program, start, P)
    lazy, end_lazy = compile_program(program, start, P, plan_first=False)
    assert all(b.first is None for b in lazy if isinstance(b, _CpBlock))
    np.testing.assert_array_equal(end, end_lazy)
    a = sample_blocks(eager, end, start, P, DT)
    b = sample_blocks(lazy, end_lazy, start, P, DT)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.acceleration, b.acceleration)
