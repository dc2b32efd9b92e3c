"""The compiled feed cycle's parts against their references (ruckig, plain minima)."""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from agebot_core.planning import _feed_cycle as fc
from agebot_core.planning._feed_cycle import range_min, stop_distance, velocity_step
from agebot_core.planning.feedrate import RangeMin

DT = 0.0005


def _ruckig_velocity_step(p0: float, v0: float, a0: float, vf: float, a_max: float,
                          j_max: float) -> tuple[float, float, float, float]:
    otg = Ruckig(1, DT)
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [p0], [v0], [a0]
    inp.target_velocity, inp.target_acceleration = [vf], [0.0]
    inp.max_acceleration, inp.max_jerk = [a_max], [j_max]
    out = OutputParameter(1)
    assert otg.update(inp, out) in (Result.Working, Result.Finished)
    traj = out.trajectory
    return (out.new_position[0], out.new_velocity[0], out.new_acceleration[0],
            traj.at_time(traj.duration)[0][0])


@settings(max_examples=3000, deadline=None)
@given(p0=st.floats(0.0, 5.0), v0=st.floats(0.0, 2.0), a0=st.floats(-12.0, 12.0),
       vf=st.floats(0.0, 2.0), a_max=st.floats(0.05, 10.0), j_max=st.floats(0.5, 200.0))
def test_the_velocity_step_is_ruckigs(p0: float, v0: float, a0: float, vf: float,
                                      a_max: float, j_max: float) -> None:
    """The closed-form step lands where ruckig's velocity interface does after one cycle,
    and its change ends where ruckig's trajectory ends (accelerations beyond the limit
    included: ruckig brakes them first)."""
    p1, v1, a1, p_end, ok = velocity_step(p0, v0, a0, vf, a_max, j_max, DT)
    r_p, r_v, r_a, r_end = _ruckig_velocity_step(p0, v0, a0, vf, a_max, j_max)
    assert ok
    assert abs(p1 - r_p) <= 1e-12 + 1e-12 * abs(r_p)
    assert abs(v1 - r_v) <= 1e-10
    assert abs(a1 - r_a) <= 1e-8 * max(1.0, a_max)
    assert abs(p_end - r_end) <= 1e-9 + 1e-9 * abs(r_end)


def test_the_velocity_step_keeps_its_limits_and_reaches_the_target() -> None:
    p, v, a = 0.0, 0.1, 0.0
    for _ in range(4000):
        p1, v1, a1, _, ok = velocity_step(p, v, a, 0.8, 2.0, 40.0, DT)
        assert ok and abs(a1) <= 2.0 + 1e-12 and abs(a1 - a) <= 40.0 * DT + 1e-12
        assert p1 >= p
        p, v, a = p1, v1, a1
    assert v == 0.8 and a == 0.0


def test_the_velocity_step_refuses_limits_that_are_not_positive() -> None:
    for a_max, j_max in ((0.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (math.inf, 1.0), (1.0, math.nan)):
        assert velocity_step(0.0, 0.1, 0.0, 0.5, a_max, j_max, DT)[4] is False


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-1e6, 1e6), min_size=1, max_size=400), st.data())
def test_range_min_of_the_packed_tables_is_the_minimum(values: list[float],
                                                        data: st.DataObject) -> None:
    rm = RangeMin(np.array(values))
    n = len(values)
    for _ in range(20):
        i = data.draw(st.integers(0, n - 1))
        j = data.draw(st.integers(i, n - 1))
        want = min(values[i:j + 1])
        assert range_min(rm.fine_rows, rm.coarse_rows, rm.suffix, i, j) == want
        assert rm.query1(i, j) == want


def test_stop_distance_is_the_brakes_travel() -> None:
    # a_max reached (trapezoid): v (v / a + a / j) / 2; not reached: v sqrt(v / j)
    assert stop_distance(1.0, 2.0, 40.0) == 0.5 * 1.0 * (1.0 / 2.0 + 2.0 / 40.0)
    assert stop_distance(0.05, 2.0, 40.0) == 0.05 * math.sqrt(0.05 / 40.0)
    assert stop_distance(0.0, 2.0, 40.0) == 0.0


def test_the_brake_envelope_releases_the_gil_while_it_runs() -> None:
    # a controller plans moves in a thread beside its 2 kHz loop: the envelope of a long
    # block takes hundreds of ms (429 ms of GIL for 100k nodes if it held it)
    def options(fn: object) -> dict[str, object]:
        return dict(cast(Any, fn).targetoptions)  # numba's dispatcher

    assert options(fc.brake_curves).get("nogil") is True
    assert options(fc.feed_cycles).get("nogil") is not True  # the loop's own cycle
