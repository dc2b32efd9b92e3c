"""Drive processes on loopback: a Zenoh router in the test process, real ``agebot drive``
processes connected to it, the test playing the controller (token, controlwords, frames)."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import yaml
import zenoh
from test_drive_profiles import limits, ptp

from server.bus import keys
from server.bus.codecs import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    SETPOINT_MONOTONIC,
    ActualReason,
    ControlMessage,
    DriveActual,
    DriveState,
    FaultCode,
    Injection,
    decode_actual,
    encode_actual,
    encode_control,
    encode_setpoint,
)
from server.bus.zenoh_session import free_tcp_endpoint, open_session
from server.controller.drive_link import DriveLink
from server.drives.inproc import InProcessDrives
from server.drives.params import default_drive_params
from server.drives.process import DriveProcess

ROOT = Path(__file__).resolve().parents[1]
S = DriveState


@pytest.fixture(scope="module")
def router() -> Iterator[tuple[zenoh.Session, str]]:
    endpoint = free_tcp_endpoint()
    session = open_session("router", listen=[endpoint])
    yield session, endpoint
    session.close()


class Bus:
    """The controller's side for one robot id: token, drive processes, frames, actuals."""

    def __init__(self, session: zenoh.Session, endpoint: str, robot_id: str,
                 tmp: Path) -> None:
        self.session, self.endpoint, self.rid, self.tmp = session, endpoint, robot_id, tmp
        self.token: Any = session.liveliness().declare_token(keys.controller_alive_key(robot_id))
        self.cond = threading.Condition()
        self.actuals: dict[str, list[DriveActual]] = {}
        self.raw: dict[str, list[bytes]] = {}
        self.alive: dict[str, bool] = {}
        self.procs: list[subprocess.Popen[bytes]] = []
        self.seq = 0
        self._subs = [
            session.declare_subscriber(keys.drives_actual_wildcard(robot_id), self._on_actual),
            session.liveliness().declare_subscriber(keys.drives_alive_wildcard(robot_id),
                                                    self._on_alive, history=True),
        ]
        self._pubs: dict[str, Any] = {}

    def _on_actual(self, sample: zenoh.Sample) -> None:
        _, axis, _ = keys.parse_drive_key(str(sample.key_expr))
        raw = sample.payload.to_bytes()
        with self.cond:
            self.actuals.setdefault(axis, []).append(decode_actual(raw))
            self.raw.setdefault(axis, []).append(raw)
            self.cond.notify_all()

    def _on_alive(self, sample: zenoh.Sample) -> None:
        _, axis, _ = keys.parse_drive_key(str(sample.key_expr))
        with self.cond:
            self.alive[axis] = sample.kind == zenoh.SampleKind.PUT
            self.cond.notify_all()

    def start(self, axis: str, *extra: str, wait: bool = True) -> subprocess.Popen[bytes]:
        log = open(self.tmp / f"{self.rid}-{axis}-{len(self.procs)}.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "drive", "--axis", axis, "--connect",
             self.endpoint, "--robot-id", self.rid, *extra], cwd=ROOT, stdout=log,
            stderr=subprocess.STDOUT, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
        log.close()
        self.procs.append(proc)
        if wait:
            assert self.wait(lambda: bool(self.actuals.get(axis)), 30), self.log(axis)
        return proc

    def log(self, axis: str) -> str:
        return "\n".join(p.read_text(errors="replace")
                         for p in sorted(self.tmp.glob(f"{self.rid}-{axis}-*.log")))

    def wait(self, predicate: Callable[[], bool], timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(predicate, timeout)

    def last(self, axis: str) -> DriveActual:
        with self.cond:
            return self.actuals[axis][-1]

    def pub(self, key: str) -> Any:
        if key not in self._pubs:
            self._pubs[key] = self.session.declare_publisher(key, express=True)
        return self._pubs[key]

    def control(self, axis: str, controlword: int | None = None, *,
                injection: Injection = Injection.NONE, value: float = 0.0,
                clear: bool = False) -> DriveActual:
        """Send a control message; returns the drive's answer to it."""
        self.seq += 1
        seq = self.seq
        msg = ControlMessage(seq, controlword, injection, value, clear)
        self.pub(keys.drive_control_key(self.rid, axis)).put(encode_control(msg))
        ok = self.wait(lambda: any(a.reason == ActualReason.CONTROL and a.control_seq == seq
                                   for a in self.actuals[axis][-5:]), 10)
        assert ok, self.log(axis)
        return self.last(axis)

    def enable(self, axis: str) -> None:
        for cw, state in ((CW_SHUTDOWN, S.READY_TO_SWITCH_ON), (CW_SWITCH_ON, S.SWITCHED_ON),
                          (CW_ENABLE_OPERATION, S.OPERATION_ENABLED)):
            answer = self.control(axis, cw)  # the drive answers after applying it
            assert answer.state == state, (state, answer)

    def frame(self, axis: str, seq: int, first: int, samples: np.ndarray,
              due_ns: int | None = None) -> None:
        """A frame; with ``due_ns`` (monotonic due time of the first sample) timestamped."""
        if due_ns is None:
            payload = encode_setpoint(seq, first, first * 500_000, samples)
        else:
            payload = encode_setpoint(seq, first, due_ns, samples, flags=SETPOINT_MONOTONIC)
        self.pub(keys.drive_setpoint_key(self.rid, axis)).put(payload)

    def lockstep(self, axis: str, seq: int, first: int, samples: np.ndarray) -> DriveActual:
        """Virtual time: one frame, wait for its answer."""
        self.frame(axis, seq, first, samples)
        ok = self.wait(lambda: any(a.reason == ActualReason.FRAME and a.seq == seq
                                   for a in self.actuals[axis][-3:]), 10)
        assert ok, self.log(axis)
        return self.last(axis)

    def stop_all(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self.procs.clear()

    def close(self) -> None:
        self.stop_all()
        for sub in self._subs:
            sub.undeclare()
        for pub in self._pubs.values():
            pub.undeclare()
        if self.token is not None:
            self.token.undeclare()


_IDS = iter(range(1000))


@pytest.fixture
def bus(router: tuple[zenoh.Session, str], tmp_path: Path) -> Iterator[Bus]:
    b = Bus(router[0], router[1], f"drvtest{next(_IDS)}", tmp_path)
    yield b
    b.close()


def _tolerant_config(tmp_path: Path) -> Path:
    """Real time on a shared 2-core machine: a deep jitter buffer and a slow watchdog, so
    that the test does not depend on how late the scheduler wakes anybody up."""
    path = tmp_path / "robot.yaml"
    cfg = yaml.safe_load((ROOT / "server/bus/robot.yaml").read_text())
    cfg["drives"]["common"].update(jitter_buffer=0.05, watchdog_cycles=400)
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_real_time_drive_enables_follows_setpoints_and_faults(bus: Bus, tmp_path: Path) -> None:
    bus.start("th2", "--config", str(_tolerant_config(tmp_path)), "--position", "10.0")
    first = bus.last("th2")
    assert first.state == S.SWITCH_ON_DISABLED
    assert first.position == pytest.approx(np.radians(10.0))
    assert bus.wait(lambda: bus.alive.get("th2", False), 10)
    bus.enable("th2")
    start = np.radians(10.0)
    motion = ptp(start, start + 1.0, *limits("th2"), hold=400)
    lead = 40  # samples computed ahead of their due time (20 ms: a loaded shared machine)
    t0 = time.monotonic_ns() + lead * 500_000
    for k in range(0, motion.shape[0], 4):  # 4 samples every 2 ms, timestamped
        bus.frame("th2", k // 4, k, motion[k:k + 4], due_ns=t0 + k * 500_000)
        delay = (t0 + (k + 4 - lead) * 500_000 - time.monotonic_ns()) * 1e-9
        if delay > 0:
            time.sleep(delay)
    n = motion.shape[0] - 1
    assert bus.wait(lambda: bus.last("th2").sample >= n - 8, 10)
    with bus.cond:
        acts = [a for a in bus.actuals["th2"] if a.reason == ActualReason.PERIODIC]
    window = default_drive_params("th2").following_error_window
    moving = [a for a in acts if a.state == S.OPERATION_ENABLED]
    assert max(a.max_following_error for a in moving) < 0.5 * window
    end = bus.last("th2")
    assert end.state == S.OPERATION_ENABLED and end.fault == FaultCode.NONE
    assert end.position == pytest.approx(start + 1.0, abs=1e-6)
    # a collision on the control key: the following-error monitor trips
    answer = bus.control("th2", injection=Injection.FOLLOWING_ERROR)
    assert answer.injections == 1 << (Injection.FOLLOWING_ERROR - 1)
    for k in range(motion.shape[0], motion.shape[0] + 400, 4):
        bus.frame("th2", k // 4, k, np.tile(motion[-1], (8, 1)))
        time.sleep(0.002)
        if bus.last("th2").state == S.FAULT:
            break
    assert bus.wait(lambda: bus.last("th2").state == S.FAULT, 10)
    assert bus.last("th2").fault == FaultCode.FOLLOWING_ERROR
    # the cause is still there: no reset; then cleared: reset
    bus.control("th2", CW_DISABLE_VOLTAGE)
    assert bus.control("th2", CW_FAULT_RESET).state == S.FAULT
    bus.control("th2", CW_DISABLE_VOLTAGE, clear=True)
    assert bus.control("th2", CW_FAULT_RESET).state == S.SWITCH_ON_DISABLED


def test_real_time_watchdog_stops_then_faults(bus: Bus, tmp_path: Path) -> None:
    bus.start("d1", "--position", "1000")
    bus.enable("d1")
    hold = np.tile([1.0, 0.0, 0.0], (8, 1))
    for k in range(0, 40, 4):
        bus.frame("d1", k // 4, k, hold)
        time.sleep(0.002)
    # the setpoints stop: quick stop, then Fault, with the missing samples counted
    assert bus.wait(lambda: bus.last("d1").state == S.FAULT, 10), bus.log("d1")
    end = bus.last("d1")
    assert end.fault == FaultCode.WATCHDOG
    assert end.underruns >= default_drive_params("d1").watchdog_cycles


def _virtual_run(bus: Bus, axis: str, motion: np.ndarray, per_frame: int,
                 inject_at: int | None = None) -> list[bytes]:
    bus.seq = 0  # same inputs, control sequence numbers included
    bus.start(axis, "--virtual-time", "--position", "50")
    bus.enable(axis)
    with bus.cond:
        bus.raw[axis].clear()
    for seq, k in enumerate(range(0, motion.shape[0], per_frame)):
        if inject_at is not None and seq == inject_at:
            bus.control(axis, injection=Injection.ENCODER_FREEZE)
        act = bus.lockstep(axis, seq, k, motion[k:k + per_frame])
        assert act.sample == min(k + per_frame, motion.shape[0]) - 1
    with bus.cond:
        return list(bus.raw[axis])


def test_virtual_time_is_lockstep_and_bit_identical(bus: Bus) -> None:
    motion = ptp(0.05, 0.2, *limits("l1"), hold=200)
    first = _virtual_run(bus, "l1", motion, 32, inject_at=30)
    bus.stop_all()
    assert bus.wait(lambda: not bus.alive.get("l1", True), 10)
    with bus.cond:
        bus.actuals["l1"].clear()
    second = _virtual_run(bus, "l1", motion, 32, inject_at=30)  # a new process, same input
    assert len(first) == len(second) > 30
    assert first == second
    # the same drive in process (InProcessDrives) gives the same bytes
    inproc = InProcessDrives(yaml.safe_load((ROOT / "server/bus/robot.yaml").read_text()),
                             [0.05], axes=("l1",), through_codecs=True)
    for cw in (CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
        inproc.send_control(cw)
    local: list[bytes] = []
    for seq, k in enumerate(range(0, motion.shape[0], 32)):
        if seq == 30:
            inproc.send_control(injection=Injection.ENCODER_FREEZE)
            local.append(encode_actual(inproc.links[0].actual))  # type: ignore[arg-type]
        inproc.send_frame(seq, k, k * 500_000, motion[k:k + 32, None, :])
        assert inproc.wait_frame(seq, 0.0)
        local.append(encode_actual(inproc.links[0].actual))  # type: ignore[arg-type]
    assert local == first
    acts = [decode_actual(r) for r in first]
    frames = [a for a in acts if a.reason == ActualReason.FRAME]
    assert [a.seq for a in frames] == list(range(len(frames)))
    assert [a.t_ns for a in frames] == [(a.sample + 1) * 500_000 for a in frames]
    assert acts[-1].fault == FaultCode.ENCODER  # the injection, replayed identically
    before = [a for a in frames if a.seq < 30]
    window = default_drive_params("l1").following_error_window
    assert max(a.max_following_error for a in before) < 0.05 * window


def test_overcurrent_injection_over_the_control_key(bus: Bus) -> None:
    bus.start("l3", "--virtual-time")
    bus.enable("l3")
    bus.lockstep("l3", 0, 0, np.zeros((8, 3)))
    bus.control("l3", injection=Injection.OVERCURRENT)
    act = bus.lockstep("l3", 1, 8, np.zeros((8, 3)))
    assert act.state == S.FAULT and act.fault == FaultCode.OVERCURRENT
    assert act.current == 0.0
    bus.lockstep("l3", 2, 16, np.zeros((8, 3)))
    assert bus.last("l3").state == S.FAULT  # never clears itself
    assert bus.control("l3", CW_FAULT_RESET).state == S.FAULT  # cause still injected
    bus.control("l3", CW_DISABLE_VOLTAGE, clear=True)
    act = bus.control("l3", CW_FAULT_RESET)
    assert act.state == S.SWITCH_ON_DISABLED and act.fault == FaultCode.NONE
    bus.enable("l3")
    bus.pub(keys.drive_setpoint_key(bus.rid, "l3")).put(b"\x01\x02garbage")
    assert bus.wait(lambda: bus.last("l3").fault == FaultCode.INVALID_SETPOINT, 10)
    assert bus.last("l3").state == S.FAULT_REACTION_ACTIVE  # no time passes without frames
    assert bus.lockstep("l3", 3, 24, np.zeros((8, 3))).state == S.FAULT


def test_controller_loss_faults_then_exits(bus: Bus) -> None:
    proc = bus.start("th3", "--virtual-time", "--orphan-timeout", "1.0")
    bus.enable("th3")
    bus.lockstep("th3", 0, 0, np.zeros((8, 3)))
    bus.token.undeclare()
    bus.token = None
    assert bus.wait(lambda: bus.last("th3").state == S.FAULT, 10), bus.log("th3")
    assert bus.last("th3").fault == FaultCode.CONTROLLER_LOST
    assert proc.wait(20) == 3
    assert bus.wait(lambda: not bus.alive.get("th3", True), 10)
    assert "no controller for 1.0 s, exiting" in bus.log("th3")


def test_a_controller_token_gone_and_back_at_once_is_a_loss(bus: Bus) -> None:
    """A cut link whose client reconnects in a few ms: the token goes and comes back between
    two supervision passes. The drive faults all the same, and stays up (its controller is
    there again)."""
    proc = bus.start("th3", "--virtual-time", "--orphan-timeout", "1.0")
    bus.enable("th3")
    bus.lockstep("th3", 0, 0, np.zeros((8, 3)))
    bus.token.undeclare()
    bus.token = bus.session.liveliness().declare_token(keys.controller_alive_key(bus.rid))
    assert bus.wait(lambda: bus.last("th3").state == S.FAULT, 10), bus.log("th3")
    assert bus.last("th3").fault == FaultCode.CONTROLLER_LOST
    time.sleep(1.5)  # past the orphan timeout: with its controller back, it does not exit
    assert proc.poll() is None, bus.log("th3")


def test_the_controller_counts_a_drive_token_gone_and_back_at_once(
        router: tuple[zenoh.Session, str]) -> None:
    """The controller's side of the same race: ``losses`` latches what ``alive`` cannot show."""
    session, endpoint = router
    rid = f"drvtest{next(_IDS)}"
    link = DriveLink(session, rid)
    drive = open_session("client", connect=[endpoint])
    try:
        token = drive.liveliness().declare_token(keys.drive_alive_key(rid, "l1"))
        i = link.index["l1"]
        assert link.wait_until(lambda links: links[i].alive, 10)
        token.undeclare()
        token = drive.liveliness().declare_token(keys.drive_alive_key(rid, "l1"))
        assert link.wait_until(lambda links: links[i].losses == 1 and links[i].alive, 10)
        token.undeclare()
    finally:
        drive.close()
        link.close()


def _liveliness_sample(key: str, kind: zenoh.SampleKind) -> Any:
    """What the liveliness callbacks read of a Zenoh sample (Zenoh delivers a duplicate
    DELETE only now and then, eclipse-zenoh/zenoh#1438: it cannot be provoked on demand)."""
    return SimpleNamespace(key_expr=key, kind=kind)


def test_a_duplicate_controller_delete_is_one_loss() -> None:
    """A second DELETE of the controller's token, with no PUT between, must not count as a
    second loss: it would fault the drive again after the first fault was reset."""
    drive = SimpleNamespace(controller_alive=False, controller_seen=False, controller_losses=0)
    key = keys.controller_alive_key("r")
    on_controller = DriveProcess._on_controller
    on_controller(drive, _liveliness_sample(key, zenoh.SampleKind.DELETE))  # type: ignore[arg-type]
    assert drive.controller_losses == 0  # never seen: no loss
    for kind, losses in ((zenoh.SampleKind.PUT, 0), (zenoh.SampleKind.DELETE, 1),
                         (zenoh.SampleKind.DELETE, 1), (zenoh.SampleKind.PUT, 1),
                         (zenoh.SampleKind.DELETE, 2)):
        on_controller(drive, _liveliness_sample(key, kind))  # type: ignore[arg-type]
        assert (drive.controller_losses, drive.controller_alive) == \
            (losses, kind == zenoh.SampleKind.PUT)


def test_the_controller_counts_a_duplicate_drive_delete_once(
        router: tuple[zenoh.Session, str]) -> None:
    session, _ = router
    rid = f"drvtest{next(_IDS)}"
    link = DriveLink(session, rid)
    try:
        key = keys.drive_alive_key(rid, "th2")
        i = link.index["th2"]
        for kind, losses in ((zenoh.SampleKind.PUT, 0), (zenoh.SampleKind.DELETE, 1),
                             (zenoh.SampleKind.DELETE, 1), (zenoh.SampleKind.PUT, 1)):
            link._on_alive(_liveliness_sample(key, kind))
            assert (link.links[i].losses, link.links[i].alive) == \
                (losses, kind == zenoh.SampleKind.PUT)
    finally:
        link.close()


def test_sigterm_exits_cleanly_and_a_second_drive_is_refused(bus: Bus) -> None:
    proc = bus.start("th1")
    assert bus.wait(lambda: bus.alive.get("th1", False), 10)
    twin = bus.start("th1", wait=False)
    assert twin.wait(30) == 2
    assert "drive th1 of " in bus.log("th1") and "is already alive" in bus.log("th1")
    proc.terminate()
    assert proc.wait(20) == 0
    assert bus.wait(lambda: not bus.alive.get("th1", True), 10)


def test_command_line_errors(tmp_path: Path) -> None:
    bad = tmp_path / "robot.yaml"
    bad.write_text("drives:\n  th2: {max_current: -1.0}\n")
    run = [sys.executable, "-m", "server.cli", "drive", "--connect", free_tcp_endpoint()]
    res = subprocess.run([*run, "--axis", "th2", "--config", str(bad)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "drives.th2.max_current = -1.0 must be > 0" in res.stderr
    res = subprocess.run([*run, "--axis", "th2", "--position", "170"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "--position = 170.0 deg is outside -150.0..150.0 deg" in res.stderr
    res = subprocess.run([*run, "--axis", "l1"], cwd=ROOT, capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 1 and "cannot open Zenoh" in res.stderr


def test_secure_cell_drive_user_and_denied_put(tmp_path: Path) -> None:
    """With a security profile: the drive logs in as the drive user and works under the
    default-deny ACL; a script user's put on the drive's control key is dropped."""
    from server.bus.security import acl_config, credentials_for, load_profile, write_dictionary

    profile_path = tmp_path / "security.yaml"
    profile_path.write_text(yaml.safe_dump({"users": {
        "controller": {"password": "ctl-secret-1", "role": "controller"},
        "drive": {"password": "drv-secret-1", "role": "drive"},
        "alice": {"password": "alice-secret", "role": "script"}}}))
    profile = load_profile(profile_path)
    users = write_dictionary(profile)
    endpoint = free_tcp_endpoint()
    ctl = credentials_for(profile, "controller")
    router = open_session("router", listen=[endpoint], dictionary_file=users,
                          extra={"access_control": acl_config(profile)}, user=ctl["user"],
                          password=ctl["password"])
    client = open_session("client", connect=[endpoint], user=ctl["user"],
                          password=ctl["password"])
    alice = open_session("client", connect=[endpoint], user="alice", password="alice-secret")
    bus = Bus(client, endpoint, "secure1", tmp_path)
    try:
        bus.start("th2", "--secure", str(profile_path))
        bus.enable("th2")
        alice.put(keys.drive_control_key("secure1", "th2"),
                  encode_control(ControlMessage(99, CW_DISABLE_VOLTAGE)))
        time.sleep(0.3)
        assert bus.last("th2").state == S.OPERATION_ENABLED
        assert bus.last("th2").control_seq != 99
        bad = tmp_path / "wrong.yaml"
        bad.write_text(profile_path.read_text().replace("drv-secret-1", "drv-secret-2"))
        twin = bus.start("th1", "--secure", str(bad), wait=False)
        assert twin.wait(60) == 1
        assert "cannot open Zenoh" in bus.log("th1")
    finally:
        bus.close()
        alice.close()
        client.close()
        router.close()
        users.unlink()
