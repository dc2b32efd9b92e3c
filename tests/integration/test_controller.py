"""Controller and drive processes over Zenoh: moves, observer, faults, reset, virtual time."""

from __future__ import annotations

import hashlib
import os
import signal
import time

import numpy as np
import pytest
from cellproc import Cell, operating, running_cell, trace_array, wait_for

from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.units import joints_to_display
from server.client import Agebot, AgebotApiError

TARGET = [1600.0, 10.0, 60.0, 30.0, 63.6387, 63.6387, 63.6387]  # the path there clears every wall


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    yield from running_cell(tmp_path_factory.mktemp("ctl"))


@pytest.fixture()
def robot(cell: Cell):
    yield from operating(cell, "pytest-ctl", role="engineer")  # injects drive faults


def test_ptp_tracks_and_observer_matches_at_standstill(robot: Agebot) -> None:
    start = robot.state()["joints"]
    result = robot.move_ptp(TARGET, speed=0.4)
    assert result["outcome"] == "done"
    time.sleep(0.3)
    state = robot.state()
    np.testing.assert_allclose(state["joints"], TARGET, atol=1e-3)
    for drive in state["drives"]:
        assert drive["state"] == "Operation enabled"
        assert abs(drive["following_error"]) < 0.05
    # measured X (SM forward kinematics + wrist observer) equals commanded X at standstill
    x_act, x_cmd = np.array(state["X"]), np.array(state["X_cmd"])
    assert np.max(np.abs(np.radians(x_act[3:] - x_cmd[3:]))) < 1e-6
    robot.move_ptp(start, speed=0.4)


def test_killed_drive_stops_the_others_within_limits_and_reset_recovers(
        cell: Cell, robot: Agebot) -> None:
    robot.call("trace/record", on=True)
    moving = robot.move(type="ptp", frame="ACS", target=TARGET, speed=0.5, wait=False)
    assert wait_for(lambda: robot.state()["state"] == "moving", 2.0)
    time.sleep(0.6)
    pid = cell.drive_pid("th2")
    t_before = robot.state()["t"]  # controller time of the last snapshot (<= 20 ms old)
    os.kill(pid, signal.SIGKILL)
    killed = time.monotonic()
    assert wait_for(lambda: robot.state()["state"] == "error_stop", 1.0)
    assert time.monotonic() - killed < 0.5
    with pytest.raises(AgebotApiError, match="stopped"):
        robot.wait_motion(moving["motion_id"], timeout=5.0)
    time.sleep(1.5)
    robot.call("trace/record", on=False)
    _header, rows = trace_array(robot.trace_csv())
    alarms = robot.state()["alarms"]
    lost = [a for a in alarms if a["code"] == "drive_lost" and a["axis"] == "th2"]
    assert lost and "liveliness token is gone" in lost[0]["text"], alarms
    t_detect = lost[0]["t"]
    # a killed drive is seen within 100 ms (its link closes; no 10 s lease), plus the age
    # of the snapshot read before the kill
    assert t_detect - t_before < 0.1 + 0.05, (t_before, t_detect)
    t = rows[:, 0]
    cmd = rows[:, 1:8]
    dt = np.diff(t)[:, None]
    vel = np.diff(cmd, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt[1:]
    scale = joints_to_display(np.eye(7)).diagonal()
    others = [i for i in range(7) if i != 2]
    after = t[1:] >= t_detect
    speed = np.abs(vel[:, others])
    k0 = int(np.argmax(after))
    # every other axis decelerates within 50 ms of detection and ends at rest
    k50 = int(np.searchsorted(t[1:], t_detect + 0.05))
    moving_axes = [j for j, i in enumerate(others) if speed[k0, j] > 1e-3]
    for j in moving_axes:
        assert speed[k50, j] < speed[k0, j], f"axis {others[j]} did not start stopping"
    assert np.all(speed[-1] < 1e-6)
    # and no limit is exceeded while stopping (1 % tolerance on the 2 kHz samples)
    assert np.all(np.abs(vel[k0:, others]) <= P.max_velocity[others] * scale[others] * 1.01)
    assert np.all(np.abs(acc[k0:, others]) <= P.max_acceleration[others] * scale[others] * 1.01)
    # a dead drive keeps the cell in error stop; restart it, then reset
    with pytest.raises(AgebotApiError, match="th2 not connected"):
        robot.reset()
    stood = robot.state()["drives"][2]["position"]
    robot.drives_restart("th2")
    assert wait_for(lambda: robot.state()["drives"][2]["alive"], 30.0)
    # the simulated drive comes back where its axis stood, and the command follows it
    assert robot.state()["drives"][2]["position"] == pytest.approx(stood, abs=1e-6)
    robot.reset()
    robot.enable()
    assert robot.state()["state"] == "standby", robot.state()["alarms"]


def test_following_error_fault_stops_the_robot_and_never_clears_itself(robot: Agebot) -> None:
    robot.inject_fault("d1", "following_error")
    assert wait_for(lambda: robot.state()["state"] == "error_stop", 2.0)
    state = robot.state()
    assert "following error" in state["drives"][0]["fault"]
    time.sleep(1.0)
    assert robot.state()["state"] == "error_stop"
    assert robot.state()["drives"][0]["fault"] is not None
    robot.reset()  # clears the injected cause and resets the fault
    robot.enable()
    assert robot.state()["state"] == "standby", robot.state()["alarms"]
    assert all(d["fault"] is None for d in robot.state()["drives"])


def test_virtual_time_is_deterministic(tmp_path) -> None:
    digests = []
    for k in range(2):
        c = Cell(tmp_path / f"vt{k}", virtual_time=True)
        try:
            r = c.wait_ready(60.0)
            r.acquire()
            r.enable()
            r.call("trace/record", on=True)
            r.move_ptp(TARGET, speed=0.5)
            r.call("trace/record", on=False)
            csv_text = r.trace_csv()
            r.close()
        finally:
            c.stop()
        assert csv_text.count("\n") > 1000
        digests.append(hashlib.sha256(csv_text.encode()).hexdigest())
    assert digests[0] == digests[1]
