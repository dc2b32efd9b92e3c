"""A jog's reach against the cell (agebot_core.checks.jog_guard) and the jog that keeps it."""

from __future__ import annotations

import numpy as np
import pytest

from agebot_core.checks.collision import CollisionModel
from agebot_core.checks.jog_guard import JOG_MARGIN, SAMPLE_TRAVEL, jog_reach
from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from server.bus.config import load_cell_config, load_robot_config
from server.controller.jog import Jog

P, _ = load_robot_config()
CELL = load_cell_config()
MODEL = CollisionModel.for_cell(CELL, P)
HOME = np.array(P.home)  # the platform passes 41 mm over the load station's entry wall


def _clearance(theta: np.ndarray) -> np.ndarray:
    return MODEL.min_clearance(np.asarray(theta).reshape(-1, 7))


def test_a_belt_jog_from_home_stops_before_the_load_stations_wall() -> None:
    reach = jog_reach(MODEL, HOME, "ACS", 0, +1.0, horizon=0.5)
    assert reach.halt == "jog halted 10 mm before load entry wall: platform"
    assert HOME[0] < reach.limit < HOME[0] + 0.06
    line = np.repeat(HOME[None], 200, axis=0)
    line[:, 0] = np.linspace(HOME[0], reach.limit, 200)
    assert _clearance(line).min() >= JOG_MARGIN  # every pose up to the limit keeps the margin
    past = HOME.copy()
    past[0] = reach.limit + 2 * SAMPLE_TRAVEL
    assert _clearance(past)[0] < JOG_MARGIN + SAMPLE_TRAVEL


def test_nothing_in_the_way_gives_the_horizon() -> None:
    reach = jog_reach(MODEL, HOME, "ACS", 0, -1.0, horizon=0.05)
    assert reach.halt is None
    assert reach.limit == pytest.approx(HOME[0] - 0.05, abs=0.002)


def test_moving_away_is_allowed_where_the_robot_stands_too_close() -> None:
    near = HOME.copy()
    near[0] = jog_reach(MODEL, HOME, "ACS", 0, +1.0, horizon=0.5).limit + 0.01
    assert _clearance(near)[0] < JOG_MARGIN  # put there by hand: within the margin
    towards = jog_reach(MODEL, near, "ACS", 0, +1.0, horizon=0.1)
    assert towards.halt is not None and towards.limit == near[0]  # not one step closer
    away = jog_reach(MODEL, near, "ACS", 0, -1.0, horizon=0.1)
    assert away.halt is None  # back along the belt the clearance grows


@pytest.mark.parametrize("frame", ["MCS", "PCS"])
def test_a_cartesian_jog_down_into_a_wall_stops_above_it(frame: str) -> None:
    # the wrist over the load station's entry wall (z = 200..220 mm), 100 mm higher than home
    x = forward_kinematics(HOME, P)
    x[1], x[2] = 1.1, 0.21
    theta = inverse_kinematics(x, P)
    pcs = CELL.frame("load") if frame == "PCS" else None
    reach = jog_reach(MODEL, theta, frame, 1, -1.0, horizon=0.3, pcs=pcs)
    assert reach.halt == "jog halted 10 mm before load entry wall: platform"
    origin_y = CELL.frame("load").origin[1] if pcs is not None else 0.0
    stand = x.copy()
    stand[1] = reach.limit + origin_y  # back in MCS
    assert _clearance(inverse_kinematics(stand, P))[0] >= JOG_MARGIN
    assert stand[1] == pytest.approx(0.9 + 0.1 + JOG_MARGIN, abs=3 * SAMPLE_TRAVEL)


def test_the_jog_brakes_to_stand_before_its_reach_and_says_why() -> None:
    dt = 0.0005
    jog = Jog(P, dt)
    reach = jog_reach(MODEL, HOME, "ACS", 0, +1.0, horizon=0.5)
    t = 0.0
    for k in range(4000):  # 2 s held, renewed every 0.1 s as the HMI does
        if k % 200 == 0:
            jog.start("ACS", 0, 1.0, t, HOME if k == 0 else jog.position, 1, None, 0.25, reach)
        jog.step(t)
        assert jog.position[0] <= reach.limit + 1e-12
        t += dt
    assert jog.position[0] > reach.limit - 0.01  # it went most of the way
    assert jog.message == reach.halt
