"""Run-time supervision against the cell (agebot_core.checks.supervision): a jog's reach and
the jog that keeps it; a planned move through a wall."""

from __future__ import annotations

import re

import numpy as np
import pytest
from cellproc import fastest_point
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from agebot_core.checks.collision import CollisionModel
from agebot_core.checks.supervision import (
    JOG_MARGIN,
    SAMPLE_TRAVEL,
    approach,
    jog_reach,
    motion_gains,
    path_collision,
    point_gains,
    scaled,
    speed_bound,
)
from agebot_core.kinematics import (
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_codes,
)
from agebot_core.planning import (
    Interpolator,
    IoEvent,
    Lin,
    MotionProgram,
    Ptp,
    compile_program,
    sample_blocks,
)
from agebot_core.units import joints_from_display
from server.bus.config import load_cell_config, load_robot_config
from server.controller.jog import CREEP_FRACTION, Jog, reach_horizon

P, _ = load_robot_config()
CELL = load_cell_config()
MODEL = CollisionModel.for_cell(CELL, P)
HOME = np.array(P.home)  # the gripper and its part clear every wall along the belt
LOW = joints_from_display(np.array([100.0, 0.0, 90.0, 0.0, 63.6387, 63.6387, 63.6387]))
"""The wrist 139 mm lower than at home: the part at the gripper hangs below the walls' tops,
40 mm before the load station's entry wall."""
PART_WALL = "jog halted 10 mm before load entry wall: part"


def _clearance(theta: np.ndarray) -> np.ndarray:
    return MODEL.min_clearance(np.asarray(theta).reshape(-1, 7))


def test_a_belt_jog_from_low_stops_before_the_load_stations_wall() -> None:
    reach = jog_reach(MODEL, LOW, "ACS", 0, +1.0, horizon=0.5)
    assert reach.halt == PART_WALL
    assert LOW[0] < reach.limit < LOW[0] + 0.04
    line = np.repeat(LOW[None], 200, axis=0)
    line[:, 0] = np.linspace(LOW[0], reach.limit, 200)
    assert _clearance(line).min() >= JOG_MARGIN  # every pose up to the limit keeps the margin
    past = LOW.copy()
    past[0] = reach.limit + 2 * SAMPLE_TRAVEL
    assert _clearance(past)[0] < JOG_MARGIN + SAMPLE_TRAVEL


BARRIER_SLOT = inverse_kinematics(np.array([-1.3, 0.98, 1.7, np.pi / 2, 0.0, 0.0, 0.0]), P)
"""The wrist in the barrier's slot over the washing chamber, 80 mm over the chamber's top."""
OVER_THE_BELT = np.array([0.0, -0.267, 1.442, -0.06, 0.0636, 0.0636, 0.0636])
"""At the belt's start (short of the barrier), the arm folded back: the gripper over the left
rail."""


@pytest.mark.parametrize(("start", "frame", "axis", "direction", "obstacle"), [
    (LOW, "ACS", 0, 1.0, "load entry wall"),
    (BARRIER_SLOT, "MCS", 0, 1.0, "barrier (near of the slot)"),
    (HOME, "ACS", 1, -1.0, "floor"),
    (OVER_THE_BELT, "ACS", 2, 1.0, "belt left rail"),
], ids=["wall", "barrier", "floor", "belt"])
def test_a_jog_towards_each_kind_of_obstacle_halts_before_it_and_may_back_away(
        start: np.ndarray, frame: str, axis: int, direction: float, obstacle: str) -> None:
    assert _clearance(start)[0] > JOG_MARGIN
    reach = jog_reach(MODEL, start, frame, axis, direction, horizon=3.0)
    assert reach.halt is not None and f"before {obstacle}: " in reach.halt, reach.halt
    if frame == "ACS":
        line = np.repeat(start[None], 100, axis=0)
        line[:, axis] = np.linspace(start[axis], reach.limit, 100)
        stand = line[-1]
    else:
        xs = np.repeat(forward_kinematics(start, P)[None], 100, axis=0)
        xs[:, axis] = np.linspace(xs[0, axis], reach.limit, 100)
        line = inverse_kinematics(xs, P)
        stand = line[-1]
    assert _clearance(line).min() >= JOG_MARGIN  # every pose up to the halt keeps the margin
    back = jog_reach(MODEL, stand, frame, axis, -direction, horizon=0.02)
    assert back.limit != pytest.approx(float(stand[axis] if frame == "ACS" else
                                             forward_kinematics(stand, P)[axis]))


def test_a_halt_names_the_nearest_pair_for_the_3d_view() -> None:
    reach = jog_reach(MODEL, LOW, "ACS", 0, +1.0, horizon=0.5)
    assert reach.pair is not None
    body, wall = np.array(reach.pair[0]), np.array(reach.pair[1])
    assert 0.2 - 1e-9 <= wall[2] <= 0.22 + 1e-9  # on the load station's entry wall
    assert wall[1] <= 0.9 + 1e-9
    # where the jog stands, the part's surface is the margin (and less than a sample) away
    assert JOG_MARGIN <= np.linalg.norm(wall - body) <= JOG_MARGIN + 2 * SAMPLE_TRAVEL
    assert jog_reach(MODEL, HOME, "ACS", 0, +1.0, horizon=0.5).pair is None


def test_from_home_the_belt_runs_clear_and_nothing_in_the_way_gives_the_horizon() -> None:
    assert jog_reach(MODEL, HOME, "ACS", 0, +1.0, horizon=0.5).halt is None
    reach = jog_reach(MODEL, LOW, "ACS", 0, -1.0, horizon=0.05)
    assert reach.halt is None
    assert reach.limit == pytest.approx(LOW[0] - 0.05, abs=0.002)


def test_moving_away_is_allowed_where_the_robot_stands_too_close() -> None:
    near = LOW.copy()
    near[0] = jog_reach(MODEL, LOW, "ACS", 0, +1.0, horizon=0.5).limit + 0.01
    assert _clearance(near)[0] < JOG_MARGIN  # put there by hand: within the margin
    towards = jog_reach(MODEL, near, "ACS", 0, +1.0, horizon=0.1)
    assert towards.halt is not None and towards.limit == near[0]  # not one step closer
    away = jog_reach(MODEL, near, "ACS", 0, -1.0, horizon=0.1)
    assert away.halt is None  # back along the belt the clearance grows


@pytest.mark.parametrize("frame", ["MCS", "PCS"])
def test_a_cartesian_jog_down_into_a_wall_stops_above_it(frame: str) -> None:
    # the wrist over the load station's entry wall (z = 200..220 mm), 160 mm higher than home
    x = forward_kinematics(HOME, P)
    x[1], x[2] = 1.3, 0.21
    theta = inverse_kinematics(x, P)
    pcs = CELL.frame("load") if frame == "PCS" else None
    reach = jog_reach(MODEL, theta, frame, 1, -1.0, horizon=0.3, pcs=pcs)
    assert reach.halt == PART_WALL
    origin_y = CELL.frame("load").origin[1] if pcs is not None else 0.0
    stand = x.copy()
    stand[1] = reach.limit + origin_y  # back in MCS
    assert _clearance(inverse_kinematics(stand, P))[0] >= JOG_MARGIN
    # the part's sphere (60 mm) at the TCP, 120 mm under the wrist, stands the margin above
    assert stand[1] == pytest.approx(0.9 + 0.12 + 0.06 + JOG_MARGIN, abs=3 * SAMPLE_TRAVEL)


def test_the_jog_brakes_to_stand_before_its_reach_and_says_why() -> None:
    dt = 0.0005
    jog = Jog(P, dt)
    reach = jog_reach(MODEL, LOW, "ACS", 0, +1.0, horizon=0.5)
    t = 0.0
    for k in range(4000):  # 2 s held, renewed every 0.1 s as the HMI does
        if k % 200 == 0:
            jog.start("ACS", 0, 1.0, t, LOW if k == 0 else jog.position, 1, None, 0.25, reach)
        jog.step(t)
        assert jog.position[0] <= reach.limit + 1e-12
        t += dt
    assert jog.position[0] > reach.limit - 0.01  # it went most of the way
    assert jog.message == reach.halt


def test_a_jog_slows_with_the_travel_left_before_its_halt_then_stands_there() -> None:
    # the wrist 400 mm over the load station's entry wall, jogged down in MCS at 250 mm/s
    x = forward_kinematics(HOME, P)
    x[1], x[2] = 1.5, 0.21
    dt, top = 0.0005, 0.25
    jog = Jog(P, dt)
    t, seen = 0.0, []
    for k in range(6000):  # 3 s held; the reach renewed every 0.1 s as the controller does
        if k % 200 == 0:
            pos = inverse_kinematics(x, P) if k == 0 else jog.position
            reach = jog_reach(MODEL, pos, "MCS", 1, -1.0,
                              reach_horizon(P, "MCS", 1, -1.0, top))
            jog.start("MCS", 1, -1.0, t, pos, 1, None, top, reach)
        y_before = jog.coordinate()
        jog.step(t)
        seen.append((y_before - reach.limit, (y_before - jog.coordinate()) / dt, reach.halt))
        t += dt
    left, speed = np.array([s[0] for s in seen]), np.array([s[1] for s in seen])
    assert speed.max() == pytest.approx(top, rel=1e-3)  # full speed far from the wall
    halted = np.array([s[2] is not None for s in seen])
    # the last 5 mm at creep speed (a brake at the last moment still goes 50 mm/s there)
    near = halted & (left < 0.005) & (left > 0.0005)
    assert near.any() and speed[near].max() <= 1.5 * CREEP_FRACTION * top
    assert jog.coordinate() >= reach.limit - 1e-9 and not jog.velocity.any()
    assert jog.message == PART_WALL


def _washing_line() -> tuple[np.ndarray, np.ndarray]:
    """Joints with the wrist 50 mm down in the washing chamber, and X 1.2 m further along
    the belt (in the rinsing chamber: through the washing chamber's exit wall)."""
    x = forward_kinematics(HOME, P)
    x[0], x[1], x[2] = -1.3, 0.85, 1.7
    start = inverse_kinematics(x, P)
    x[2] = 2.9
    return start, x


def test_a_planned_move_through_a_wall_is_found_with_the_body_the_wall_and_when() -> None:
    start, target = _washing_line()
    blocks, end = compile_program([Lin(tuple(target), speed=0.5)], start, P)
    why = path_collision(MODEL, sample_blocks(blocks, end, start, P))
    assert why is not None
    assert why.startswith("collision: platform hits washing exit wall (")
    assert re.search(r"at t = \d+\.\d\d s into the move$", why)


def test_a_move_clear_of_the_walls_passes() -> None:
    clear = joints_from_display(np.array([600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639]))
    blocks, end = compile_program([Ptp(tuple(clear))], HOME, P)
    assert path_collision(MODEL, sample_blocks(blocks, end, HOME, P)) is None


def test_sampling_planned_blocks_leaves_them_to_run_as_planned() -> None:
    start, target = _washing_line()
    target[2] = 1.9  # within the chamber
    blocks, end = compile_program([Ptp(tuple(HOME)), Lin(tuple(target), speed=0.5)], start, P)
    checked = sample_blocks(blocks, end, start, P)  # as the controller checks a move
    ip = Interpolator(P, position=start)
    ip.load_compiled(blocks, end, start)
    run = ip.step_many(len(checked.position) + 10)
    assert run.cycles == len(checked.position) - 1
    np.testing.assert_array_equal(run.position, checked.position[1:])


def test_a_runs_approach_is_its_first_motion_with_an_exact_stop() -> None:
    first = Ptp(tuple(HOME), speed=0.3, blend=0.02)
    program = MotionProgram((IoEvent("gripper", "open"), first, Lin((-1.3, 1.2, 1.7, 1.5708,
                                                                     0.0, 0.0, 0.0))))
    found = approach(program)
    assert found is not None
    k, alone = found
    assert k == 1 and alone.segments == (Ptp(tuple(HOME), speed=0.3),)
    assert approach(MotionProgram((IoEvent("gripper", "open"),))) is None


def _fastest_point(positions: np.ndarray, dt: float) -> float:
    """The fastest any capsule end moved between poses ``positions`` ``dt`` apart [m/s]."""
    return fastest_point(positions, dt * np.arange(len(positions)), P)


@settings(max_examples=20, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.filter_too_much])
@given(st.integers(0, 2), st.integers(0, 6), st.sampled_from([-1.0, 1.0]),
       st.floats(0.2, 5.6), st.floats(1.0, 1.5), st.floats(-1.6, -1.0))
def test_random_t1_jogs_keep_the_margin_and_the_manual_speed(
        frame_k: int, axis: int, direction: float, z: float, y: float, x: float) -> None:
    frame = ("ACS", "MCS", "PCS")[frame_k]
    start, status = inverse_kinematics_codes(np.array([x, y, z, np.pi / 2, 0.0, 0.0, 0.0]), P)
    assume(int(status) == 0 and _clearance(start)[0] > JOG_MARGIN + 0.005)
    pcs = CELL.frame("washing") if frame == "PCS" else None
    dt, limit = 0.0005, P.manual_tcp_velocity
    jog = Jog(P, dt)
    poses, t = [start], 0.0
    for k in range(3000):  # 1.5 s held at full jog speed, renewed every 0.1 s with its reach
        if k % 200 == 0:
            here = start if k == 0 else jog.position
            reach = jog_reach(MODEL, here, frame, axis, direction,
                              reach_horizon(P, frame, axis, direction, limit), pcs=pcs,
                              speed_limit=limit)
            jog.start(frame, axis, direction, t, here, 1, pcs, limit, reach)
        jog.step(t)
        if not jog.active:
            break
        poses.append(jog.position.copy())
        t += dt
    path = np.array(poses)
    assert _clearance(path[::4]).min() >= JOG_MARGIN - 1e-4
    assert _fastest_point(path, dt) <= limit * 1.01


def test_the_speed_bound_covers_every_point_and_a_scaled_ptp_is_the_same_move_slower() -> None:
    target = HOME.copy()
    target[0] += 1.2
    target[1] += 0.3
    program = MotionProgram((Ptp(tuple(target), speed=1.0),))
    blocks, end = compile_program(program, HOME, P)
    fast = sample_blocks(blocks, end, HOME, P)
    gains = motion_gains(P, fast)
    assert gains[0] == pytest.approx(1.0 * 1.02)  # d1 moves every point as fast as itself
    peak = float(speed_bound(gains, fast.velocity).max())
    assert _fastest_point(fast.position, 0.0005) <= peak  # the bound bounds
    slow_program = scaled(program, 0.25)
    assert slow_program.segments[0].speed == pytest.approx(0.25)  # type: ignore[union-attr]
    blocks, end = compile_program(slow_program, HOME, P)
    slow = sample_blocks(blocks, end, HOME, P)
    assert float(speed_bound(gains, slow.velocity).max()) == pytest.approx(0.25 * peak, rel=0.01)
    assert point_gains(P, HOME[None]).shape == (1, 7)
