"""The cp_duration bench's jerk-limited reference (bench/_jerk_optimum.py) against an exact one.

On a straight line that moves d1 alone, the time-optimal jerk-limited law is ruckig's 1-DoF
rest-to-rest move with the lowest of d1's and the TCP's limits: the reference must find its
duration within its grid's error, keep to the jerk limits it was given, and never beat it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from ruckig import InputParameter, Result, Ruckig, Trajectory

from agebot_core.kinematics import inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import Lin, simulate
from bench._jerk_optimum import jerk_optimum
from bench.planning import _cp_tables


def _ruckig_duration(distance: float, v: float, a: float, j: float) -> float:
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [distance]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    traj = Trajectory(1)
    assert Ruckig(1).calculate(inp, traj) == Result.Working
    return float(traj.duration)


@pytest.mark.parametrize("share", [1.0, 0.8])
def test_on_a_d1_line_the_reference_is_rukigs_one_axis_optimum(share: float) -> None:
    up = math.pi / 2
    start = inverse_kinematics(np.array([-1.3, 0.9, 1.0, up, 0.0, 0.0, 0.0]))
    ((block, table),) = _cp_tables(start, [Lin((-1.3, 0.9, 2.0, up, 0.0, 0.0, 0.0), speed=1.0)])
    moved = np.ptp(table.q_nodes, axis=0)
    assert moved[0] == pytest.approx(1.0) and np.all(moved[1:] < 1e-9)  # d1 alone
    exact = _ruckig_duration(1.0, min(1.0, P.max_velocity[0], P.tcp_max_velocity),
                             min(P.max_acceleration[0], P.tcp_max_acceleration),
                             share * min(P.max_jerk[0], P.tcp_max_jerk))

    duration, peak_jerk, over_share = jerk_optimum(block, table, simulate(table), P, share)

    assert exact * 0.995 <= duration <= exact * 1.02
    # the resampled law keeps the jerk it was given (1 % finite-difference tolerance)
    assert peak_jerk <= share * 1.01 + 0.01
    assert over_share == 0.0
