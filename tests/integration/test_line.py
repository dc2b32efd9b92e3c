"""The simulated line through a real cell: ``wait`` waits for the line's signals (real and
virtual time), a wait times out naming the signal, the step and its line, signals are forced
and released by an engineer, and the line runs an example recipe back to back.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from cellproc import ROOT, Cell, wait_for

from server.api.schemas import SCHEMA_DIR
from server.client import Agebot, AgebotApiError

HOME = "[600, 0, 60, 30, 63.639, 63.639, 63.639]"
GRIPPER_RECIPE = f"""recipe: line-gripper
units: {{length: mm, angle: deg}}
tool: {{name: gripper, z: 120}}
points:
  home: {{frame: ACS, joints: {HOME}}}
steps:
  - ptp: {{to: home, speed: 40%}}
  - io: {{gripper: close}}
  - wait: {{signal: gripper_closed, state: on, timeout: 5}}
  - io: {{gripper: open}}
  - wait: {{signal: gripper_closed, state: off, timeout: 5}}
"""
"""Waits for what the line sets later: the gripper closed (opened) after its time."""
PART_RECIPE = f"""recipe: line-part
units: {{length: mm, angle: deg}}
points:
  home: {{frame: ACS, joints: {HOME}}}
steps:
  - ptp: {{to: home, speed: 40%}}
  - wait: {{signal: part_present, state: on, timeout: 2}}
  - ptp: {{to: {{frame: ACS, joints: [650, 0, 60, 30, 63.639, 63.639, 63.639]}}, speed: 40%}}
"""
"""A wait for a part (line 7) with a timeout of 2 s."""
EXAMPLE = ROOT / "recipes" / "degrease-housing.yaml"


def validate(reply: dict[str, Any], name: str) -> None:
    jsonschema.validate(reply, json.loads((SCHEMA_DIR / name).read_text()))


class Events:
    """The cell's events, collected while the test runs."""

    def __init__(self, robot: Agebot) -> None:
        self.seen: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._sub = robot.subscribe_events(self._add)

    def _add(self, event: dict[str, Any]) -> None:
        with self._lock:
            self.seen.append(event)

    def signals(self) -> list[tuple[float, str, bool, str]]:
        """``(t, signal, state, source)`` of the signal changes seen."""
        with self._lock:
            return [(e["t"], e["signal"], e["state"], e["source"]) for e in self.seen
                    if e["kind"] == "io" and "signal" in e]

    def markers(self) -> list[tuple[float, str, str]]:
        """``(t, name, value)`` of the program's I/O markers passed."""
        with self._lock:
            return [(e["t"], e["name"], e["value"]) for e in self.seen
                    if e["kind"] == "io" and "name" in e]

    def close(self) -> None:
        self._sub.close()


def _ready(robot: Agebot) -> None:
    robot.acquire()
    if robot.state()["state"] in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        robot.enable()


def _gripper_run_waits_for_the_line(robot: Agebot) -> None:
    """Run GRIPPER_RECIPE: each wait ends only once the line reported the signal."""
    robot.upload_recipe(GRIPPER_RECIPE)
    events = Events(robot)
    try:
        reply = robot.run_recipe("line-gripper", wait=True, timeout=120.0)
        assert reply["outcome"] == "completed", reply
        assert wait_for(lambda: len(events.signals()) >= 6, 10.0), events.signals()
        # (home is over the load station: the gripper also picks the waiting part there and
        # puts it back)
        signals = [s for s in events.signals() if s[1].startswith("gripper")]
        markers = events.markers()
    finally:
        events.close()
    closed = next(t for t, name, state, src in signals if name == "gripper_closed" and state)
    opened = next(t for t, name, state, src in signals if name == "gripper_closed"
                  and not state)
    close_at = next(t for t, name, value in markers if value == "gripper=close")
    open_at = next(t for t, name, value in markers if value == "gripper=open")
    assert [s[1:] for s in signals] == [("gripper", True, "program"),
                                        ("gripper_closed", True, "simulated"),
                                        ("gripper", False, "program"),
                                        ("gripper_closed", False, "simulated")]
    # the line closed the gripper its closing time (0.3 s, cell.yaml) after the output, and
    # the program went on to open it only then: it waited
    assert closed == pytest.approx(close_at + 0.3, abs=1e-6)
    assert open_at >= closed
    assert opened == pytest.approx(open_at + 0.3, abs=1e-6)
    state = robot.state()
    assert state["io"]["gripper"] is False and state["io"]["gripper_closed"] is False
    assert state["state"] == "standby" and state["alarms"] == []


# -- virtual time (its own cell, before the real-time one starts) -----------------------------
def test_in_virtual_time_waits_hold_and_an_example_runs_back_to_back(tmp_path: Path) -> None:
    cell = Cell(tmp_path / "vt", virtual_time=True)
    try:
        cell.wait_ready(60.0).close()
        with cell.engineer() as robot:
            _ready(robot)
            _gripper_run_waits_for_the_line(robot)
            robot.upload_recipe(EXAMPLE.read_text(encoding="utf-8"))
            before = robot.state()["line"]
            assert before["part"] == "load" and before["cycles"] == 0
            for k in (1, 2):
                reply = robot.run_recipe("degrease-housing", wait=True, timeout=300.0)
                assert reply["outcome"] == "completed", reply
                line = robot.state()["line"]
                assert line["cycles"] == k, line
            # two parts unloaded: a rate; the next part already waits at the load station
            assert line["parts_per_hour"] is not None and line["parts_per_hour"] > 0
            assert line["part"] == "load" and robot.state()["io"]["part_present"] is True
    finally:
        cell.stop()


# -- real time ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    c = Cell(tmp_path_factory.mktemp("line"))
    try:
        c.wait_ready(60.0).close()
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def robot(cell: Cell) -> Iterator[Agebot]:
    with cell.engineer() as r:
        _ready(r)
        yield r


@pytest.fixture(autouse=True)
def nothing_forced_after(request: pytest.FixtureRequest) -> Iterator[None]:
    yield
    if "robot" in request.fixturenames:
        r: Agebot = request.getfixturevalue("robot")
        for name in r.state().get("io_forced") or []:
            r.io_release(name)


def test_the_signals_are_listed_and_published_in_the_state(robot: Agebot) -> None:
    listed = robot.call("io/list")
    validate(listed, "reply.io.list.json")
    signals = {s["name"]: s for s in listed["signals"]}
    assert signals["part_present"] == {"name": "part_present", "direction": "input",
                                       "state": True, "forced": False, "source": "simulated"}
    assert signals["gripper"]["direction"] == "output"
    assert signals["gripper"]["source"] == "program"
    for chamber in ("washing", "rinsing", "drying"):
        assert signals[f"chamber_ready.{chamber}"]["state"] is True
        for output in ("spray", "rinse", "air", "dryer", "ultrasonic"):
            assert signals[f"{output}.{chamber}"]["direction"] == "output"
    state = robot.state()
    validate(state, "state.json")
    assert state["io"] == {name: s["state"] for name, s in signals.items()}
    assert state["io_forced"] == []
    assert state["line"] == {"cycles": 0, "parts_per_hour": None, "part": "load"}


def test_in_real_time_a_wait_holds_until_the_line_sets_the_signal(robot: Agebot) -> None:
    _gripper_run_waits_for_the_line(robot)


def test_a_wait_holds_the_robot_still_until_a_forced_input_is_released(robot: Agebot) -> None:
    robot.upload_recipe(PART_RECIPE.replace("timeout: 2", "timeout: 30"))
    robot.io_force("part_present", False)
    run = robot.run_recipe("line-part")
    try:
        assert wait_for(lambda: robot.state()["program"].get("step_path") == "steps[1]", 30.0)
        standing = robot.state()
        wait_for(lambda: robot.state()["t"] > standing["t"] + 1.0, 10.0)
        held = robot.state()
        # a second later it still stands at the wait, streaming standstill setpoints
        assert held["state"] == "moving" and held["program"]["step_path"] == "steps[1]"
        assert held["joints_cmd"] == standing["joints_cmd"]
        assert held["alarms"] == [] and all(d["fault"] is None for d in held["drives"])
        robot.io_release("part_present")
        result = robot.wait_motion(run["motion_id"], timeout=60.0)
        assert result["outcome"] == "done", result
    finally:
        if robot.state()["state"] == "moving":
            robot.abort()


def test_a_wait_that_times_out_fails_the_run_and_the_robot_stands(robot: Agebot) -> None:
    robot.upload_recipe(PART_RECIPE)
    robot.io_force("part_present", False)
    with pytest.raises(AgebotApiError) as refused:
        robot.run_recipe("line-part", wait=True, timeout=120.0)
    message = str(refused.value)
    assert "recipe 'line-part' failed" in message
    assert ("wait at steps[1] (line 7) timed out: part_present did not become on within "
            "timeout = 2 s") in message
    state = robot.state()
    assert state["state"] == "standby" and state["alarms"] == []
    assert all(d["fault"] is None and d["state"] == "Operation enabled"
               for d in state["drives"]), state["drives"]
    run = robot.recipe_runs()[0]
    assert run["outcome"] == "failed" and "part_present" in run["detail"]["error"]


def test_pause_and_abort_at_a_wait(robot: Agebot) -> None:
    robot.upload_recipe(PART_RECIPE.replace("timeout: 2", "timeout: 30"))
    robot.io_force("part_present", False)
    run = robot.run_recipe("line-part")
    assert wait_for(lambda: robot.state()["program"].get("step_path") == "steps[1]", 30.0)
    robot.pause()
    assert wait_for(lambda: robot.state()["program"]["paused"], 5.0)
    robot.resume()
    assert wait_for(lambda: not robot.state()["program"]["paused"], 5.0)
    robot.abort()
    with pytest.raises(AgebotApiError, match="aborted"):
        robot.wait_motion(run["motion_id"], timeout=30.0)
    assert wait_for(lambda: robot.state()["state"] == "standby", 10.0)


def test_an_estop_at_a_wait_stops_the_run_and_leaves_no_chamber_output_on(
        robot: Agebot) -> None:
    chamber_wait = f"""recipe: line-chamber
units: {{length: mm, angle: deg}}
points:
  home: {{frame: ACS, joints: {HOME}}}
  above_wash: {{frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}}
steps:
  - ptp: {{to: home, speed: 40%}}
  - ptp: {{to: above_wash, speed: 40%}}
  - chamber:
      name: washing
      steps:
        - io: {{spray: on}}
        - wait: {{signal: part_present, state: on, timeout: 30}}
        - io: {{spray: off}}
"""
    robot.upload_recipe(chamber_wait)
    robot.io_force("part_present", False)
    run = robot.run_recipe("line-chamber")
    assert wait_for(lambda: robot.state()["program"].get("step_path")
                    == "steps[2].chamber.steps[1]", 60.0)
    state = robot.state()
    assert state["io"]["spray.washing"] is True
    assert state["io"]["chamber_ready.washing"] is False  # busy while its spray is on
    robot.estop()
    with pytest.raises(AgebotApiError, match="stopped"):
        robot.wait_motion(run["motion_id"], timeout=30.0)
    state = robot.state()
    assert state["state"] == "estop" and state["io"]["spray.washing"] is False
    assert state["program"]["outputs"].get("spray") == "off"
    robot.io_release("part_present")
    robot.reset()
    robot.enable()
    assert robot.state()["state"] == "standby"


def test_forcing_needs_an_engineer_and_good_names(cell: Cell, robot: Agebot) -> None:
    # the line at rest (a chamber a test before used is ready again after its recovery)
    assert wait_for(lambda: all(robot.state()["io"][f"chamber_ready.{c}"]
                                for c in ("washing", "rinsing", "drying")), 10.0)
    forced = robot.io_force("chamber_ready.rinsing", False)
    validate(forced, "reply.io.force.json")
    assert forced == {"ok": True, "signal": "chamber_ready.rinsing", "state": False,
                      "forced": True}
    row = {s["name"]: s for s in robot.io_list()}["chamber_ready.rinsing"]
    assert row == {"name": "chamber_ready.rinsing", "direction": "input", "state": False,
                   "forced": True, "source": "forced"}
    assert robot.state()["io_forced"] == ["chamber_ready.rinsing"]
    validate(robot.io_release("chamber_ready.rinsing"), "reply.io.release.json")
    assert robot.state()["io"]["chamber_ready.rinsing"] is True
    before = robot.io_list()
    with pytest.raises(AgebotApiError, match=r"signal = 'laser' is not a signal of the line "
                       r"\(signals: part_present, gripper_closed, chamber_ready.washing"):
        robot.io_force("laser", True)
    with pytest.raises(AgebotApiError, match=r"state = 'on' must be true or false"):
        robot.call("io/force", signal="gripper", state="on")
    with pytest.raises(AgebotApiError, match=r"signal = None is not a signal"):
        robot.call("io/release")
    assert robot.io_list() == before
    with cell.login("operator") as operator:
        with pytest.raises(AgebotApiError, match=r"io/force refused: needs the engineer role"):
            operator.io_force("gripper", True)
        assert operator.io_list() == before  # a viewer's read
    assert robot.io_list() == before
