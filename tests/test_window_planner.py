"""The controller's window planner: a program's windows ahead of its feed, bounded, the same
motion as windows planned in the cycle, and what it drops handed to the free hook."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from agebot_core.kinematics import inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import Interpolator, InterpStatus, Lin, compile_program, sample_blocks
from agebot_core.planning.interpolator import SAMPLE_BATCH
from server.controller.window_planner import AHEAD, WindowPlanner

DT = 0.0005
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])


def _program(legs: int) -> list[Lin]:
    return [Lin((-1.0 if k % 2 == 0 else -1.2, 0.85, 2.5 + 0.1 * (k + 1), math.pi / 2, 0.0,
                 0.0, 0.0), speed=0.4, blend=0.02) for k in range(legs)]


def test_a_run_through_the_planner_is_the_run_planned_in_the_cycle_and_holds_little() -> None:
    start = inverse_kinematics(X0)
    legs = _program(24)
    # two blocks of several windows each: an exact stop half way
    program = [*legs[:11], dataclasses.replace(legs[11], blend=0.0), *legs[12:]]
    freed: list[object] = []
    planner = WindowPlanner(wait=True, free=freed.extend)
    try:
        blocks, end = compile_program(program, start, P, plan_first=False)
        reference = sample_blocks(blocks, end, start, P, DT)
        ip = Interpolator(P, DT, start, windows=planner.window)
        ip.load_compiled(blocks, end, start)
        planner.start(blocks)
        rows = [ip.q.copy()[None]]
        waiting = 0
        while ip.busy:
            rows.append(ip.step_many(SAMPLE_BATCH).position)
            with planner._lock:
                waiting = max(waiting, len(planner._ready))
                assert len(planner._first) <= 2  # window 0 of the block running and the next
        assert ip.status == InterpStatus.IDLE
        np.testing.assert_array_equal(np.concatenate(rows), reference.position)
        assert waiting <= AHEAD + 1
        planner.cancel()
    finally:
        planner.close()


def test_a_new_program_drops_what_was_planned_for_the_last_through_the_free_hook() -> None:
    start = inverse_kinematics(X0)
    freed: list[object] = []
    planner = WindowPlanner(wait=False, free=freed.extend)
    try:
        blocks, _ = compile_program(_program(24), start, P, plan_first=False)
        planner.start(blocks)
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:
            with planner._lock:
                if len(planner._ready) == AHEAD:
                    break
            time.sleep(0.05)
        time.sleep(1.0)
        with planner._lock:  # windows 0 to AHEAD - 1, and no more: the feed has taken none
            assert sorted(k for _, k in planner._ready) == list(range(AHEAD))
        planner.cancel()
        assert len(freed) >= AHEAD
        assert planner.window(blocks[0], 0) is None  # not a block of a running program
    finally:
        planner.close()
