"""The simulated line (server/controller/line.py): pure logic on a given clock."""

from __future__ import annotations

import pytest

from server.controller.line import Change, Line, LineConfig

CHAMBERS = ("washing", "rinsing")
CONFIG = LineConfig(part_interval=5.0, gripper_close_time=0.3, gripper_open_time=0.2,
                    chamber_recovery=2.0)


class Robot:
    """Where the tool is (the line asks when it picks or puts down)."""

    place: str | None = "load"

    def __call__(self) -> str | None:
        return self.place


def _line() -> tuple[Line, Robot]:
    robot = Robot()
    return Line(CHAMBERS, CONFIG, robot), robot


def test_signals_and_their_start_states() -> None:
    line, _ = _line()
    assert line.inputs == ("part_present", "gripper_closed", "chamber_ready.washing",
                           "chamber_ready.rinsing")
    assert line.outputs[0] == "gripper" and "spray.washing" in line.outputs
    assert "ultrasonic.rinsing" in line.outputs and len(line.outputs) == 1 + 5 * 2
    snap = line.snapshot()
    assert snap["io"]["part_present"] and snap["io"]["chamber_ready.washing"]
    assert not snap["io"]["gripper"] and not snap["io"]["gripper_closed"]
    assert snap["io_forced"] == [] and snap["line"] == {"cycles": 0, "part": "load",
                                                        "parts_per_hour": None}
    rows = {r["name"]: r for r in line.listing()}
    assert rows["gripper"] == {"name": "gripper", "direction": "output", "state": False,
                               "forced": False, "source": "program"}
    assert rows["part_present"]["source"] == "simulated"


def test_the_gripper_closes_after_its_time_and_picks_the_part_at_load() -> None:
    line, _ = _line()
    assert line.set_output("gripper", True, 1.0) == [Change(1.0, "gripper", True, "program")]
    assert line.advance(1.29) == []
    changes = line.advance(1.31)
    assert [(c.t, c.signal, c.state) for c in changes] == [
        (pytest.approx(1.3), "gripper_closed", True), (pytest.approx(1.3), "part_present",
                                                        False)]
    assert line.part == "gripper"
    # a new part is at the load station the part interval after the pick
    assert line.advance(6.29) == []
    assert [c.signal for c in line.advance(6.31)] == ["part_present"]
    assert line.state("part_present") and line.part == "gripper"


def test_a_part_put_down_at_unload_is_a_cycle_and_the_rate_follows() -> None:
    line, robot = _line()
    for k in range(3):
        t0 = 100.0 * k
        robot.place = "load"
        line.advance(t0)
        line.set_output("gripper", True, t0)
        line.advance(t0 + 1.0)
        assert line.part == "gripper"
        robot.place = "unload"
        line.set_output("gripper", False, t0 + 60.0)
        line.advance(t0 + 60.1)
        assert line.part == "gripper"  # still opening
        line.advance(t0 + 60.3)
        assert line.cycles == k + 1
    assert line.parts_per_hour == pytest.approx(36.0)
    assert line.snapshot()["line"]["cycles"] == 3


def test_no_pick_away_from_load_or_without_a_part_and_a_drop_is_no_cycle() -> None:
    line, robot = _line()
    robot.place = "washing"
    line.set_output("gripper", True, 0.0)
    line.advance(1.0)
    assert line.state("gripper_closed") and line.part == "load"
    line.set_output("gripper", False, 2.0)
    line.advance(3.0)
    robot.place = "load"
    line.set_output("gripper", True, 4.0)
    line.advance(5.0)
    assert line.part == "gripper"
    robot.place = None
    line.set_output("gripper", False, 6.0)
    line.advance(7.0)
    assert line.cycles == 0 and line.part == "none"
    line.advance(9.5)  # the next part came 5 s after the pick
    assert line.part == "load"


def test_a_chamber_is_busy_while_an_output_is_on_and_ready_after_its_recovery() -> None:
    line, _ = _line()
    line.set_output("spray.washing", True, 10.0)
    assert not line.state("chamber_ready.washing") and line.state("chamber_ready.rinsing")
    line.set_output("air.washing", True, 11.0)
    line.set_output("spray.washing", False, 12.0)
    line.advance(20.0)
    assert not line.state("chamber_ready.washing")  # air still on
    line.set_output("air.washing", False, 21.0)
    assert line.advance(22.9) == []
    assert [c.signal for c in line.advance(23.0)] == ["chamber_ready.washing"]
    line.set_output("rinse.rinsing", True, 30.0)
    line.chamber_outputs_off(31.0)
    assert not line.state("rinse.rinsing")
    line.advance(33.0)
    assert line.state("chamber_ready.rinsing")


def test_forcing_overrides_the_simulation_until_released() -> None:
    line, _ = _line()
    assert line.force("part_present", False, 1.0) == [
        Change(1.0, "part_present", False, "forced")]
    assert line.snapshot()["io_forced"] == ["part_present"]
    line.set_output("gripper", True, 2.0)
    line.advance(3.0)
    assert line.part == "load"  # nothing to pick: the forced input says no part
    assert line.release("part_present", 4.0) == [
        Change(4.0, "part_present", True, "simulated")]
    # a forced output drives the line like the program's
    line.set_output("gripper", False, 5.0)
    line.advance(6.0)
    line.force("gripper", True, 7.0)
    changes = line.advance(7.5)
    assert [c.signal for c in changes] == ["gripper_closed", "part_present"]
    assert line.source("gripper") == "forced" and line.part == "gripper"
    # forcing to the state it has changes nothing visible
    assert line.force("gripper", True, 8.0) == []
    with pytest.raises(KeyError):
        line.force("laser", True, 9.0)


def test_the_config_is_checked_naming_key_and_value() -> None:
    assert LineConfig.from_config(None) == LineConfig()
    assert LineConfig.from_config({"part_interval": 8}).part_interval == 8
    with pytest.raises(ValueError, match=r"line.part_interval = -1 must be a time in 0..3600"):
        LineConfig.from_config({"part_interval": -1})
    with pytest.raises(ValueError, match=r"line.parts: unknown key"):
        LineConfig.from_config({"parts": 1})
    with pytest.raises(ValueError, match=r"part_at_start = 'yes' must be true or false"):
        LineConfig.from_config({"part_at_start": "yes"})
