"""The rows of docs/faults.md that test_controller.py and test_api.py do not cover yet.

Each fault is injected into a real cell while the robot moves: the reaction comes in time, no
axis exceeds its limits while it stops, and a reset brings the cell back to standby.
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cellproc import ROOT, Cell, operating, running_cell, wait_for

from agebot_core.params import AXIS_NAMES
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.units import joints_to_display
from server.bus.zenoh_session import free_tcp_endpoint
from server.client import Agebot, AgebotApiError

# high over the chambers: the PTPs from home and between FAR and NEAR clear every wall
FAR = [1600.0, 10.0, 60.0, 30.0, 63.6387, 63.6387, 63.6387]
NEAR = [700.0, -5.0, 70.0, 20.0, 63.6387, 63.6387, 63.6387]


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    yield from running_cell(tmp_path_factory.mktemp("faults"))


@pytest.fixture()
def robot(cell: Cell):
    yield from operating(cell, "pytest-faults", role="engineer")  # injects drive faults


def _start_move(robot: Agebot) -> None:
    """A PTP between FAR and NEAR, whichever is further; returns once it moves."""
    joints = robot.state()["joints"]
    target = FAR if abs(joints[0] - FAR[0]) > abs(joints[0] - NEAR[0]) else NEAR
    robot.call("trace/record", on=True)
    robot.move(type="ptp", frame="ACS", target=target, speed=0.5, wait=False)
    assert wait_for(lambda: robot.state()["state"] == "moving", 2.0)
    time.sleep(0.4)


def _assert_stopped_within_limits(robot: Agebot, skip: int) -> None:
    """Every other axis came to rest without exceeding its velocity/acceleration limits.

    Judged while its drive holds the command (Operation enabled): once power is off the
    command follows the measured position (follow-up), which is no motion command.
    """
    time.sleep(1.0)
    robot.call("trace/record", on=False)
    csv = robot.trace_csv()
    header = csv.splitlines()[0].split(",")
    rows = np.loadtxt(io.StringIO(csv), delimiter=",", skiprows=1)
    first_state = header.index("d1_state")
    t, cmd, states = rows[:, 0], rows[:, 1:8], rows[:, first_state:first_state + 7]
    dt = np.diff(t)[:, None]
    vel = np.diff(cmd, axis=0) / dt
    acc = np.diff(vel, axis=0) / dt[1:]
    scale = joints_to_display(np.eye(7)).diagonal()
    enabled = states == 4  # CiA 402 Operation enabled
    for i in (i for i in range(7) if i != skip):
        held_v = enabled[1:, i] & enabled[:-1, i]
        held_a = held_v[1:] & held_v[:-1]
        assert held_v.any()
        assert np.all(np.abs(vel[held_v, i]) <= P.max_velocity[i] * scale[i] * 1.01), i
        assert np.all(np.abs(acc[held_a, i]) <= P.max_acceleration[i] * scale[i] * 1.01), i
    # power removed after the stop (the skipped axis's state is the last its drive reported:
    # a lost drive's "enabled" stays in the trace until it reports again)
    others = [i for i in range(7) if i != skip]
    assert not enabled[-1, others].any()
    # at rest when power went off: power may go in the cycle the brake ends, whose last step
    # is a jerk-limited one, J dt^3 / 6 (0.6 nm on d1: 0.00125 mm/s over the cycle)
    last = np.flatnonzero(enabled[:, others].any(axis=1))[-1]
    last_step = P.max_jerk * scale * float(np.median(dt)) ** 2
    assert np.all(np.abs(vel[last - 1]) <= last_step), (vel[last - 1], last_step)


def _reset_to_standby(robot: Agebot) -> None:
    robot.reset()
    robot.enable()
    state = robot.state()
    assert state["state"] == "standby", state["alarms"]
    assert all(d["fault"] is None for d in state["drives"]), (state["drives"], state["alarms"])


def test_frozen_drive_is_lost_within_its_timeout_and_the_cell_recovers(cell: Cell,
                                                                      robot: Agebot) -> None:
    _start_move(robot)
    pid = cell.drive_pid("th3")
    os.kill(pid, signal.SIGSTOP)
    frozen = time.monotonic()
    try:
        assert wait_for(lambda: robot.state()["state"] == "error_stop", 2.0)
        assert time.monotonic() - frozen < 0.2 + 0.3  # ACTUAL_TIMEOUT_S + the state's period
        lost = [a for a in robot.state()["alarms"] if a["code"] == "drive_lost"]
        assert lost and lost[0]["axis"] == "th3" and "no actual for more than 200 ms" in \
            lost[0]["text"], robot.state()["alarms"]
    finally:
        os.kill(pid, signal.SIGCONT)
    _assert_stopped_within_limits(robot, skip=3)
    # thawed, it answers again (with its own watchdog fault from the missed setpoints)
    assert wait_for(lambda: robot.state()["drives"][3]["alive"], 5.0)
    _reset_to_standby(robot)


def _drive_link(cell: Cell, pid: int) -> int:
    """Local port of the one TCP connection from process ``pid`` to the cell's router."""
    out = subprocess.run(["ss", "-tnpH", "state", "established", "dst", f"127.0.0.1:{cell.port}"],
                         capture_output=True, text=True, check=True).stdout
    ports = [int(line.split()[2].rsplit(":", 1)[1]) for line in out.splitlines()
             if f"pid={pid}," in line]
    assert len(ports) == 1, out  # a Zenoh client has one link to its router
    return ports[0]


def _cut_link(cell: Cell, port: int) -> None:
    """Destroy both ends of the router link from local ``port`` (``ss -K``), processes kept.

    The kernel aborts the sockets as a link failure does that is seen at once (a reset): the
    drive's end fails with ECONNABORTED, the router's with ECONNRESET.
    """
    ends = (f"( sport = :{port} and dport = :{cell.port} ) or "
            f"( sport = :{cell.port} and dport = :{port} )")
    res = subprocess.run(["ss", "-K", "-tnH", "state", "established", ends],
                         capture_output=True, text=True)
    left = subprocess.run(["ss", "-tnH", "state", "established", ends], capture_output=True,
                          text=True).stdout
    if res.returncode != 0 or left.strip():
        pytest.skip(f"ss -K cannot destroy sockets here (needs CAP_NET_ADMIN and a kernel "
                    f"with CONFIG_INET_DIAG_DESTROY): {res.stderr.strip() or left}")


def test_cut_link_of_one_drive_stops_the_cell_and_the_drive_faults_then_reattaches(
        cell: Cell, robot: Agebot) -> None:
    """One drive's TCP link to the router cut while both processes keep running.

    The controller sees the drive's token vanish (a killed drive, on its side): ``drive_lost``,
    ``error_stop``, the others stop in their limits. The drive sees the controller's token
    vanish (a lost controller, on its side): quick stop, fault ``controller lost``. Its Zenoh
    client connects again at once, well within the drive's 3 s orphan timeout, so it stays up
    in its fault: ``reset`` and ``enable`` bring the cell back without ``drives/restart``.
    """
    pid = cell.drive_pid("th3")
    port = _drive_link(cell, pid)
    _start_move(robot)
    t_before = robot.state()["t"]  # controller time of the last snapshot (<= 20 ms old)
    _cut_link(cell, port)
    cut = time.monotonic()
    assert wait_for(lambda: robot.state()["state"] == "error_stop", 1.0), robot.state()
    assert time.monotonic() - cut < 0.5
    # The first alarm names th3, seen as the link closes like a killed drive: within 100 ms
    # plus the snapshot's age. It is drive_lost (its token vanished), or, when the drive's
    # new link is up before the router has dropped its token, the drive's own fault.
    first = robot.state()["alarms"][0]
    assert first["axis"] == "th3", robot.state()["alarms"]
    assert first["code"] in ("drive_lost", "drive_fault_controller_lost"), first
    assert first["t"] - t_before < 0.1 + 0.05, (t_before, first)
    _assert_stopped_within_limits(robot, skip=3)
    # the drive re-attached on a new link, faulted by the controller's loss, not restarted
    assert wait_for(lambda: robot.state()["drives"][3]["alive"], 3.0), robot.state()["drives"]
    assert _drive_link(cell, pid) != port
    drive = robot.state()["drives"][3]
    assert drive["state"] == "Fault" and "controller lost" in (drive["fault"] or ""), drive
    assert any(a["code"] == "drive_fault_controller_lost" and a["axis"] == "th3"
               for a in robot.state()["alarms"]), robot.state()["alarms"]
    stood = drive["position"]
    time.sleep(3.5)  # past the orphan timeout: with a controller again, it does not exit
    assert cell.drive_pid("th3") == pid
    assert robot.state()["drives"][3]["position"] == pytest.approx(stood, abs=1e-9)
    assert robot.state()["state"] == "error_stop"  # the fault never clears itself
    _reset_to_standby(robot)
    assert robot.state()["drives"][3]["position"] == pytest.approx(stood, abs=1e-3)


@pytest.mark.parametrize(("axis", "fault", "text"), [
    ("th1", "overcurrent", "overcurrent"),
    ("l2", "encoder_freeze", "encoder"),
])
def test_drive_fault_while_moving_stops_the_cell_and_reset_recovers(
        robot: Agebot, axis: str, fault: str, text: str) -> None:
    _start_move(robot)
    robot.inject_fault(axis, fault)
    assert wait_for(lambda: robot.state()["state"] == "error_stop", 1.0)
    state = robot.state()
    index = ["d1", "th1", "th2", "th3", "l1", "l2", "l3"].index(axis)
    assert text in (state["drives"][index]["fault"] or ""), state["drives"][index]
    assert any(a["axis"] == axis and a["code"].startswith("drive_fault") for a in state["alarms"])
    _assert_stopped_within_limits(robot, skip=index)
    time.sleep(0.5)
    assert robot.state()["state"] == "error_stop"  # a fault never clears itself
    _reset_to_standby(robot)


def _stall_controller(cell: Cell, seconds: float) -> None:
    """Stop the controller process (SIGSTOP) for ``seconds``, then let it go on."""
    pid = cell.controller_pid()
    os.kill(pid, signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        os.kill(pid, signal.SIGCONT)


def test_a_stalled_controller_while_moving_is_an_overload_error_stop(cell: Cell,
                                                                     robot: Agebot) -> None:
    """100 ms without setpoints (under the drives' 200 ms watchdog): controller_overload."""
    _start_move(robot)
    _stall_controller(cell, 0.1)
    assert wait_for(lambda: robot.state()["state"] == "error_stop", 2.0), robot.state()
    alarms = robot.state()["alarms"]
    overload = [a for a in alarms if a["code"] == "controller_overload"]
    assert overload, alarms
    assert "missed" in overload[0]["text"] and "limit 100" in overload[0]["text"]
    _assert_stopped_within_limits(robot, skip=-1)
    _reset_to_standby(robot)


def test_a_stalled_controller_at_rest_is_no_alarm(cell: Cell, robot: Agebot) -> None:
    """Standing axes lose nothing by missed samples: the cell stays in standby."""
    assert robot.state()["state"] == "standby"
    _stall_controller(cell, 0.1)
    time.sleep(0.5)
    state = robot.state()
    assert state["state"] == "standby" and not state["alarms"], state


def test_a_move_asked_during_a_stall_at_rest_is_no_overload(cell: Cell, robot: Agebot) -> None:
    """The loop stalled at rest just before a motion: the drives missed 300 samples standing,
    which do not count for the motion's overload check (only samples computed since it
    started do). A guard: the soak's failures (a recipe's planning holding the GIL just
    before its run) came from actuals that reported such misses after the start, a timing
    that this stall does not force."""
    assert robot.state()["state"] == "standby"
    joints = robot.state()["joints"]
    target = FAR if abs(joints[0] - FAR[0]) > abs(joints[0] - NEAR[0]) else NEAR
    replies: list[dict[str, object]] = []
    pid = cell.controller_pid()
    os.kill(pid, signal.SIGSTOP)
    try:
        asker = threading.Thread(target=lambda: replies.append(robot.move(
            type="ptp", frame="ACS", target=target, speed=0.5, wait=False)))
        asker.start()
        time.sleep(0.15)  # 300 samples missed at rest, three times the moving limit
    finally:
        os.kill(pid, signal.SIGCONT)
    asker.join(10.0)
    assert replies, "the move was not answered"
    assert wait_for(lambda: robot.state()["state"] == "standby", 30.0), robot.state()
    state = robot.state()
    assert not state["alarms"], state["alarms"]
    assert robot.state()["joints"][0] == pytest.approx(target[0], abs=0.05)  # measured, mm


def _router(endpoint: str) -> subprocess.Popen[bytes]:
    """A Zenoh router alone in its own process on ``endpoint``, up when this returns."""
    code = ("import time; from server.bus.zenoh_session import open_session; "
            f"s = open_session('router', listen=[{endpoint!r}]); print('up', flush=True); "
            "time.sleep(3600)")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, stdout=subprocess.PIPE)
    assert proc.stdout is not None and proc.stdout.readline().strip() == b"up"
    return proc


def test_a_restart_of_the_external_router_stops_the_cell_and_reset_recovers(
        tmp_path: Path) -> None:
    """``serve --connect`` to a router of the line, which is killed (-9) mid-move and is back
    300 ms later.

    Controller and drives lose each other with it: the controller raises ``drive_lost`` for
    every axis (their tokens vanish), each drive quick-stops with ``controller lost``. Every
    Zenoh client connects again by itself (within Zenoh's first retry, 1 s), the drives well
    within their 3 s orphan timeout, so they stay up in their fault: the robot stands, the
    cell waits in ``error_stop``, and ``reset`` and ``enable`` bring it back without
    ``drives/restart``.
    """
    endpoint = free_tcp_endpoint()
    router = _router(endpoint)
    cell = Cell(tmp_path, connect=endpoint)
    try:
        cell.wait_ready(60.0).close()
        pids = [cell.drive_pid(a) for a in AXIS_NAMES]
        robot = cell.operator("pytest-router")
        _start_move(robot)
        t_before = robot.state()["t"]
        router.kill()
        router.wait()
        time.sleep(0.3)
        router = _router(endpoint)
        back = time.monotonic()

        def answered() -> dict | None:
            try:
                return robot.state()
            except AgebotApiError:
                return None

        assert wait_for(lambda: answered() is not None, 5.0), "the client did not reconnect"
        assert time.monotonic() - back < 3.0
        assert wait_for(lambda: all(d["alive"] and d["state"] == "Fault"
                                    for d in robot.state()["drives"]), 5.0), \
            robot.state()["drives"]
        state = robot.state()
        assert state["state"] == "error_stop", state
        lost = {a["axis"] for a in state["alarms"] if a["code"] == "drive_lost"}
        assert lost == set(AXIS_NAMES), state["alarms"]
        first = min(a["t"] for a in state["alarms"] if a["code"] == "drive_lost")
        assert first - t_before < 0.1 + 0.05, (t_before, state["alarms"])  # token gone at once
        assert all("controller lost" in (d["fault"] or "") for d in state["drives"]), \
            state["drives"]
        # the robot stands and stays where it stopped
        assert all(abs(d["velocity"]) < 1e-3 for d in state["drives"]), state["drives"]
        stood = [d["position"] for d in state["drives"]]
        time.sleep(1.0)
        assert [d["position"] for d in robot.state()["drives"]] == pytest.approx(stood, abs=1e-9)
        # nothing restarted: the same drive processes; the lease was lost with the link
        assert [cell.drive_pid(a) for a in AXIS_NAMES] == pids
        robot.acquire("pytest-router")
        _reset_to_standby(robot)
        robot.close()
    finally:
        cell.stop()
        router.kill()
        router.wait()
