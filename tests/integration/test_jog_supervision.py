"""Jogs against the real cell's walls: a held jog halts before the wall, says why in the state,
and a jog away from it moves; a move or a recipe run whose path would collide is refused (a
real-time cell: controller, seven drive processes, Zenoh)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from cellproc import Cell, fastest_point, trace_array, wait_for

from agebot_core.checks.collision import CollisionModel
from agebot_core.units import joints_from_display
from server.bus.config import load_cell_config, load_robot_config
from server.client import Agebot, AgebotApiError

P, _ = load_robot_config()
MODEL = CollisionModel.for_cell(load_cell_config(), P)
WALL = "jog halted 10 mm before load entry wall: part"
ABOVE_ENTRY_WALL = (210.0, 0.0, 80.0, 10.0, 63.6387, 63.6387, 63.6387)
"""Joints [mm, deg] with the wrist over the load station's entry wall, 239 mm above it (the
part at the gripper 59 mm above it)."""
LOW = (100.0, 0.0, 90.0, 0.0, 63.6387, 63.6387, 63.6387)
"""Joints [mm, deg] 139 mm under home: the part at the gripper hangs below the walls' tops,
40 mm before the load station's entry wall."""


OVER_RINSING = """\
recipe: over-rinsing
units: {length: mm, angle: deg}
tool: {name: gripper, z: 120}
steps:
  - ptp: {to: {frame: PCS, pcs: rinsing, X: [0, 150, 0, 90, 0, 0, 0]}, speed: 50%}
"""
"""A recipe of one PTP to over the rinsing chamber: clear from over the load station, through
the washing chamber's exit wall from low in the washing chamber."""


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    cell = Cell(Path(tmp_path_factory.mktemp("jog-guard")))
    try:
        cell.wait_ready(60.0).close()
        yield cell
    finally:
        cell.stop()


@pytest.fixture(scope="module")
def robot(cell: Cell) -> Iterator[Agebot]:
    with cell.operator("jogger") as r:
        r.set_mode("t1")  # jogs are a T1 function
        yield r


def _clearance(state: dict) -> float:
    theta = joints_from_display(np.asarray(state["joints"], dtype=float))
    return float(MODEL.min_clearance(theta[None])[0])


def _standing(robot: Agebot) -> bool:
    state = robot.state()
    return state["state"] == "standby" and max(abs(v) for v in state["joint_velocities"]) < 0.05


def test_a_held_belt_jog_halts_before_the_wall_and_a_jog_back_moves(robot: Agebot) -> None:
    assert robot.state()["joints"][0] == pytest.approx(100.0, abs=0.5)  # home
    robot.move_ptp(LOW, speed=0.5)
    with robot.jog("d1", 0.5):  # 190 mm/s for 1.5 s: far past the wall, were it not for it
        assert wait_for(lambda: robot.state()["jog_message"] == WALL, 3.0)
        time.sleep(1.0)  # still held against the wall
        held = robot.state()
    assert wait_for(lambda: _standing(robot), 3.0)
    state = robot.state()
    assert state["jog_message"] == WALL and held["jog_message"] == WALL
    assert 110.0 < state["joints"][0] < 135.0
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
    with pytest.raises(AgebotApiError, match=r"move refused: collision: part hits load "
                       r"entry wall \(.*\), overlap .* mm at t = .* s into the move"):
        robot.move_lin(target, speed=200.0)
    after = robot.state()
    assert after["state"] == "standby"
    assert max(abs(a - b) for a, b in zip(after["joints"], before["joints"], strict=True)) < 0.05


def test_in_t1_no_point_of_the_robot_passes_250_mm_s_at_override_100(robot: Agebot) -> None:
    robot.set_override(100.0)
    robot.move_ptp(ABOVE_ENTRY_WALL, speed=0.5)
    robot.call("trace/record", on=True)
    try:
        with robot.jog("th1", 1.0):  # 0.5 rad/s were it not for T1: the part at 0.85 m/s
            time.sleep(1.0)
        assert wait_for(lambda: _standing(robot), 3.0)
        with robot.jog("z", 1.0, frame="MCS"):
            time.sleep(0.6)
        assert wait_for(lambda: _standing(robot), 3.0)
        t0 = time.monotonic()
        robot.move_ptp((1500.0, 0.0, 70.0, 20.0, 63.6387, 63.6387, 63.6387), speed=1.0)
        slowed = time.monotonic() - t0
    finally:
        robot.call("trace/record", on=False)
    assert slowed > 1.2 / 0.25  # 1.2 m along the belt at full speed takes about 1 s
    _header, rows = trace_array(robot.trace_csv())  # t, then the commanded joints
    assert fastest_point(joints_from_display(rows[:, 1:8]), rows[:, 0], P) <= 0.25 * 1.01
    assert robot.state()["alarms"] == []


def test_auto_refuses_jogs_t1_refuses_whole_runs_and_the_mode_holds_while_moving(
        robot: Agebot) -> None:
    robot.set_mode("auto")
    try:
        with pytest.raises(AgebotApiError, match=r"jog refused: the cell is in AUTO, and "
                           r"jogging is a T1 function \(switch the mode to T1 first\)"):
            robot.jog_renew("d1", 0.5)
        with pytest.raises(AgebotApiError, match=r"jog refused: the cell is in AUTO"):
            robot.jog_step("d1", 5.0)
        moving = robot.move_ptp((600.0, *ABOVE_ENTRY_WALL[1:]),
                                speed=0.2, wait=False)
        with pytest.raises(AgebotApiError, match=r"mode refused: .* is running"):
            robot.set_mode("t1")
        robot.wait_motion(moving["motion_id"])
        assert robot.state()["mode"] == "auto"
    finally:
        robot.set_mode("t1")
    with pytest.raises(AgebotApiError, match=r"recipes/run refused: the cell is in T1: a "
                       r"recipe runs in AUTO, or step by step in T1"):
        robot.run_recipe("anything")
    with pytest.raises(AgebotApiError, match=r"mode = 'T2' must be one of auto, t1"):
        robot.set_mode("T2")
    assert robot.state()["mode"] == "t1"


def test_a_recipe_whose_first_motion_from_here_collides_is_refused_before_it_moves(
        cell: Cell, robot: Agebot) -> None:
    # last in this module: once an engineer is added, anonymous clients are viewers
    robot.move_ptp(ABOVE_ENTRY_WALL, speed=0.5)
    robot.release()
    with cell.operator("commissioner", role="engineer") as eng:
        eng.set_mode("auto")  # recipes run in AUTO
        report = eng.upload_recipe(OVER_RINSING)["check"]
        assert report["ok"], report  # checked from over the load station: clear
        eng.move_ptp([-1300.0, 1300.0, 1700.0, 90.0, 0.0, 0.0, 0.0], frame="MCS")
        eng.move_lin([-1300.0, 850.0, 1700.0, 90.0, 0.0, 0.0, 0.0], speed=200.0)
        before = eng.state()
        runs = len(eng.recipe_runs())
        with pytest.raises(AgebotApiError, match=(
                r"recipe 'over-rinsing' refused: its first motion \(steps\[0\]\.ptp, line 5\) "
                r"from where the robot stands: collision: platform hits washing exit wall "
                r"\(.*\), overlap .* mm at t = .* s into the move")):
            eng.run_recipe("over-rinsing")
        after = eng.state()
        assert after["state"] == "standby" and len(eng.recipe_runs()) == runs
        assert max(abs(a - b) for a, b in zip(after["joints"], before["joints"],
                                              strict=True)) < 0.05
        # from over the washing chamber the same run goes
        eng.move_lin([-1300.0, 1300.0, 1700.0, 90.0, 0.0, 0.0, 0.0], speed=200.0)
        assert eng.run_recipe("over-rinsing", wait=True, timeout=60.0)["outcome"] == "completed"
        # in T1 it runs step by step, each step slowed to 250 mm/s at every point
        eng.move_lin([-1300.0, 1300.0, 1700.0, 90.0, 0.0, 0.0, 0.0], speed=200.0)
        eng.set_mode("t1")
        assert eng.run_recipe("over-rinsing", step_mode=True)["step_mode"] is True
        t0 = time.monotonic()
        step = eng.step()
        assert step["outcome"] == "done" and step["finished"], step
        assert time.monotonic() - t0 > 1.2 / 0.25  # 1.2 m along the belt at 250 mm/s
        assert eng.recipe_runs()[0]["outcome"] == "completed"
        assert eng.state()["alarms"] == []
