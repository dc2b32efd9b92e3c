"""The drive process: one simulated servo axis on the Zenoh drive bus (``agebot drive``).

``agebot drive --axis th2 [--connect tcp/127.0.0.1:7447] [--robot-id agebot1] [--config PATH]
[--virtual-time]`` opens a Zenoh client session, declares the liveliness token
``agebot/<id>/drives/<axis>/alive``, subscribes to its ``setpoint`` and ``control`` keys and
publishes its ``actual`` (payloads in :mod:`server.bus.codecs`).

Real time (default): the drive runs its own 2 kHz sample clock paced by the monotonic clock,
woken every ``--period`` ms to play the samples that have come due (in one chunk), from a jitter
buffer (:class:`~server.drives.playout.Playout`): timestamped frames (flag
``SETPOINT_MONOTONIC``) play at their due time, others ``jitter_buffer`` after the stream's
first frame arrived. It publishes an actual every ``--publish-every`` samples and after every
control message.

Virtual time (``--virtual-time``): lockstep and deterministic. Each setpoint frame advances
exactly its samples, then the drive publishes one actual for it (reason ``FRAME``); each
control message is applied and answered with one actual (reason ``CONTROL``), without time
passing. Nothing depends on the wall clock, so the same messages give bit-identical actuals.

The drive watches ``agebot/<id>/controller/alive``: when the controller goes away it trips
``CONTROLLER_LOST`` (quick stop, then Fault) and, if no controller is back within
``--orphan-timeout`` seconds, exits, so a restarted cell never finds stale drives holding keys.
It also exits if no controller shows up within ``--startup-timeout`` seconds.

Setting ``AGEBOT_DRIVE_PROFILE=<path>`` runs the process under cProfile and writes the
statistics to ``<path>.<axis>`` on exit.

Exit codes: 0 on SIGTERM/SIGINT, 1 when Zenoh cannot be opened, 2 for bad arguments, a bad
config or a drive of the same axis already alive, 3 when orphaned (no controller).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: threads only cost

import argparse
import gc
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

import zenoh

from server.bus import keys
from server.bus.codecs import (
    SAMPLE_PERIOD_NS,
    ActualReason,
    CodecError,
    FaultCode,
    decode_control,
    decode_setpoint,
    decode_setpoint_values,
    encode_actual,
)
from server.bus.realtime import one_zenoh_thread, quiet_gc, realtime_zenoh_threads
from server.bus.zenoh_session import DEFAULT_ENDPOINT, SessionConfigError, open_session
from server.drives.drive import Drive, State
from server.drives.params import (
    AXIS_NAMES,
    SAMPLE_PERIOD,
    DriveConfigError,
    DriveParams,
    drive_params_from_config,
)
from server.drives.playout import Playout

EXIT_OK = 0
EXIT_ZENOH = 1
EXIT_USAGE = 2
EXIT_ORPHANED = 3
MAX_VIRTUAL_GAP = 20000
"""Most missing samples a virtual-time frame may skip over (10 s)."""
INBOX_CAPACITY = 1024
"""Frames or control messages a channel holds between two wake-ups of the loop."""
WAKE_PERIOD_MS = 16.0
"""Real time: the play-out loop's wake-up period [ms]. Each wake-up of seven drive processes
at nice -20 preempts whatever else runs (a script's client, the router): at 8 ms, ``api/state``
from a script took 0.3-0.8 ms longer on a loaded host, about the same on a quiet one (p50,
twelve interleaved cell pairs, docs/controller.md)."""
PUBLISH_EVERY_SAMPLES = round(WAKE_PERIOD_MS * 1e-3 / SAMPLE_PERIOD)
"""Real time: 2 kHz samples between two periodic actuals (one per wake-up)."""
log = logging.getLogger("agebot.drive")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``agebot drive``."""
    ap = argparse.ArgumentParser(prog="agebot drive",
                                 description="One simulated servo drive on the Zenoh drive bus.")
    ap.add_argument("--axis", required=True, choices=AXIS_NAMES, help="axis of this drive")
    ap.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                    help=f"Zenoh router to connect to (repeatable; default {DEFAULT_ENDPOINT})")
    ap.add_argument("--robot-id", default=keys.DEFAULT_ROBOT_ID, help="robot id (key prefix)")
    ap.add_argument("--config", type=Path, default=None,
                    help="robot config YAML (default: the packaged server/bus/robot.yaml)")
    ap.add_argument("--virtual-time", action="store_true",
                    help="lockstep with the controller, deterministic")
    ap.add_argument("--position", type=float, default=0.0,
                    help="initial position [mm or deg] (default 0)")
    ap.add_argument("--period", type=float, default=WAKE_PERIOD_MS,
                    help="real time: wake-up period of the play-out [ms] (default "
                    f"{WAKE_PERIOD_MS})")
    ap.add_argument("--publish-every", type=int, default=PUBLISH_EVERY_SAMPLES,
                    help="real time: samples between two actuals (default "
                    f"{PUBLISH_EVERY_SAMPLES} = {WAKE_PERIOD_MS:g} ms)")
    ap.add_argument("--orphan-timeout", type=float, default=3.0,
                    help="seconds without a controller before exiting (default 3)")
    ap.add_argument("--startup-timeout", type=float, default=30.0,
                    help="seconds to wait for a first controller (default 30)")
    ap.add_argument("--secure", type=Path, default=None, metavar="PROFILE",
                    help="security profile YAML: connect as its drive user")
    ap.add_argument("--user", default=None, help="Zenoh user (usrpwd authentication)")
    ap.add_argument("--password", default=None, help="Zenoh password of --user")
    ap.add_argument("--log-level", default="WARNING",
                    choices=["DEBUG", "INFO", "WARNING", "ERROR"], help="stderr log level")
    return ap


def load_params(axis: str, config: Path | None) -> DriveParams:
    """Drive parameters of ``axis`` from the robot config file.

    Raises:
        DriveConfigError: naming the file and the field.
    """
    from server.bus.config import DEFAULT_ROBOT_CONFIG, read_yaml

    path = config or DEFAULT_ROBOT_CONFIG
    try:
        raw = read_yaml(path)
    except ValueError as exc:
        raise DriveConfigError(str(exc)) from exc
    try:
        return drive_params_from_config(raw, axis)
    except DriveConfigError as exc:
        raise DriveConfigError(f"{path}: {exc}") from exc


class DriveProcess:
    """The session, the drive and the loop of one drive process."""

    def __init__(self, args: argparse.Namespace, params: DriveParams,
                 session: zenoh.Session) -> None:
        self.args = args
        self.params = params
        self.session = session
        self.axis = params.axis
        rid = args.robot_id
        self.drive = Drive(params, args.position / params.scale)
        self.stop = threading.Event()
        self.seq = 0
        self.control_seq = 0
        self.stream_index = -1
        self.controller_alive = False
        self.controller_seen = False
        self.controller_losses = 0
        """Times the controller's token went (latched: gone and back between two passes of
        :meth:`supervise`, as when a cut link reconnects at once, is a loss too)."""
        self._losses_handled = 0
        self._logged_fault = ""
        self.starved = 0
        """Real time: wake-ups later than the jitter buffer (this process got no CPU)."""
        self._lost_at: float | None = None
        self._started = time.monotonic()
        self.exit_code = EXIT_OK
        self.pub = session.declare_publisher(
            keys.drive_actual_key(rid, self.axis), express=True,
            congestion_control=(zenoh.CongestionControl.BLOCK if args.virtual_time
                                else zenoh.CongestionControl.DROP))
        self.lock = threading.Lock()
        self._started_stream = False
        # Real time: the loop thread takes frames and control messages out of channels at
        # each wake-up (no Python callback in Zenoh's threads to contend for the GIL).
        # Virtual time: the callbacks answer at once (lockstep).
        on_setpoint: Any = (self._vt_setpoint if args.virtual_time
                            else zenoh.handlers.FifoChannel(INBOX_CAPACITY))
        on_control: Any = (self._vt_control if args.virtual_time
                           else zenoh.handlers.FifoChannel(INBOX_CAPACITY))
        self._subs: list[Any] = [
            session.declare_subscriber(keys.drive_setpoint_key(rid, self.axis), on_setpoint),
            session.declare_subscriber(keys.drive_control_key(rid, self.axis), on_control),
            session.liveliness().declare_subscriber(keys.controller_alive_key(rid),
                                                    self._on_controller, history=True),
        ]
        self.drive.boot()
        self.token = session.liveliness().declare_token(keys.drive_alive_key(rid, self.axis))
        self.publish(ActualReason.PERIODIC)

    # -- callbacks (zenoh threads) -------------------------------------------------------------
    def _on_controller(self, sample: zenoh.Sample) -> None:
        """The controller's token came or went. A DELETE while it is already gone is no new
        loss: Zenoh may deliver one twice (eclipse-zenoh/zenoh#1438), and a second count after
        the first fault was reset would fault the drive again."""
        if sample.kind == zenoh.SampleKind.PUT:
            self.controller_alive = True
            self.controller_seen = True
        else:
            if self.controller_alive:
                self.controller_losses += 1
            self.controller_alive = False

    # -- helpers -----------------------------------------------------------------------------
    def publish(self, reason: ActualReason, t_ns: int | None = None) -> None:
        """Publish the drive's actual now (a new fault's detail goes to the log first: the
        actual carries only its code)."""
        detail = self.drive.fault_detail
        if detail != self._logged_fault:
            self._logged_fault = detail
            if detail:
                log.warning("%s fault at sample %d: %s", self.axis, self.drive.sample, detail)
        if t_ns is None:
            t_ns = ((self.drive.sample + 1) * SAMPLE_PERIOD_NS if self.args.virtual_time
                    else time.monotonic_ns())
        sample = self.drive.sample if self.args.virtual_time else self.stream_index
        actual = self.drive.actual(reason, seq=self.seq, control_seq=self.control_seq,
                                   t_ns=t_ns, sample=sample)
        self.pub.put(encode_actual(actual))

    def apply_control(self, payload: bytes) -> None:
        """Apply one control message (clear, then inject, then the controlword)."""
        try:
            msg = decode_control(payload)
        except CodecError as exc:
            log.warning("%s: control message refused: %s", self.axis, exc)
            return
        if msg.clear:
            self.drive.clear_injections()
        if msg.injection:
            self.drive.inject(msg.injection, msg.value)
            log.info("%s: injected %s", self.axis, msg.injection.name.lower())
        if msg.controlword is not None:
            before = self.drive.state
            self.drive.apply_controlword(msg.controlword)
            if self.drive.state != before:
                log.info("%s: %s -> %s", self.axis, before.label, self.drive.state.label)
        self.control_seq = msg.seq

    def bad_frame(self, exc: CodecError) -> None:
        """A malformed setpoint frame: a fault while following setpoints, else a warning."""
        if self.drive.state == State.OPERATION_ENABLED:
            self.drive.raise_fault(FaultCode.INVALID_SETPOINT, f"{self.axis}: {exc}")
        log.warning("%s: setpoint frame refused: %s", self.axis, exc)

    def supervise(self) -> bool:
        """Watch the controller; returns False when the process must exit."""
        now = time.monotonic()
        losses = self.controller_losses
        if losses != self._losses_handled:
            self._losses_handled = losses
            self.drive.raise_fault(FaultCode.CONTROLLER_LOST,
                                   f"{self.axis}: controller liveliness token "
                                   f"{keys.controller_alive_key(self.args.robot_id)} is gone")
            if self.args.virtual_time:
                for _ in range(MAX_VIRTUAL_GAP // 8):
                    if self.drive.state != State.FAULT_REACTION_ACTIVE:
                        break
                    self.drive.advance_idle(8)
            self.publish(ActualReason.PERIODIC)
            log.warning("%s: controller lost, %s", self.axis, self.drive.state.label)
        if self.controller_alive:
            self._lost_at = None
            return True
        if not self.controller_seen:
            if now - self._started > self.args.startup_timeout:
                log.error("%s: no controller within %.1f s, exiting", self.axis,
                          self.args.startup_timeout)
                self.exit_code = EXIT_ORPHANED
                return False
            return True
        if self._lost_at is None:
            self._lost_at = now
        if now - self._lost_at > self.args.orphan_timeout:
            log.error("%s: no controller for %.1f s, exiting", self.axis,
                      self.args.orphan_timeout)
            self.exit_code = EXIT_ORPHANED
            return False
        return True

    # -- loops -------------------------------------------------------------------------------
    def run(self) -> int:
        """Run until stopped or orphaned; returns the exit code."""
        try:
            if self.args.virtual_time:
                self._run_virtual()
            else:
                self._run_realtime()
        finally:
            self.close()
        return self.exit_code

    def _run_virtual(self) -> None:
        # Frames and control messages are handled in the Zenoh callbacks (no thread hop in
        # the lockstep round trip); this thread only watches the controller.
        while not self.stop.wait(0.05):
            with self.lock:
                if not self.supervise():
                    return

    def _vt_control(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.apply_control(sample.payload.to_bytes())
            self.publish(ActualReason.CONTROL)

    def _vt_setpoint(self, sample: zenoh.Sample) -> None:
        with self.lock:
            drive = self.drive
            try:
                frame = decode_setpoint(sample.payload.to_bytes())
            except CodecError as exc:
                self.bad_frame(exc)
                self.publish(ActualReason.FRAME)
                return
            if not self._started_stream:
                drive.sample = frame.first_sample - 1
                self._started_stream = True
            expected = drive.sample + 1
            gap = frame.first_sample - expected
            if 0 < gap <= MAX_VIRTUAL_GAP:
                drive.advance_idle(gap)
            skip = max(0, expected - frame.first_sample)
            if skip:
                drive.late += min(skip, frame.samples.shape[0])
            if skip < frame.samples.shape[0]:
                drive.advance(frame.samples[skip:])
            self.seq = frame.seq
            self.publish(ActualReason.FRAME)

    def _run_realtime(self) -> None:
        drive = self.drive
        period_ns = max(100_000, int(self.args.period * 1e6))
        delay = max(1, math.ceil(self.params.jitter_buffer / SAMPLE_PERIOD - 1e-9))
        publish_every = max(1, self.args.publish_every)
        t0 = time.monotonic_ns()
        playout = Playout(delay, self.params.watchdog_cycles, t0)
        clock = 0
        last_pub = 0
        next_wake = t0 + period_ns
        setpoints, controls = self._subs[0], self._subs[1]
        starved_ns = delay * SAMPLE_PERIOD_NS
        planned_wake = t0

        def take_in() -> None:
            while (message := controls.try_recv()) is not None:
                self.apply_control(message.payload.to_bytes())
                self.publish(ActualReason.CONTROL)
            while (message := setpoints.try_recv()) is not None:
                try:
                    seq, first, t_ns, flags, values = decode_setpoint_values(
                        message.payload.to_bytes())
                except CodecError as exc:
                    self.bad_frame(exc)
                    continue
                playout.put_values(first, t_ns, flags, values, clock)
                self.seq = seq

        while not self.stop.is_set():
            take_in()
            now = time.monotonic_ns()
            if now - planned_wake > starved_ns:
                # This process woke later than its jitter buffer (a simulated drive shares
                # the host and got no CPU): Zenoh's receive thread, starved with it, may still
                # hold frames the controller sent in time. Let it hand them over before
                # they are counted missing, which would blame the controller. (Measured from
                # the planned wake-up, not the last one: the period itself is no starvation.)
                self.starved += 1
                time.sleep(0.001)
                take_in()
                now = time.monotonic_ns()
            due = (now - t0) // SAMPLE_PERIOD_NS + 1 - clock
            if due > 0:
                samples, present = playout.take_values(due, clock)
                drive.advance(samples, present)
                clock += due
                self.stream_index = playout.last_index
                drive.late = playout.late
            if clock - last_pub >= publish_every:
                self.publish(ActualReason.PERIODIC)
                last_pub = clock
            if not self.supervise():
                return
            now = time.monotonic_ns()
            if next_wake - now > 0:
                time.sleep((next_wake - now) * 1e-9)
                planned_wake = next_wake
                next_wake += period_ns
            else:
                planned_wake = now
                next_wake = now + period_ns

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for obj in [self.token, self.pub, *self._subs]:
            try:
                obj.undeclare()
            except Exception as exc:  # already gone with the session: nothing left to free
                log.debug("%s: undeclare: %s", self.axis, exc)
        try:
            self.session.close()
        except Exception as exc:
            log.debug("%s: session close: %s", self.axis, exc)


def main(argv: list[str] | None = None) -> int:
    """Run one drive process; see the module docstring for the options and exit codes."""
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0) if exc.code in (0, None) else EXIT_USAGE
    logging.basicConfig(stream=sys.stderr, level=getattr(logging, args.log_level),
                        format="agebot drive %(message)s")
    try:
        keys.check_robot_id(args.robot_id)
        params = load_params(args.axis, args.config)
        if not params.min_position <= args.position / params.scale <= params.max_position:
            lo, hi = params.min_position * params.scale, params.max_position * params.scale
            raise DriveConfigError(f"--position = {args.position!r} {params.unit} is outside "
                                   f"{lo:.1f}..{hi:.1f} {params.unit}")
        if args.period <= 0 or args.publish_every < 1:
            raise DriveConfigError(f"--period = {args.period!r} ms must be > 0 and "
                                   f"--publish-every = {args.publish_every!r} >= 1")
    except (ValueError, DriveConfigError) as exc:
        print(f"agebot drive: {exc}", file=sys.stderr)
        return EXIT_USAGE
    user, password = args.user, args.password
    if args.secure is not None:
        from server.bus.security import credentials_for, load_profile

        try:
            cred = credentials_for(load_profile(args.secure), "drive")
        except (ValueError, KeyError) as exc:
            print(f"agebot drive: --secure {args.secure}: {exc}", file=sys.stderr)
            return EXIT_USAGE
        user, password = cred["user"], cred["password"]
    # A real-time drive's only Zenoh callback is the controller's liveliness: one thread
    # (2.9 -> 1.8 % of a core per drive). In lockstep the callbacks do the work.
    try:
        with one_zenoh_thread(enabled=not args.virtual_time), \
                realtime_zenoh_threads(15, enabled=not args.virtual_time):  # loop stays in CFS
            session = open_session("client", connect=args.connect or [DEFAULT_ENDPOINT],
                                   user=user, password=password)
    except SessionConfigError as exc:
        print(f"agebot drive: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as exc:  # zenoh.ZError: no router there
        print(f"agebot drive {args.axis}: cannot open Zenoh: {exc}", file=sys.stderr)
        return EXIT_ZENOH
    alive_key = keys.drive_alive_key(args.robot_id, args.axis)
    try:
        for reply in session.liveliness().get(alive_key, timeout=0.5):
            if reply.ok is not None:
                print(f"agebot drive: drive {args.axis} of {args.robot_id} is already alive "
                      f"({alive_key})", file=sys.stderr)
                session.close()
                return EXIT_USAGE
    except Exception as exc:
        log.debug("%s: liveliness query: %s", args.axis, exc)
    proc = DriveProcess(args, params, session)
    quiet_gc()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        proc.stop.set()

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, on_signal)
        signal.signal(signal.SIGINT, on_signal)
    log.info("%s: up (%s time), robot %s", args.axis,
             "virtual" if args.virtual_time else "real", args.robot_id)
    profile = os.environ.get("AGEBOT_DRIVE_PROFILE")
    try:
        if profile:  # where the time goes: cProfile stats to <profile>.<axis>
            import cProfile

            prof = cProfile.Profile()
            code = int(prof.runcall(proc.run))
            prof.dump_stats(f"{profile}.{args.axis}")
            return code
        return proc.run()
    finally:
        gc.unfreeze()  # let the interpreter free everything (nanobind reports frozen leftovers)


if __name__ == "__main__":
    raise SystemExit(main())
