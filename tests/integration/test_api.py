"""The Zenoh API against a real cell: ``agebot serve --headless`` with seven drive processes.

The test process is a separate script process; every reply is validated against the JSON
Schemas in ``server/api/schemas/``.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import jsonschema
import pytest
from cellproc import CLEAR_POSE, ROOT, Cell, wait_for

from server.api.schemas import SCHEMA_DIR, stale
from server.bus import keys
from server.client import Agebot, AgebotApiError

HOME_X_MM = None


def schema(name: str) -> dict:
    return json.loads((SCHEMA_DIR / name).read_text())


def validate(reply: dict, verb: str) -> None:
    jsonschema.validate(reply, schema(f"reply.{verb.replace('/', '.')}.json"))


def validate_error(reply: dict) -> None:
    jsonschema.validate(reply, schema("error.json"))


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    c = Cell(tmp_path_factory.mktemp("api"))
    try:
        robot = c.wait_ready(60.0)
        robot.acquire()
        robot.set_mode("t1")  # these tests jog; moves run slowed to 250 mm/s
        robot.release()
        robot.close()
        yield c
    finally:
        c.stop()


@pytest.fixture()
def robot(cell: Cell):
    r = cell.client("pytest")
    yield r
    try:
        if r._lease is None:
            r.acquire()
        r.call("jog", stop=True)
        state = r.state()["state"]
        if state in ("estop", "error_stop"):
            r.reset()
    except AgebotApiError:
        pass
    r.close()


def ready(robot: Agebot) -> None:
    """Hold control and have the robot in standby (after whatever the last test left)."""
    robot.acquire()
    state = robot.state()["state"]
    if state in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        robot.enable()
    assert robot.state()["state"] == "standby"


def raw(robot: Agebot, verb: str, payload: bytes) -> dict:
    """A query with a hand-made payload (bad JSON, NaN), bypassing the client's checks."""
    for reply in robot.session.get(keys.api_key(robot.robot_id, verb), payload=payload,
                                   timeout=5.0):
        return json.loads(reply.ok.payload.to_bytes())
    raise AssertionError("no reply")


def test_schema_files_are_current() -> None:
    assert stale() == []


def test_state_reply_matches_schema(robot: Agebot) -> None:
    reply = robot.call("state")
    validate(reply, "state")
    assert reply["state"]["state"] == "disabled"
    assert len(reply["state"]["drives"]) == 7


def test_state_publication_rate_and_schema(robot: Agebot) -> None:
    got: list[dict] = []
    sub = robot.subscribe_state(got.append)
    time.sleep(1.0)
    sub.close()
    assert len(got) >= 20, f"only {len(got)} state messages in 1 s"
    jsonschema.validate(got[-1], schema("state.json"))
    # each snapshot once (only a loop that stalls 30 ms has its last one sent again)
    distinct = len({m["t"] for m in got})
    assert distinct >= 0.9 * len(got), f"{len(got)} messages, {distinct} snapshots"


def test_bad_json_unknown_verb_and_nan(robot: Agebot) -> None:
    bad = raw(robot, "override", b"{not json")
    validate_error(bad)
    assert "not valid JSON" in bad["error"]
    bad_state = raw(robot, "state", b"{not json")  # its reply is made once per snapshot
    validate_error(bad_state)
    assert "not valid JSON" in bad_state["error"]
    unknown = raw(robot, "fly", b"{}")
    validate_error(unknown)
    assert "unknown verb 'fly'" in unknown["error"]
    nan = raw(robot, "kinematics/forward", b'{"joints": [NaN, 0, 90, 0, 63, 63, 63]}')
    validate_error(nan)
    assert "NaN" in nan["error"]


def test_state_is_never_older_than_a_command_or_the_holder(robot: Agebot) -> None:
    # the reply is encoded once per snapshot and holder (ApiService.state_json): a new holder
    # and the result of a command must show in the very next query, and a bad payload is
    # still refused
    robot.acquire()
    assert robot.state()["control"]["holder"] == "pytest"
    for percent in (37.0, 100.0):
        robot.set_override(percent)
        assert robot.state()["override"] == pytest.approx(percent)
    robot.release()
    assert robot.state()["control"]["holder"] is None
    bad = raw(robot, "state", b"[1, 2]")
    validate_error(bad)
    assert "must be a JSON object" in bad["error"]


def test_a_waited_move_ends_with_the_measured_joints_at_the_target(robot: Agebot) -> None:
    """``"wait": true`` answers once every drive has played the last setpoint, the look-ahead
    (24 ms) after the controller computed it: the measured joints are then at the target.
    Answered at the computed end, d1 was still ~50 um short (a jerk-limited arrival)."""
    ready(robot)
    robot.move_ptp(CLEAR_POSE, speed=0.5)  # from home, th1 + 4 deg swings into a wall
    start = robot.state()["joints"]
    goal = [start[0] + 80.0, start[1] + 4.0, *start[2:]]  # d1 mm, th1 deg
    for target in (goal, start):
        reply = robot.move_ptp(target, speed=0.5)
        state = robot.state()
        assert reply["outcome"] == "done" and state["state"] == "standby", (reply, state)
        assert state["joints"] == pytest.approx(target, abs=0.005), state["drives"]


def test_motion_needs_the_lease_and_names_the_holder(cell: Cell, robot: Agebot) -> None:
    with pytest.raises(AgebotApiError, match="nobody holds it"):
        robot.enable()
    other = cell.client("other-script")
    try:
        validate(other.acquire(), "control/acquire")
        with pytest.raises(AgebotApiError, match="control is held by 'other-script'"):
            robot.acquire()
        with pytest.raises(AgebotApiError, match="held by 'other-script'"):
            robot.call("jog", axis="d1", velocity=0.5, lease="forged")
    finally:
        other.release()
        other.close()


def test_enable_jog_and_release_stop(robot: Agebot) -> None:
    robot.acquire()
    if robot.state()["state"] in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        validate(robot.enable(), "enable")
    robot.move_ptp(CLEAR_POSE, speed=0.5)
    start = robot.state()["joints"][0]
    with robot.jog("d1", 1.0):
        time.sleep(0.6)
    released = time.monotonic()
    assert wait_for(lambda: robot.state()["state"] == "standby", 2.0)
    stopped_after = time.monotonic() - released
    moved = robot.state()["joints"][0] - start
    assert moved > 50.0, f"d1 moved only {moved} mm"
    assert stopped_after < 1.0
    assert wait_for(lambda: all(abs(v) < 0.05 for v in robot.state()["joint_velocities"]), 1.0)


def test_unrenewed_jog_stops_within_200_ms_plus_stop_time(robot: Agebot) -> None:
    ready(robot)
    robot.move_ptp(CLEAR_POSE, speed=0.5)
    robot.jog_renew("d1", 1.0)  # one message, never renewed
    t0 = time.monotonic()
    assert wait_for(lambda: robot.state()["state"] == "standby", 3.0)
    # 200 ms hold + jerk-limited ramp from 0.375 m/s (~0.3 s) + one state period
    assert time.monotonic() - t0 < 0.2 + 0.5 + 0.1


def test_unknown_axis_and_velocity_range(robot: Agebot) -> None:
    robot.acquire()
    with pytest.raises(AgebotApiError, match=r"axis = 'th9' is not a ACS coordinate"):
        robot.jog_renew("th9", 0.5)
    with pytest.raises(AgebotApiError, match=r"velocity = 3 .* is outside -1\.\.1"):
        robot.jog_renew("d1", 3.0)
    reply = raw(robot, "override", json.dumps({"value": 150, "lease": robot._lease}).encode())
    validate_error(reply)
    assert "value = 150 % is outside 0..100 %" in reply["error"]


def test_kinematics_round_trip_and_unreachable(robot: Agebot) -> None:
    fwd = robot.forward([1000.0, 10.0, 80.0, 5.0, 63.6387, 63.6387, 63.6387])
    validate(fwd, "kinematics/forward")
    inv = robot.inverse(fwd["X"])
    validate(inv, "kinematics/inverse")
    assert inv["joints"][2] == pytest.approx(80.0, abs=1e-6)
    with pytest.raises(AgebotApiError, match="unreachable"):
        robot.inverse([-3000.0, 500.0, 1000.0, 90.0, 0.0, 0.0, 0.0])


def test_estop_latches_until_reset_and_is_accepted_from_anyone(cell: Cell,
                                                                robot: Agebot) -> None:
    ready(robot)
    bystander = cell.client("bystander")
    try:
        validate(bystander.estop(), "estop")
    finally:
        bystander.close()
    assert robot.state()["state"] == "estop"
    with pytest.raises(AgebotApiError, match="E-stop is latched"):
        robot.jog_renew("d1", 0.5)
    with pytest.raises(AgebotApiError, match="reset first"):
        robot.enable()
    time.sleep(0.5)
    assert robot.state()["state"] == "estop"
    validate(robot.reset(), "reset")
    validate(robot.enable(), "enable")


SCRIPT = """
import sys, time
from server.client import Agebot
robot = Agebot(connect=sys.argv[1], robot_id=sys.argv[2], name="doomed-script")
robot.acquire()
robot.jog_renew("d1", 1.0)
print("jogging", flush=True)
while True:
    robot.jog_renew("d1", 1.0)
    time.sleep(0.05)
"""


def test_script_that_dies_while_jogging_leaves_robot_stopped(cell: Cell, robot: Agebot) -> None:
    ready(robot)
    robot.move_ptp(CLEAR_POSE, speed=0.5)
    robot.release()
    script = subprocess.Popen([sys.executable, "-c", SCRIPT, cell.endpoint, cell.robot_id],
                              cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    try:
        assert script.stdout is not None
        line = script.stdout.readline().strip()
        assert line == "jogging", script.stderr.read() if script.stderr else ""
        assert wait_for(lambda: robot.state()["state"] == "moving", 3.0)
        script.kill()
        killed = time.monotonic()
        assert wait_for(lambda: robot.state()["state"] == "standby", 3.0)
        assert time.monotonic() - killed < 0.2 + 0.5 + 0.1
        assert wait_for(lambda: all(abs(v) < 0.05 for v in robot.state()["joint_velocities"]),
                        1.0)
        assert wait_for(lambda: robot.state()["control"]["holder"] is None, 2.0)
    finally:
        script.kill()
        script.wait()
