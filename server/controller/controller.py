"""The motion controller: 2 kHz interpolation, cell state machine, drive supervision.

States (docs/architecture.md): ``disabled`` -> (enable) -> ``standby`` <-> ``moving`` ->
``stopping`` -> ``standby``; any drive fault or lost drive -> ``error_stop``; an E-stop ->
``estop`` (latched). Both of the last two need ``reset`` (-> ``disabled``), which only succeeds
once every drive is alive and free of faults.

Mapping to CiA 402: enable sends 0x06, 0x07, 0x0F in turn and waits for each state; disable
sends 0x06 after a controlled stop; an E-stop or error stop runs the fastest in-limit stop of
every axis that still answers, then sends 0x06 (category 1); reset sends a fault-reset edge
(0x00 then 0x80) and clears injected faults.

Clocks: real time paces frames of samples on the monotonic clock and stays
:data:`LEAD_SAMPLES` ahead of the drives' play-out (which absorbs the OS's wake-up jitter);
virtual time runs in lockstep with the drives (each frame is answered before the next is
sent), as fast as the CPUs allow and deterministically.

All commands from other threads run inside the loop thread (:meth:`Controller.call`), so the
interpolator and the state are only ever touched by one thread.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
import traceback
import warnings
from collections import deque
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, NamedTuple

import numpy as np

from agebot_core.checks.collision import CollisionModel
from agebot_core.checks.supervision import (
    JogReach,
    jog_reach,
    motion_gains,
    path_collision,
    scaled,
    speed_bound,
)
from agebot_core.frames import Cell, Frame
from agebot_core.kinematics import (
    PMObserver,
    elbow_of,
    forward_kinematics,
    pm_forward_codes,
    tcp_pose,
)
from agebot_core.kinematics._xp import SCALAR
from agebot_core.kinematics.sm import sm_forward_xp
from agebot_core.params import AXIS_NAMES, X_NAMES, RobotParams
from agebot_core.planning import (
    Interpolator,
    InterpStatus,
    MotionProgram,
    compile_program,
    sample_blocks,
)
from agebot_core.planning.interpolator import BATCH_MIN_CYCLES
from agebot_core.units import joints_to_display, x_to_display
from server.bus import codecs
from server.bus.realtime import Freer, make_loop_thread_realtime
from server.controller.drive_link import DriveBus
from server.controller.jog import Jog, reach_horizon
from server.controller.line import CHAMBER_OUTPUTS, Line, LineConfig
from server.controller.line_io import LineIo
from server.controller.trace import TraceRecorder
from server.controller.window_planner import WindowPlanner

log = logging.getLogger("agebot.controller")
# the state's TCP angles at a gimbal lock are still a valid display (gamma 0): no warning
# on every snapshot (a filter set once: catch_warnings in the loop thread is not thread-safe)
warnings.filterwarnings("ignore", message="Gimbal lock detected", category=UserWarning)

DISPLAY_SCALE = joints_to_display(np.ones(7)).tolist()
"""Per axis, display units (mm, deg) per SI unit (m, rad)."""
LOOP_STATS_PERIOD_S = 1.0
"""How often the state's loop statistics (wake-up lateness percentiles) are refreshed [s]."""
DT = 0.0005
"""Interpolation cycle [s] (2 kHz)."""
FRAME_SAMPLES_RT = 8
"""Samples per frame in real time (a frame every 4 ms, :data:`codecs.MAX_SAMPLES`)."""
FRAME_SAMPLES_VT = codecs.MAX_VIRTUAL_SAMPLES
"""Samples per frame in virtual time (120 ms): one lockstep round trip with the drives costs
several ms of wall time, so the frame is as long as the bus allows."""
LOOP_PRIORITY = 40
"""``SCHED_FIFO`` priority of the real-time loop thread (above the router's ``SCHED_RR`` 30)."""
LEAD_SAMPLES = 48
"""Real time: how far the controller computes ahead of its own clock [samples] (24 ms: a
frame period plus 20 ms of slack for late wake-ups and late frames). With 12 ms, a cell
beside two busy processes (a software-rendered browser) had every drive count ~185 samples
that came after their tick (``late`` = ``underruns``) in 40 s of jogging, and d1 faulted on its
following error; with 24 ms none, beside three. It costs ~12 ms of jog and stop latency."""
SETTLE_TIMEOUT_S = 0.5
"""Real time: longest wait, after a motion's last setpoint was computed, for every drive to
report it played [s] (it takes the look-ahead plus a drive's publication period, ~40 ms)."""
ACTUAL_TIMEOUT_S = 0.2
"""Real time: a drive whose actuals stop for this long is lost [s]."""
OVERLOAD_WINDOW_S = 1.0
"""Real time: window over which the drives' missed setpoint samples are counted [s]."""
OVERLOAD_MISSED = 100
"""Real time, while the robot moves: a drive that misses more setpoint samples than this
(50 ms) within :data:`OVERLOAD_WINDOW_S` means the controller does not keep its 2 kHz cycle:
alarm ``controller_overload`` and error stop. The drives bridge a missing sample by holding
the last one, which a moving axis cannot do for long without leaving its path."""
VIRTUAL_TIMEOUT_S = 2.0
"""Virtual time: a drive that does not answer a frame within this wall time is lost [s]."""
START_WAIT_S = 2.0
"""Real time: how long the start waits for every drive's first actual before it streams the
home position anyway [s]."""
VIRTUAL_START_WAIT_S = 30.0
"""Virtual time: the same wait [s]. Time stands still meanwhile, and a drive process that
takes seconds to start on a loaded host (two of seven did, once, in a full test run) would
otherwise miss the first frame and be lost for good."""
ENABLE_TIMEOUT_S = 3.0
"""Each step of the enable sequence must be reached within this time [s]."""
STATE_DECIMALS = 6
"""Decimals of the state's numbers in display units (1 nm, 1 µdeg, 1 µA, 1 µs): finer than
any encoder, and the JSON that every watcher decodes 50 times a second stays short (an
enabled cell's state: 3.2 KB of 17-digit floats before)."""
JITTER_DECIMALS = 3
"""Decimals of the loop's wake-up lateness in the state [us]: 1 ns."""


def _rounded(values: np.ndarray) -> list[Any]:
    """``values`` rounded to :data:`STATE_DECIMALS`, as (nested) lists for JSON."""
    return (np.round(values, STATE_DECIMALS) + 0.0).tolist()  # (+ 0.0: no "-0.0")


STATE_PERIOD_S = 0.02
"""State publication period [s] (50 Hz)."""
STANDSTILL = 1e-9
"""Commanded speed below which an axis counts as standing [m/s or rad/s]."""
_HOLDING = (codecs.DriveState.OPERATION_ENABLED, codecs.DriveState.QUICK_STOP_ACTIVE,
            codecs.DriveState.FAULT_REACTION_ACTIVE)
"""Drive states in which the drive holds its axis on the command (powered)."""

MODES = ("auto", "t1")
"""Operating modes: ``auto`` runs recipes and moves at their programmed speeds and refuses
jogs; ``t1`` (manual reduced speed) jogs, moves and steps recipes with every point of the
robot at or under the manual speed (``tcp.manual_velocity``)."""
T1_TOLERANCE = 0.01
"""The T1 supervision stops a motion whose speed bound exceeds the manual speed by this share
(numerical slack of a bound the motion was planned to keep) [-]."""
T1_PLAN_TRIES = 4
"""Re-plans, each slower, a T1 move may take to keep under the manual speed."""
T1_PLAN_SLACK = 0.98
"""Each T1 re-plan aims this much under the manual speed [-]."""


class Planned(NamedTuple):
    """A program planned from a start pose, for :meth:`Controller.cmd_execute`."""

    blocks: Any
    end: np.ndarray
    start: np.ndarray
    gains: np.ndarray | None = None
    """T1: the speed gains (7,) that bound its point speeds (``motion_gains``)."""


class CellState(StrEnum):
    """Controller states of the public contract."""

    DISABLED = "disabled"
    STANDBY = "standby"
    MOVING = "moving"
    STOPPING = "stopping"
    ERROR_STOP = "error_stop"
    ESTOP = "estop"


class ControllerError(ValueError):
    """A command is refused; the message says why."""


@dataclass
class Alarm:
    """An active alarm."""

    code: str
    text: str
    t: float
    axis: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"code": self.code, "text": self.text, "t": self.t, "axis": self.axis}


@dataclass
class Motion:
    """A motion accepted by the controller (a move, a jog step or a recipe)."""

    motion_id: str
    kind: str
    label: str
    owner: str
    done: threading.Event = field(default_factory=threading.Event)
    outcome: str = "running"
    """``running``, ``done``, ``stopped``, ``aborted`` or ``failed``."""
    error: str | None = None
    started: float = 0.0
    ended: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    def result(self) -> dict[str, Any]:
        return {"motion_id": self.motion_id, "motion_kind": self.kind, "outcome": self.outcome,
                "error": self.error, "duration_s": max(0.0, self.ended - self.started)}


class Controller:
    """Owns the interpolator and the drives' enable state; see the module docstring."""

    def __init__(self, params: RobotParams, cell: Cell, link: DriveBus, *,
                 virtual_time: bool = False,
                 on_event: Callable[[dict[str, Any]], None] | None = None,
                 robot_id: str = "agebot1", line: LineConfig | None = None) -> None:
        self.p = params
        self.cell = cell
        self.link = link
        self.virtual_time = virtual_time
        self.loop_scheduling = "not started"
        """How the loop thread is scheduled (for the logs and the state)."""
        self.robot_id = robot_id
        self._on_event = on_event or (lambda event: None)
        self.state = CellState.DISABLED
        self._freer = Freer()
        self._windows = WindowPlanner(wait=virtual_time, free=self._freer.free)
        self.interp = Interpolator(params, DT, position=params.home, free=self._freer.free,
                                   windows=self._windows.window)
        self.jog = Jog(params, DT)
        self.collision = CollisionModel.for_cell(cell, params)
        """The robot's bodies against the cell's walls, for the jogs' reach."""
        self._stop_requested = False
        self.observer = PMObserver(params, dt=DT)
        self.override = 1.0
        self.mode = "auto"
        """Operating mode, one of :data:`MODES` (docs/controller.md "Operating modes")."""
        self._speed_gains: np.ndarray | None = None
        """T1: the speed gains of the motion or jog that runs (``speed_bound``)."""
        self.alarms: list[Alarm] = []
        self._underruns: deque[tuple[float, list[int | None]]] = deque()
        """(time, each drive's missed-sample count) while moving, over the overload window;
        None for a drive that has not yet reported a sample of the motion."""
        self._overload_base: list[int | None] | None = None
        """Each drive's missed-sample count when it first reported a sample computed since the
        motion started (None: not yet); None at rest."""
        self._overload_from = 0
        """First sample index that counts for the overload check (the motion's)."""
        self.motion: Motion | None = None
        self.motions: dict[str, Motion] = {}
        self._motion_counter = 0
        self.sample = 0
        """Index of the next sample to compute (its time is ``sample * DT``)."""
        self.cmd = np.zeros(7)
        self.cmd_vel = np.zeros(7)
        self.cmd_acc = np.zeros(7)
        self.x_cmd = np.zeros(7)
        self._x_cmd_of: np.ndarray | None = None
        """The command that :attr:`x_cmd` was computed for (forward kinematics, the wrist by
        Newton: ~80 us a call in the loop thread, every 4 ms, while the command stands)."""
        self.act = np.zeros(7)
        self.act_vel = np.zeros(7)
        self.x_act = np.zeros(7)
        self.elbow = 1
        self.deadline_misses = 0
        self.frames = 0
        self.trace: TraceRecorder | None = None
        self.last_trace: TraceRecorder | None = None
        self.program_info: dict[str, Any] = {"kind": "idle"}
        self.path_mm: list[list[float]] = []
        self._commands: queue.Queue[tuple[Callable[[], Any], Future[Any]]] = queue.Queue()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._enable_step: tuple[int, codecs.DriveState, float, Future[Any]] | None = None
        self._after_stop: CellState | None = None
        self._settling: tuple[int, float, str, str | None] | None = None
        """Real time: a motion computed to its end whose last sample the drives have yet to
        play: (that sample, deadline [monotonic s], outcome, error)."""
        self._seq = 0
        self._snapshot_lock = threading.Lock()
        self.snapshot_made = threading.Event()
        """Set by the loop thread with every new snapshot (the publisher waits for it)."""
        self._snapshot: dict[str, Any] = {}
        self._snapshot_seq = 0
        self._wake_lateness: list[float] = []
        self._loop_stats_at = -math.inf
        self._jitter: dict[str, Any] = {}
        self._initialised = False
        self._snapshot_wall = 0.0
        self._observer_seeded = False
        self._stream_start = 0.0
        self._segment = -1
        self.outputs: dict[str, str] = {}
        """Cell outputs set by recipes (``spray``, ``air``, ...): ``on``/``off``."""
        self.interp.hold_at_waits = True  # a recipe's wait holds until the line says so
        self.io = LineIo(Line([n for n, pl in cell.places.items() if pl.kind == "chamber"],
                              line, self._robot_place), self.emit)
        """The simulated line (:mod:`server.controller.line`) and the program's waits."""
        self._wait_failure: str | None = None
        """Why the running recipe fails at a wait (its controlled stop is under way)."""

    # -- thread plumbing --------------------------------------------------------------------
    def start(self) -> None:
        """Start the loop thread."""
        self._thread = threading.Thread(target=self._run, name="agebot-controller", daemon=True)
        self._thread.start()

    def close(self) -> None:
        """Stop the loop thread (the drives see the watchdog and stop on their own)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._freer.close()
        self._windows.close()

    def call(self, fn: Callable[[], Any], timeout: float = 5.0) -> Any:
        """Run ``fn`` inside the loop thread between two frames and return its result."""
        future: Future[Any] = Future()
        self._commands.put((fn, future))
        return future.result(timeout=timeout)

    def call_async(self, fn: Callable[[], Future[Any]], timeout: float) -> Any:
        """Run ``fn`` in the loop; it returns a future that completes later."""
        inner: Future[Future[Any]] = Future()
        self._commands.put((fn, inner))
        return inner.result(timeout=5.0).result(timeout=timeout)

    def _drain_commands(self) -> None:
        while True:
            try:
                command = self._commands.get_nowait()
            except queue.Empty:
                return
            self._run_command(*command)

    def _run_command(self, fn: Callable[[], Any], future: Future[Any]) -> None:
        if future.set_running_or_notify_cancel():
            try:
                result = fn()
            except Exception as exc:  # the caller gets the error, the loop goes on
                future.set_exception(exc)
            else:
                self._snapshot_wall = 0.0
                self._maybe_snapshot()
                future.set_result(result)

    def numbered_state(self) -> tuple[int, dict[str, Any]]:
        """``(number, snapshot)``: the last state snapshot (display units, refreshed every
        :data:`STATE_PERIOD_S`; a read-only dict) and its number, which grows with each."""
        with self._snapshot_lock:
            return self._snapshot_seq, self._snapshot

    def current_joints(self) -> np.ndarray:
        """The commanded joints [m, rad] (thread-safe copy)."""
        return self.cmd.copy()

    def _maybe_snapshot(self) -> None:
        now = time.monotonic()
        if now - self._snapshot_wall >= STATE_PERIOD_S:
            self._snapshot_wall = now
            payload = self.state_payload()
            with self._snapshot_lock:
                self._snapshot = payload
                self._snapshot_seq += 1
            self.snapshot_made.set()

    # -- events and alarms ------------------------------------------------------------------
    @property
    def now(self) -> float:
        """Controller time [s]: sample clock."""
        return self.sample * DT

    def emit(self, kind: str, **fields: Any) -> None:
        """Publish an event (thread-safe)."""
        self._on_event({"schema": "agebot.event/1", "t": self.now, "kind": kind, **fields})

    def _set_state(self, state: CellState) -> None:
        if state != self.state:
            old = self.state
            self.state = state
            self.emit("state", state=state.value, previous=old.value)
            self._snapshot_wall = 0.0
            self._maybe_snapshot()

    def raise_alarm(self, code: str, text: str, axis: str | None = None) -> None:
        """Add an alarm (once per code and axis) and publish it."""
        if any(a.code == code and a.axis == axis for a in self.alarms):
            return
        alarm = Alarm(code, text, self.now, axis)
        self.alarms.append(alarm)
        log.warning("alarm %s at t=%.4f s: %s", code, self.now, text)
        self.emit("alarm", **alarm.as_dict())

    # -- the loop ---------------------------------------------------------------------------
    def _initial_sync(self) -> None:
        """Take the commanded position from the drives' actuals once they answer."""
        wait = VIRTUAL_START_WAIT_S if self.virtual_time else START_WAIT_S
        if self.link.wait_until(lambda links: all(lk.actual is not None for lk in links), wait):
            self.cmd = np.array([lk.actual.position for lk in self.link.links])  # type: ignore[union-attr]
        else:
            silent = [lk.axis for lk in self.link.links if lk.actual is None]
            log.warning("no actual from %s within %g s of the start: the command is home "
                        "until the drives report", " ".join(silent), wait)
            self.cmd = np.array(self.p.home)
        # the measured joints too, before the first cycle's follow-up copies them into the
        # command (left at zeros, they went out as the first 12 ms of setpoints: a drive
        # enabled within 100 ms of the start played them, a following error of 63 mm on a
        # wrist axis). Positions only: an observer step here would make virtual time depend on
        # whether the drives answered in time.
        self.act = self.cmd.copy()
        self._sync_interp(self.cmd)
        self._initialised = True

    def _sync_interp(self, position: np.ndarray, velocity: np.ndarray | None = None,
                     acceleration: np.ndarray | None = None) -> None:
        """Hand the commanded state to the interpolator (after a Cartesian jog, at enable)."""
        self.interp.q = np.array(position, dtype=float)
        self.interp.qd = np.zeros(7) if velocity is None else np.array(velocity, dtype=float)
        self.interp.qdd = np.zeros(7) if acceleration is None else np.array(acceleration,
                                                                              dtype=float)
        self.interp.x = forward_kinematics(self.interp.q, self.p)

    def _run(self) -> None:
        if not self.virtual_time:
            self.loop_scheduling = make_loop_thread_realtime(LOOP_PRIORITY)
        self._initial_sync()
        while not self._stop.is_set():
            try:
                if self.virtual_time:
                    self._run_virtual()
                else:
                    self._run_real()
            except Exception as exc:  # never leave the drives without setpoints silently
                traceback.print_exc()
                self.raise_alarm("controller_error", f"controller internal error: "
                                 f"{type(exc).__name__}: {exc}")
                try:
                    self._error_stop()
                except Exception:
                    traceback.print_exc()

    def _run_real(self) -> None:
        period = FRAME_SAMPLES_RT * DT
        now = time.monotonic()
        self._stream_start = now
        t0 = now - self.sample * DT  # sample k is computed for t0 + k DT
        next_wake = now
        while not self._stop.is_set():
            self.link.poll()
            self._drain_commands()
            now = time.monotonic()
            due = int((now - t0) / DT) + LEAD_SAMPLES
            while self.sample < due:
                n = min(codecs.MAX_SAMPLES, due - self.sample)
                self._frame(n)
            self._supervise_real(now)
            self._close_when_played(now)
            self._maybe_snapshot()
            next_wake += period
            delay = next_wake - time.monotonic()
            if delay > 0:
                time.sleep(delay)
                late = max(0.0, time.monotonic() - next_wake)
                self._wake_lateness.append(late)

            else:
                self._wake_lateness.append(-delay)

                if -delay > 0.1:  # hopelessly behind (suspended): resynchronise the clock
                    next_wake = time.monotonic()
            if len(self._wake_lateness) > 20000:
                del self._wake_lateness[:10000]

    def _run_virtual(self) -> None:
        # Virtual time stands still while nothing moves, so that a command lands at the same
        # virtual time however long it took to arrive: the same inputs give the same trace.
        while not self._stop.is_set():
            if not self._busy() and self._enable_step is None and self.motion is None:
                self._maybe_snapshot()
                try:
                    command = self._commands.get(timeout=STATE_PERIOD_S)
                except queue.Empty:
                    continue
                self._run_command(*command)
            self._drain_commands()
            seq = self._frame(FRAME_SAMPLES_VT)
            if not self.link.wait_frame(seq, VIRTUAL_TIMEOUT_S):
                missing = [lk.axis for lk in self.link.links if lk.frame_seq != seq]
                for axis in missing:
                    self.link.links[self.link.index[axis]].alive = False
                self._drive_lost(missing, "did not answer a frame in virtual time")
            self._supervise_actuals()
            self._maybe_snapshot()

    def _frame(self, n: int) -> int:
        """Compute and send ``n`` samples; returns the frame's seq."""
        samples = np.empty((n, 7, 3))
        first = self.sample
        if self.trace is not None:  # the actuals taken in since the last frame
            self._trace_measured()
        self.io.advance(self.now)
        k = 0
        while k < n:
            if (n - k >= BATCH_MIN_CYCLES and self.interp.busy and not self.jog.active
                    and self._enable_step is None and self.interp.waiting is None):
                k += self._cycles(samples[k:])
                continue
            self._cycle()
            samples[k, :, 0] = self.cmd
            samples[k, :, 1] = self.cmd_vel
            samples[k, :, 2] = self.cmd_acc
            self.sample += 1
            k += 1
        if self.mode == "t1" and self.motion is not None:
            self._supervise_speed(samples[:, :, 1])
        if self.trace is not None:
            self.trace.add((first + np.arange(n)) * DT, samples[:, :, 0])
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        # The drives play the stream out on their own clocks, a jitter buffer after the first
        # frame arrived (the samples' own time is sent for the record). The timestamped mode
        # of the bus (SETPOINT_MONOTONIC) gave hundreds of underruns per move here: not used.
        self.link.send_frame(self._seq, first, first * codecs.SAMPLE_PERIOD_NS, samples)
        self.frames += 1
        return self._seq

    def _supervise_speed(self, velocities: np.ndarray) -> None:
        """T1: a controlled stop, with an alarm, once a frame's setpoints (velocities (n, 7))
        would move a point of the robot faster than the manual speed."""
        limit = self.p.manual_tcp_velocity
        gains = self._speed_gains
        bound = float(speed_bound(gains, velocities).max()) if gains is not None else math.inf
        if bound <= limit * (1.0 + T1_TOLERANCE) or self._stop_requested:
            return
        what = (f"a point of the robot would move at {bound * 1e3:.0f} mm/s"
                if gains is not None else "a motion without a speed bound runs")
        self.raise_alarm("t1_speed", f"T1 speed supervision: {what}, over the "
                         f"{limit * 1e3:.0f} mm/s of T1: controlled stop")
        self._controlled_stop()

    def _cycle(self) -> None:
        """One 0.5 ms interpolation cycle."""
        if self._enable_step is not None:
            self._advance_enable()
        if self.jog.active:
            self.jog.step(self.now)
            self.cmd = self.jog.position
            self.cmd_vel, self.cmd_acc = self.jog.velocity, self.jog.acceleration
            if not self.jog.active:
                self._sync_interp(self.cmd, self.cmd_vel, self.cmd_acc)
                if np.any(np.abs(self.cmd_vel) > STANDSTILL):
                    self.interp.jog(np.zeros(7))  # ended at a border: bring the axes to rest
                else:
                    self._interp_finished()
        elif self.interp.busy:
            if self.io.wait is not None:
                self._poll_wait()
            sp = self.interp.step()
            self.cmd = np.array(sp.position)
            self.cmd_vel = np.array(sp.velocity)
            self.cmd_acc = np.array(sp.acceleration)
            self._segment = sp.segment
            self._program_cycles_done(((sp.segment, 1),))
        else:
            self.cmd_vel = np.zeros(7)
            self.cmd_acc = np.zeros(7)
            if self._follow_up():
                self.cmd = self.act.copy()

    def _cycles(self, rows: np.ndarray) -> int:
        """Cycles of a running program into ``rows`` (m, 7, 3) at once, as many
        :meth:`_cycle` calls would (:meth:`Interpolator.step_many`); returns how many."""
        out = self.interp.step_many(rows.shape[0])
        m = out.cycles
        rows[:m, :, 0] = out.position
        rows[:m, :, 1] = out.velocity
        rows[:m, :, 2] = out.acceleration
        self.sample += m - 1  # the last cycle's time, for what it fires
        self.cmd = out.position[-1].copy()
        self.cmd_vel = out.velocity[-1].copy()
        self.cmd_acc = out.acceleration[-1].copy()
        self._segment = int(out.segment[-1])
        segments, counts = np.unique(out.segment, return_counts=True)
        self._program_cycles_done(zip(segments.tolist(), counts.tolist(), strict=True))
        self.sample += 1
        return m

    def _program_cycles_done(self, runs: Iterable[tuple[int, int]]) -> None:
        """After cycles of a running program (``runs``: program segment, cycles): the I/O
        events they fired, a recipe's time in its chambers, and the program's end."""
        for fired in self.interp.pop_events():
            self._io_event(fired.event.name, fired.event.value, fired.segment)
        if self.motion is not None and self.motion.kind == "recipe":
            times = self.motion.meta.setdefault("chamber_times", {})
            for segment, cycles in runs:
                chamber = self._recipe_item(self.motion, segment)[1]
                if chamber:
                    times[chamber] = times.get(chamber, 0.0) + cycles * DT
        if not self.interp.busy:
            self._interp_finished()

    def _follow_up(self) -> bool:
        """Unpowered axes: the command follows the measured position (no jump at enable).

        True while the cell is disabled or stopped and no drive holds its axis in position,
        up to the moment the enable sequence sends Enable operation.
        """
        if self.state not in (CellState.DISABLED, CellState.ERROR_STOP, CellState.ESTOP):
            return False
        if self._enable_step is not None and self._enable_step[0] >= 2:
            return False
        return not any(lk.actual is not None and lk.actual.state in _HOLDING
                       for lk in self.link.links)

    def _io_event(self, name: str, value: Any, segment: int) -> None:
        """An I/O marker passed: ``io`` markers carry ``"spray=on air=off"`` style outputs
        (the line sets them in the active chamber), ``wait`` markers hold the motion."""
        chamber = (self._recipe_item(self.motion, segment)[1]
                   if self.motion is not None and self.motion.kind == "recipe" else None)
        if name == "io" and isinstance(value, str):
            for pair in value.split():
                key, _, state = pair.partition("=")
                self.outputs[key] = state
            self.io.set_outputs(value, chamber, self.now)
        self.emit("io", name=name, value=value, segment=segment, outputs=dict(self.outputs))
        if name == "wait" and isinstance(value, str) and self.interp.waiting is not None:
            failure = self.io.begin_wait(value, chamber, self._step_where(segment))
            if failure is not None:
                self._fail_at_wait(failure)

    def _step_where(self, segment: int) -> str:
        """``steps[3] (line 12)``: the recipe step of program ``segment`` and its line."""
        if self.motion is None:
            return f"segment {segment}"
        path, _, k = self._recipe_item(self.motion, segment)
        items = self.motion.meta.get("items") or []
        line = items[k][2] if 0 <= k < len(items) and len(items[k]) > 2 else None
        return f"{path or f'segment {segment}'}" + (f" (line {line})" if line else "")

    def _poll_wait(self) -> None:
        """A cycle at a wait: go on once the signal has its state, fail at the timeout."""
        if self.interp.waiting is None:  # stopped or E-stopped at the wait
            self.io.wait = None
            return
        held = self.interp.status == InterpStatus.PAUSED
        result = self.io.poll_wait(self.now, DT, held)
        if result is True:
            self.interp.release_wait()
        elif isinstance(result, str):
            self._fail_at_wait(result)

    def _fail_at_wait(self, message: str) -> None:
        """The run fails at its wait: a controlled stop there (the robot stands already)."""
        self.io.wait = None
        self._wait_failure = message
        log.warning("recipe failed at t=%.4f s: %s", self.now, message)
        self._controlled_stop()

    def _robot_place(self) -> str | None:
        """The place whose box the commanded wrist centre is over (x and z in MCS)."""
        x, z = float(self.x_cmd[0]), float(self.x_cmd[2])
        for name, place in self.cell.places.items():
            if place.x[0] <= x <= place.x[1] and place.z[0] <= z <= place.z[1]:
                return name
        return None

    def cmd_io_force(self, signal: str, state: bool) -> dict[str, Any]:
        return self.io.force(signal, state, self.now)

    def cmd_io_release(self, signal: str) -> dict[str, Any]:
        return self.io.release(signal, self.now)

    def _recipe_item(self, motion: Motion, segment: int | None = None
                     ) -> tuple[str, str | None, int]:
        """(path, chamber, item index) of the recipe step of program ``segment`` (default:
        the one being executed)."""
        items = motion.meta.get("items") or []
        k = motion.meta.get("first_item", 0) + max(self._segment if segment is None
                                                    else segment, 0)
        if 0 <= k < len(items):
            return items[k][0], items[k][1], k
        return "", None, k

    def _trace_measured(self) -> None:
        """Hand the measured part of the next trace rows to the recorder (once per frame:
        the actuals only change between frames), with the program segment being executed."""
        assert self.trace is not None
        links = self.link.links
        self.trace.measured(
            self.act, self.x_cmd, self.x_act,
            [lk.actual.following_error if lk.actual else 0.0 for lk in links],
            [int(lk.actual.state) if lk.actual else -1 for lk in links],
            self._segment if self.interp.busy else -1)

    def _x_of(self, theta: np.ndarray) -> np.ndarray:
        x, y, z, phi = sm_forward_xp(theta[0], theta[1], theta[2], theta[3], self.p, SCALAR)
        try:
            wrist = forward_kinematics(theta, self.p, x0=self.x_cmd[4:])[4:]
        except ValueError:
            wrist = self.x_cmd[4:]
        return np.array([x, y, z, phi, *wrist])

    # -- supervision ------------------------------------------------------------------------
    def _supervise_real(self, now: float) -> None:
        since = max(self._stream_start, 0.0)
        gone = [lk.axis for lk in self.link.links
                if lk.actual is not None and (not lk.alive or lk.losses != lk.losses_seen)]
        for lk in self.link.links:
            lk.losses_seen = lk.losses
        if gone:
            self._drive_lost(gone, "its liveliness token is gone (process or link lost)")
        silent = [lk.axis for lk in self.link.links if lk.actual is not None and lk.alive
                  and now - max(lk.received, since) > ACTUAL_TIMEOUT_S]
        if silent:
            self._drive_lost(silent, f"no actual for more than {ACTUAL_TIMEOUT_S * 1e3:.0f} ms")
        self._supervise_actuals()
        self._check_overload(now)

    def _check_overload(self, now: float) -> None:
        """Error stop when a drive missed too many setpoint samples while the robot moved."""
        history = self._underruns
        if self.state not in (CellState.MOVING, CellState.STOPPING):
            history.clear()  # a standing axis loses nothing by a missed sample
            self._overload_base = None
            return
        base = self._overload_base
        if base is None:
            # Only samples of the motion count: misses at rest just before it (a compile
            # holding the GIL) reach the controller in actuals that come after the start.
            base = self._overload_base = [None] * len(self.link.links)
            self._overload_from = self.sample
        counts: list[int | None] = []
        for i, lk in enumerate(self.link.links):
            a = lk.actual
            if base[i] is None and a is not None and a.sample >= self._overload_from:
                base[i] = a.underruns
            counts.append(a.underruns if a is not None and base[i] is not None else None)
        history.append((now, counts))
        while now - history[0][0] > OVERLOAD_WINDOW_S:
            history.popleft()
        for lk, count, first, b in zip(self.link.links, counts, history[0][1], base,
                                       strict=True):
            if count is None:
                continue
            missed = count - (b if first is None else first)  # type: ignore[operator]
            if missed > OVERLOAD_MISSED:
                self.raise_alarm(
                    "controller_overload",
                    f"controller overload: drive {lk.axis} missed {missed} setpoint samples "
                    f"({missed * DT * 1e3:.0f} ms) in the last {OVERLOAD_WINDOW_S:.0f} s while "
                    f"the robot moved (limit {OVERLOAD_MISSED}): the 2 kHz cycle was not kept",
                    lk.axis)
                self._error_stop()
                return

    def _take_actuals(self) -> None:
        """Measured joints, X measured (with the wrist observer) and X commanded, from the
        drives' last actuals."""
        links = self.link.links
        positions = []
        velocities = []
        for lk in links:
            a = lk.actual
            positions.append(a.position if a else 0.0)
            velocities.append(a.velocity if a else 0.0)
        self.act = np.array(positions)
        self.act_vel = np.array(velocities)
        self.deadline_misses = sum(lk.actual.underruns for lk in links if lk.actual)
        wrist = self._observe_wrist()
        x, y, z, phi = sm_forward_xp(self.act[0], self.act[1], self.act[2], self.act[3], self.p,
                                     SCALAR)
        self.x_act = np.array([x, y, z, phi, *wrist])
        if self._x_cmd_of is None or not np.array_equal(self._x_cmd_of, self.cmd):
            self.x_cmd = self._x_of(self.cmd)
            self._x_cmd_of = self.cmd.copy()

    def _supervise_actuals(self) -> None:
        """Take the actuals in, then stop the cell on a drive fault or a drive that left
        Operation enabled."""
        self._take_actuals()
        links = self.link.links
        now = time.monotonic()
        for lk in links:
            a = lk.actual
            if a is None or lk.control_pending(now):
                continue
            if a.state in (codecs.DriveState.FAULT, codecs.DriveState.FAULT_REACTION_ACTIVE) \
                    or a.fault != codecs.FaultCode.NONE:
                self.raise_alarm(f"drive_fault_{a.fault.name.lower()}",
                                 f"drive {lk.axis}: {a.fault.text} (0x{int(a.fault):04X})",
                                 lk.axis)
                self._error_stop()
            elif self.state in (CellState.STANDBY, CellState.MOVING, CellState.STOPPING) \
                    and a.state != codecs.DriveState.OPERATION_ENABLED \
                    and self._enable_step is None:
                self.raise_alarm("drive_disabled",
                                 f"drive {lk.axis} left Operation enabled ({a.state.label})",
                                 lk.axis)
                self._error_stop()

    def _observe_wrist(self) -> tuple[float, float, float]:
        """PMObserver on the measured l1..l3 (re-seeded by Newton when it has no good pose)."""
        l_m = (float(self.act[4]), float(self.act[5]), float(self.act[6]))
        if not all(self.link.links[i].actual is not None for i in (4, 5, 6)):
            return self.observer.x_p
        if not self._observer_seeded or self.observer.status:
            result = pm_forward_codes(np.array(l_m), self.p, x0=self.x_cmd[4:])
            if int(result.status):
                return self.observer.x_p
            a, b, g = (float(v) for v in result.x_p)
            self.observer.reset((a, b, g))
            self._observer_seeded = True
        return self.observer.update(l_m, (float(self.act_vel[4]), float(self.act_vel[5]),
                                          float(self.act_vel[6])))

    def _control(self, controlword: int | None = None, axes: list[int] | None = None,
                 injection: codecs.Injection = codecs.Injection.NONE, value: float = 0.0,
                 clear: bool = False) -> None:
        """Send a control message; in virtual time wait for every answer (lockstep)."""
        seq = self.link.send_control(controlword, axes, injection, value, clear)
        if self.virtual_time:
            self.link.wait_control(seq, axes, VIRTUAL_TIMEOUT_S)

    def _drive_lost(self, axes: list[str], why: str) -> None:
        for axis in axes:
            self.raise_alarm("drive_lost", f"drive {axis} lost: {why}", axis)
        if self.state != CellState.DISABLED or self._enable_step is not None:
            self._error_stop()

    def _error_stop(self) -> None:
        if self.state in (CellState.ERROR_STOP,):
            return
        was_estop = self.state == CellState.ESTOP
        self._fast_stop()
        if not was_estop:
            self._set_state(CellState.ERROR_STOP)
        self._fail_enable("error stop")

    def _fast_stop(self) -> None:
        """The fastest in-limit stop of every axis (category 1)."""
        if self.jog.active:
            self.jog.active = False
            self._sync_interp(self.cmd, self.cmd_vel, self.cmd_acc)
        self.interp.estop()
        self._after_stop = None
        if self.motion is not None:
            cause = self.alarms[-1].text if self.alarms else "an error stop or E-stop"
            self._motion_finished("stopped", f"stopped by {cause}")

    # -- enable sequence --------------------------------------------------------------------
    def _begin_enable(self) -> Future[Any]:
        future: Future[Any] = Future()
        if self.state != CellState.DISABLED:
            future.set_exception(ControllerError(f"enable refused: the cell is {self.state.value}"
                                                 + (" (reset first)" if self.state in
                                                    (CellState.ERROR_STOP, CellState.ESTOP)
                                                    else "")))
            return future
        missing = [lk.axis for lk in self.link.links if lk.actual is None or not lk.alive]
        if missing:
            future.set_exception(ControllerError(f"enable refused: drive(s) {' '.join(missing)} "
                                                 "not connected"))
            return future
        # the measured joints now (in virtual time no frame may have run since the start);
        # taken here, at a fixed point of the command sequence, so that virtual time stays
        # deterministic
        self._take_actuals()
        self.cmd = self.act.copy()
        self._sync_interp(self.cmd)
        self.elbow = elbow_of(self.cmd)
        self._control(codecs.CW_SHUTDOWN)
        self._enable_step = (0, codecs.DriveState.READY_TO_SWITCH_ON,
                             time.monotonic() + ENABLE_TIMEOUT_S, future)
        return future

    def _advance_enable(self) -> None:
        assert self._enable_step is not None
        step, wanted, deadline, future = self._enable_step
        states = [lk.actual.state if lk.actual else None for lk in self.link.links]
        now = time.monotonic()
        if all(s == wanted and not lk.control_pending(now)
               for lk, s in zip(self.link.links, states, strict=True)):
            if step == 0:
                self._control(codecs.CW_SWITCH_ON)
                self._enable_step = (1, codecs.DriveState.SWITCHED_ON,
                                     time.monotonic() + ENABLE_TIMEOUT_S, future)
            elif step == 1:
                self.cmd = self.act.copy()
                self._sync_interp(self.cmd)
                self._control(codecs.CW_ENABLE_OPERATION)
                self._enable_step = (2, codecs.DriveState.OPERATION_ENABLED,
                                     time.monotonic() + ENABLE_TIMEOUT_S, future)
            else:
                self._enable_step = None
                self._set_state(CellState.STANDBY)
                future.set_result({"state": self.state.value})
        elif time.monotonic() > deadline:
            bad = [f"{lk.axis} is {s.label if s is not None else 'silent'}"
                   for lk, s in zip(self.link.links, states, strict=True) if s != wanted]
            self._enable_step = None
            self._control(codecs.CW_SHUTDOWN)
            future.set_exception(ControllerError(f"enable failed: waiting for {wanted.label}: "
                                                 + ", ".join(bad)))

    def _fail_enable(self, why: str) -> None:
        if self._enable_step is not None:
            future = self._enable_step[3]
            self._enable_step = None
            if not future.done():
                future.set_exception(ControllerError(f"enable aborted: {why}"))

    # -- motion bookkeeping -----------------------------------------------------------------
    def _new_motion(self, kind: str, label: str, owner: str, **meta: Any) -> Motion:
        self._motion_counter += 1
        motion = Motion(f"m{self._motion_counter}", kind, label, owner, started=self.now,
                        meta=meta)
        self.motions[motion.motion_id] = motion
        if len(self.motions) > 200:
            for key in list(self.motions)[:100]:
                if self.motions[key].done.is_set():
                    del self.motions[key]
        self.motion = motion
        self.emit("motion_started", motion_id=motion.motion_id, motion_kind=kind, label=label,
                  owner=owner)
        return motion

    def _motion_finished(self, outcome: str, error: str | None = None) -> None:
        motion = self.motion
        self._settling = None  # closed here, whatever closed it (an E-stop while settling)
        if motion is None:
            return
        self.motion = None
        motion.outcome = outcome
        motion.error = error
        motion.ended = self.now
        self._wait_failure = None
        if motion.kind == "recipe":
            self.io.run_ended(self.now, outcome == "done")
            if outcome != "done":  # as the line: no chamber output stays on
                self.outputs.update({k: "off" for k, v in self.outputs.items()
                                     if v == "on" and k in CHAMBER_OUTPUTS})
        self.program_info = {"kind": "idle"}
        self.interp.release()  # its blocks go now, not when the next motion starts
        self._windows.cancel()
        self.emit("motion_done" if outcome == "done" else "motion_ended",
                  **motion.result())
        motion.done.set()
        if self.state in (CellState.MOVING, CellState.STOPPING):
            self._set_state(CellState.STANDBY)

    def _interp_finished(self) -> None:
        """The interpolator (or a Cartesian jog) came to rest: close the motion.

        In real time a program's motion closes (``motion_done``, ``move`` with ``wait``
        answered, standby) only once every drive has played its last sample, the look-ahead
        later (:meth:`_close_when_played`): then the measured joints are at the end. A jog
        closes at once (hold-to-run: the next press must not wait).
        """
        stopped = self._stop_requested
        self._stop_requested = False
        status = self.interp.status
        if self.state in (CellState.ESTOP, CellState.ERROR_STOP):
            self._after_stop = None
            self._control(codecs.CW_SHUTDOWN)
            if self.motion is not None:
                self._motion_finished("stopped", "E-stop or error stop")
            return
        outcome: tuple[str, str | None] | None = None
        if self._wait_failure is not None and self.motion is not None:
            outcome = ("failed", self._wait_failure)
            if not self.virtual_time:
                self._settling = (self.sample, time.monotonic() + SETTLE_TIMEOUT_S, *outcome)
                return
        elif status == InterpStatus.ERROR:
            self.raise_alarm("motion_failed", f"motion failed: {self.interp.error}")
            outcome = ("failed", self.interp.error)
        elif self.motion is not None:
            message = self.jog.message if self.motion.kind == "jog" else None
            if self.motion.outcome == "aborting":
                outcome = ("aborted", "aborted by the operator")
            elif stopped or message:
                outcome = ("stopped", message or "stopped before the end")
            else:
                outcome = ("done", None)
            if not self.virtual_time and self.motion.kind != "jog":
                self._settling = (self.sample, time.monotonic() + SETTLE_TIMEOUT_S, *outcome)
                return
        self._close_motion(outcome)

    def _close_when_played(self, now: float) -> None:
        """Close the motion of :attr:`_settling` once every live drive reports its last sample
        played (or after :data:`SETTLE_TIMEOUT_S`)."""
        if self._settling is None:
            return
        last, deadline, outcome, error = self._settling
        if now < deadline and not all(lk.actual is not None and lk.actual.sample >= last
                                      for lk in self.link.links if lk.alive):
            return
        self._close_motion((outcome, error))  # (clears _settling)

    def _close_motion(self, outcome: tuple[str, str | None] | None) -> None:
        after = self._after_stop
        self._after_stop = None
        if outcome is not None:
            self._motion_finished(*outcome)
        if self.state in (CellState.MOVING, CellState.STOPPING):
            self._set_state(CellState.STANDBY)
        if after == CellState.DISABLED:
            self._control(codecs.CW_SHUTDOWN)
            self._set_state(CellState.DISABLED)

    # -- commands (run in the loop thread) --------------------------------------------------
    def _require_motion_ok(self, action: str) -> None:
        if self.state == CellState.ESTOP:
            raise ControllerError(f"{action} refused: E-stop is latched (reset first)")
        if self.state == CellState.ERROR_STOP:
            raise ControllerError(f"{action} refused: error stop (reset first): "
                                  + "; ".join(a.text for a in self.alarms[-3:]))
        if self.state == CellState.DISABLED:
            raise ControllerError(f"{action} refused: the drives are disabled (enable first)")
        if self.state == CellState.STOPPING:
            raise ControllerError(f"{action} refused: the robot is stopping")

    def cmd_enable(self) -> Future[Any]:
        return self._begin_enable()

    def cmd_disable(self) -> dict[str, Any]:
        if self.state in (CellState.ESTOP, CellState.ERROR_STOP, CellState.DISABLED):
            self._control(codecs.CW_SHUTDOWN)
            return {"state": self.state.value}
        if self.state == CellState.STANDBY and not self._busy():
            self._control(codecs.CW_SHUTDOWN)
            self._set_state(CellState.DISABLED)
        else:
            self._controlled_stop()
            self._after_stop = CellState.DISABLED
        return {"state": self.state.value}

    def _busy(self) -> bool:
        return self.jog.active or self.interp.busy

    def _controlled_stop(self) -> None:
        if self.jog.active:
            self.jog.halt()
            self._stop_requested = True
            return
        if self.interp.busy:
            self._stop_requested = True
            self.interp.stop()
            if self.state == CellState.MOVING:
                self._set_state(CellState.STOPPING)

    def cmd_stop(self) -> dict[str, Any]:
        self._controlled_stop()
        return {"state": self.state.value}

    def cmd_estop(self, source: str) -> dict[str, Any]:
        if self.state != CellState.ESTOP:
            self.raise_alarm("estop", f"E-stop pressed by {source}")
            self._fail_enable("E-stop")
            self._fast_stop()
            self._set_state(CellState.ESTOP)
            if not self.interp.busy:
                self._control(codecs.CW_SHUTDOWN)
        return {"state": self.state.value}

    def cmd_reset(self, by: str = "cell") -> dict[str, Any]:
        """Clear faults and alarms; the ``reset`` event names ``by``, who acknowledged them."""
        if self.state in (CellState.MOVING, CellState.STOPPING) or self._busy():
            raise ControllerError("reset refused: the robot is still moving")
        dead = [lk.axis for lk in self.link.links if not lk.alive or lk.actual is None]
        if dead:
            raise ControllerError(f"reset refused: drive(s) {' '.join(dead)} not connected "
                                  "(restart them first)")
        self._control(codecs.CW_DISABLE_VOLTAGE, clear=True)
        self._control(codecs.CW_FAULT_RESET)
        self._control(codecs.CW_SHUTDOWN)
        self.alarms.clear()
        self.interp.reset()
        self._set_state(CellState.DISABLED)
        self.emit("reset", by=by)
        return {"state": self.state.value}

    def cmd_override(self, fraction: float) -> dict[str, Any]:
        self.override = fraction
        self.interp.set_override(fraction)
        return {"override": fraction}

    def jog_reach(self, frame: str, axis: int, velocity: float, pcs: Frame | None
                  ) -> JogReach | None:
        """How far a jog may go from the commanded joints before the robot comes within the
        cell's margin of its walls (call outside the loop thread: a scan costs milliseconds);
        None for a stop."""
        if velocity == 0.0 or self.mode != "t1":
            return None
        speed_limit = self.p.manual_tcp_velocity * self.override
        horizon = reach_horizon(self.p, frame, axis, velocity, speed_limit)
        return jog_reach(self.collision, self.cmd.copy(), frame, axis, velocity, horizon,
                         self.cell.jog_margin, pcs, self.elbow, self.p.manual_tcp_velocity)

    def require_jog_mode(self) -> None:
        """Raises ControllerError unless the cell is in T1, where jogs run."""
        if self.mode != "t1":
            raise ControllerError("jog refused: the cell is in AUTO, and jogging is a T1 "
                                  "function (switch the mode to T1 first)")

    def cmd_jog(self, frame: str, axis: int, velocity: float, pcs: Frame | None,
                owner: str, reach: JogReach | None) -> dict[str, Any]:
        """Start or renew a jog; ``reach`` is :meth:`jog_reach`'s for it."""
        self._require_motion_ok("jog")
        if velocity != 0.0:
            self.require_jog_mode()
            if reach is None:
                raise ControllerError("jog refused: it has no reach (the mode changed): "
                                      "try again")
        if self.motion is not None and self.motion.kind != "jog":
            raise ControllerError(f"jog refused: motion {self.motion.motion_id} "
                                  f"({self.motion.label}) is running")
        if velocity == 0.0:
            return self.cmd_jog_stop()
        if self.motion is None:
            self._new_motion("jog", f"jog {frame} {self._coordinate_name(frame, axis)}", owner)
            self._set_state(CellState.MOVING)
        if self.jog.active and (frame, axis, pcs) != (self.jog.frame, self.jog.axis, self.jog.pcs):
            raise ControllerError(f"jog refused: a jog of {self.jog.frame} "
                                  f"{self._coordinate_name(self.jog.frame, self.jog.axis)} "
                                  "is still running (release it first)")
        self.jog.start(frame, axis, velocity, self.now, self.cmd, self.elbow, pcs,
                       self.p.manual_tcp_velocity * self.override, reach)
        self._speed_gains = reach.gains if reach is not None else None
        return {"jogging": True, "motion_id": self.motion.motion_id if self.motion else None}

    @staticmethod
    def _coordinate_name(frame: str, axis: int) -> str:
        return (AXIS_NAMES if frame == "ACS" else X_NAMES)[axis]

    def cmd_jog_stop(self) -> dict[str, Any]:
        if self.jog.active:
            self.jog.halt()
        return {"jogging": self._busy() and self.motion is not None and self.motion.kind == "jog"}

    def compile(self, program: MotionProgram, params: RobotParams | None = None,
                refused: str = "move refused") -> Planned:
        """Plan ``program`` from the commanded position (call outside the loop thread).

        ``params`` replaces the robot parameters for planning (a recipe's tool); ``refused``
        begins the message of a refusal. In T1 the program's speeds are lowered until no
        point of the robot moves faster than the manual speed (:func:`motion_gains`).

        Raises:
            ControllerError: while the robot moves, when the path would make the robot touch
                the cell (``supervision.path_collision``), or when T1 cannot slow it enough;
                PlanningError for a refused program.
        """
        start = self.planning_start()
        p = params or self.p
        t1 = self.mode == "t1"
        blocks, end = compile_program(program, start, p)
        samples = sample_blocks(blocks, end, start, p, DT)
        model = self.collision if params is None else CollisionModel.for_cell(self.cell, p)
        why = path_collision(model, samples)
        if why is not None:
            raise ControllerError(f"{refused}: {why}")
        if not t1:
            return Planned(blocks, end, start)
        limit = self.p.manual_tcp_velocity
        gains = motion_gains(p, samples)  # the same path at any speed: the same gains
        factor = 1.0
        for _ in range(T1_PLAN_TRIES):
            peak = float(speed_bound(gains, samples.velocity).max(initial=0.0))
            if peak <= limit:
                return Planned(blocks, end, start, gains)
            factor *= T1_PLAN_SLACK * limit / peak
            blocks, end = compile_program(scaled(program, factor), start, p)
            samples = sample_blocks(blocks, end, start, p, DT)
        raise ControllerError(f"{refused}: in T1 its points would still move at {peak * 1e3:.0f} "
                              f"mm/s at {factor * 100:.1f} % of its speed, over the "
                              f"{limit * 1e3:.0f} mm/s of T1")

    def cmd_mode(self, mode: str, by: str) -> dict[str, Any]:
        """Switch the operating mode (at rest, nothing running)."""
        if mode not in MODES:
            raise ControllerError(f"mode = {mode!r} must be one of {', '.join(MODES)}")
        if self.motion is not None or self._busy():
            busy = self.motion.label if self.motion else "a jog"
            raise ControllerError(f"mode refused: {busy} is running (stop it first)")
        if mode != self.mode:
            self.mode = mode
            self._speed_gains = None
            self.emit("mode", mode=mode, by=by)
        return {"mode": self.mode}

    def planning_start(self) -> np.ndarray:
        """The joints a program is planned from: the commanded position, at rest.

        Raises:
            ControllerError: while the robot moves.
        """
        if self._busy():
            raise ControllerError("move refused: the robot is moving (stop it first)")
        return self.cmd.copy()

    def cmd_execute(self, compiled: Planned, kind: str, label: str,
                    owner: str, **meta: Any) -> Motion:
        """Start a compiled program (see :meth:`compile`)."""
        self._require_motion_ok(kind)
        if self.motion is not None or self._busy():
            busy = self.motion.label if self.motion else "a jog"
            raise ControllerError(f"{kind} refused: {busy} is still running (stop it first)")
        if self.mode == "t1" and compiled.gains is None:
            raise ControllerError(f"{kind} refused: it was planned for AUTO and the cell is in "
                                  "T1 now: try again")
        blocks, end, start = compiled.blocks, compiled.end, compiled.start
        self._speed_gains = compiled.gains
        self._sync_interp(self.cmd)
        self.interp.load_compiled(blocks, end, start)
        self._windows.start(blocks)
        motion = self._new_motion(kind, label, owner, **meta)
        self._set_state(CellState.MOVING)
        return motion

    def cmd_pause(self) -> dict[str, Any]:
        if self.motion is None:
            raise ControllerError("pause refused: nothing is running")
        self.interp.pause()
        return {"paused": True}

    def cmd_resume(self) -> dict[str, Any]:
        if self.state != CellState.MOVING:
            self._require_motion_ok("resume")
        self.interp.resume()
        return {"paused": False}

    def cmd_abort(self) -> dict[str, Any]:
        if self.motion is None:
            raise ControllerError("abort refused: nothing is running")
        self._controlled_stop()
        self.motion.outcome = "aborting"
        return {"aborting": True}

    def cmd_inject(self, axis: int, injection: codecs.Injection, value: float = 0.0
                   ) -> dict[str, Any]:
        self._control(None, axes=[axis], injection=injection, value=value)
        return {"axis": AXIS_NAMES[axis], "fault": injection.name.lower()}

    def cmd_record(self, on: bool) -> dict[str, Any]:
        if on:
            self.trace = TraceRecorder(self.p)
            self._trace_measured()
        elif self.trace is not None:
            self.last_trace, self.trace = self.trace, None
        return {"recording": self.trace is not None}

    def _loop_stats(self) -> dict[str, Any]:
        """Wake-up lateness of the real-time loop [us] over the last wake-ups, and counters.

        The percentiles are taken once per :data:`LOOP_STATS_PERIOD_S` (a sort of 5,000
        values, about 0.5 ms, is too much for every 20 ms snapshot of the loop thread).
        """
        now = time.monotonic()
        if now - self._loop_stats_at >= LOOP_STATS_PERIOD_S:
            self._loop_stats_at = now
            late = np.array(self._wake_lateness[-5000:]) * 1e6
            rounded: list[float | None] = [None, None, None]
            if late.size:
                p50, p99 = np.percentile(late, [50, 99])
                rounded = [round(float(v), JITTER_DECIMALS) for v in (p50, p99, late.max())]
            self._jitter = {"jitter_p50_us": rounded[0], "jitter_p99_us": rounded[1],
                            "jitter_max_us": rounded[2], "wakeups": int(late.size)}
        return {"samples": self.sample, "frames": self.frames, **self._jitter}

    # -- state snapshot ---------------------------------------------------------------------
    def state_payload(self) -> dict[str, Any]:
        """The state publication (display units), computed in the loop thread."""
        x_act = x_to_display(self.x_act)
        pose = tcp_pose(self.x_act, self.p)
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_matrix(pose[:3, :3]).as_euler("XYZ", degrees=True)
        drives = []
        measured = _rounded(np.array([  # (7, 4), rounded at once
            (a.position * scale, a.velocity * scale, a.current, a.following_error * scale)
            if (a := lk.actual) else (0.0, 0.0, 0.0, 0.0)
            for lk, scale in zip(self.link.links, DISPLAY_SCALE, strict=True)]))
        for lk, row in zip(self.link.links, measured, strict=True):
            a = lk.actual
            pos, vel, cur, fe = row if a else (None, None, None, None)
            drives.append({
                "axis": lk.axis,
                "alive": bool(lk.alive),
                "state": a.state.label if a else "no actual",
                "statusword": a.statusword if a else 0,
                "fault": None if a is None or a.fault == codecs.FaultCode.NONE else a.fault.text,
                "fault_code": int(a.fault) if a else 0,
                "position": pos,
                "velocity": vel,
                "current": cur,
                "following_error": fe,
                "underruns": a.underruns if a else 0,
                "late": a.late if a else 0,
            })
        program = dict(self.program_info)
        if self.motion is not None:
            program["kind"] = program.get("kind") if program.get("kind") != "idle" \
                else self.motion.kind
            program["motion_id"] = self.motion.motion_id
            program["label"] = self.motion.label
        if self.interp.busy:
            progress = self.interp.progress
            program.update({"segment": progress.segment, "fraction": progress.fraction,
                            "remaining_s": progress.remaining_time})
        program["paused"] = self.interp.status == InterpStatus.PAUSED
        if self.motion is not None and self.motion.kind == "recipe":
            path, chamber, k = self._recipe_item(self.motion)
            steps = len(self.motion.meta.get("items") or []) or 1
            fraction = float(program.get("fraction", 0.0))
            program.update({"recipe": self.motion.meta.get("recipe"), "step": k,
                            "steps": steps, "step_path": path, "chamber": chamber,
                            "progress": min(1.0, (k + fraction) / steps),
                            "run": self.motion.meta.get("run"),
                            "chamber_times": dict(self.motion.meta.get("chamber_times", {}))})
        program["spray"] = self.outputs.get("spray") == "on"
        program["outputs"] = dict(self.outputs)
        return {
            "schema": "agebot.state/1",
            "t": round(self.now, STATE_DECIMALS),
            "robot_id": self.robot_id,
            "mode": self.mode,
            "state": self.state.value,
            "units": {"length": "mm", "angle": "deg", "time": "s", "current": "A"},
            "joints": _rounded(joints_to_display(self.act)),
            "joints_cmd": _rounded(joints_to_display(self.cmd)),
            "joint_velocities": _rounded(joints_to_display(self.act_vel)),
            "X": _rounded(x_act),
            "X_cmd": _rounded(x_to_display(self.x_cmd)),
            "tcp": {"position": _rounded(pose[:3, 3] * 1000), "rotation_xyz": _rounded(rot)},
            "elbow": self.elbow,
            "override": self.override * 100.0,
            "estop": self.state == CellState.ESTOP,
            "enabled": self.state in (CellState.STANDBY, CellState.MOVING, CellState.STOPPING),
            "program": program,
            "jog_message": self.jog.message,
            "jog_pair_mm": (None if self.jog.pair is None else
                            [_rounded(np.asarray(pt) * 1e3) for pt in self.jog.pair]),
            "drives": drives,
            "alarms": [a.as_dict() for a in self.alarms],
            "deadline_misses": self.deadline_misses,
            "virtual_time": self.virtual_time,
            "loop": self._loop_stats(),
            **self.io.line.snapshot(),
        }

