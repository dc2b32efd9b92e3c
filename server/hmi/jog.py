"""Jog panel: hold-to-run buttons per coordinate in ACS, MCS or PCS, readouts, target gizmo.

Hold-to-run with viser's ``on_hold``: while a button is held, the browser sends a hold message
every 100 ms (:data:`HOLD_HZ`). The HMI renews the
jog through the API every :data:`RENEW_S` (the cell stops a jog that is not renewed within
200 ms) for as long as hold messages keep coming, and stops it

- at once when the button is released (its click message),
- at once when the browser tab closes (the websocket closes, :meth:`JogWorker.close`),
- :data:`HOLD_TIMEOUT_S` after the last hold message (a frozen tab, a lost pointer, a network
  that stalls without closing).

Renewing on the server side keeps the 20 Hz renewal independent of the browser's timers,
which a slow renderer (software WebGL) can delay by a few hundred ms. The callbacks are
``async`` so that viser runs them in message order on its event loop; they only queue
commands, which one worker thread per browser sends to the cell in that order.

With the environment variable ``AGEBOT_HMI_TIMING_LOG`` set to a file path, the HMI appends
one JSON line per step of a release's way to the cell (:class:`TimingLog`): the benchmark
``hmi_rate`` reads it to split the stop latency into its browser and HMI parts.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import threading
import time
from collections import deque
from typing import IO, Any

import numpy as np
import viser

from agebot_core.errors import AgebotError
from agebot_core.frames import x_from_mcs
from agebot_core.kinematics import inverse_kinematics, x_from_tcp_pose
from agebot_core.params import AXIS_NAMES, X_NAMES
from agebot_core.units import joint_unit, joints_from_display, x_from_display, x_to_display, x_unit
from server.hmi.robot_model import robot_pose, rotation_from_wxyz, wxyz
from server.hmi.scene import RobotView, state_arrays
from server.hmi.session import Refused, reason
from server.hmi.ui import Ctx, Panel, choice, esc, number, sync_options

log = logging.getLogger(__name__)

HOLD_HZ = 10.0
"""Rate of the browser's hold messages [Hz], five per default hold timeout.

The messages only tell the HMI that the button is still held (the HMI renews the jog itself,
every :data:`RENEW_S`), and they cost release time: the page sends every GUI message through
one 50 ms throttle, which only its timer opens again, so a release right after a hold message
waits for that timer. On a page busy drawing a moving robot in software the timers run late;
the fewer the hold messages, the more often a release finds the throttle open and goes out at
once."""
HOLD_TIMEOUT_S = 0.5
"""A held jog with no hold message for this long is stopped by the HMI [s]. Release and tab
close stop at once; this only covers a browser that stalls. The environment variable
``AGEBOT_HMI_HOLD_TIMEOUT_S`` overrides it: a software-rendered browser on an overloaded
machine can delay its hold timer by more than a second (the browser tests raise it)."""
RENEW_S = 0.05
"""The HMI renews a held jog this often [s] (the cell's renewal deadline is 200 ms)."""
STEP_SIZES = ("0.1", "0.5", "1", "5", "10", "50")
"""Incremental jog steps [mm or deg]."""
FRAMES = ("ACS", "MCS", "PCS")
MODE_LIMITS = {"t1": "T1: every point of the robot at or under 250 mm/s",
               "auto": "AUTO: jogging needs T1 (Mode: T1 in the status bar)"}
"""The line under the jog buttons, per operating mode."""


class TimingLog:
    """Monotonic time stamps of the jog's release path, as JSON lines in a file.

    Each line is ``{"event": ..., "t": time.monotonic(), "client": viser client id}``
    with ``event``

    - ``release``: the release (click) message of a held button reached its callback,
    - ``stop_call``: the worker sends the ``jog`` stop request (``why``: ``released``,
      ``closed``, ``hold timeout`` or ``step``),
    - ``stop_reply``: the cell answered it (the controller has taken the stop: its next frame
      begins the ramp).

    :data:`time.monotonic` is ``CLOCK_MONOTONIC``, the same clock in every process of the
    machine, so a benchmark compares these times with its own. Off (no file) unless
    ``AGEBOT_HMI_TIMING_LOG`` names a file.
    """

    def __init__(self, path: str | None) -> None:
        self._lock = threading.Lock()
        self._file: IO[str] | None = None
        if path:
            try:
                self._file = open(path, "a", encoding="utf-8", buffering=1)  # noqa: SIM115
            except OSError as exc:
                log.warning("AGEBOT_HMI_TIMING_LOG = %r cannot be opened: %s", path, exc)

    def record(self, event: str, client: int, **fields: str) -> None:
        """Append ``event`` with the current monotonic time and ``fields`` (nothing when
        off)."""
        if self._file is None:
            return
        line = json.dumps({"event": event, "t": time.monotonic(), "client": client, **fields})
        with self._lock:
            self._file.write(line + "\n")


TIMING = TimingLog(os.environ.get("AGEBOT_HMI_TIMING_LOG"))
"""The HMI process' release timing log (see :class:`TimingLog`)."""


class JogWorker:
    """Sends one browser's jog commands in order and renews a held jog; stops it when held
    messages stop.

    Args:
        ctx: the browser's panel context.
    """

    def __init__(self, ctx: Ctx) -> None:
        self.ctx = ctx
        self._queue: deque[tuple[str, tuple[Any, ...]]] = deque()
        self._cv = threading.Condition()
        self._last_hold = 0.0
        self._held: tuple[Any, ...] | None = None
        self._last_renew = 0.0
        self.active = False
        """True while a continuous jog runs (renewed and not stopped)."""
        self._closed = False
        self._last_refusal = 0.0
        self._last_refusal_text = ""
        self.hold_timeout = _hold_timeout()
        """Stop a held jog after this long without a hold message [s]."""
        self.released_at = 0.0
        """Monotonic time of the last release (click) processed [s]."""
        self._refused_press = False
        self.sent: list[tuple[float, str]] = []
        """(monotonic time, command) of the last commands sent, for diagnostics."""
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"hmi-jog-{ctx.session.client_id}")
        self._thread.start()

    @property
    def last_hold(self) -> float:
        """Monotonic time of the last hold message [s]."""
        return self._last_hold

    def hold(self, axis: str, velocity: float, frame: str, pcs: str | None) -> None:
        """A hold message arrived: start the jog, or keep it alive."""
        with self._cv:
            now = time.monotonic()
            if now - self._last_hold > self.hold_timeout:
                self._refused_press = False  # a new press after a pause
            self._last_hold = now
            self._queue.append(("hold", (axis, velocity, frame, pcs)))
            self._cv.notify()

    def release(self) -> None:
        """The button was released: stop now."""
        with self._cv:
            self._queue.append(("stop", ()))
            self._cv.notify()

    def step(self, axis: str, step: float, frame: str, pcs: str | None) -> None:
        """Incremental jog by ``step`` [mm or deg]."""
        with self._cv:
            self._queue.append(("step", (axis, step, frame, pcs)))
            self._cv.notify()

    def close(self) -> None:
        """The browser went away: stop a running jog at once and end the worker."""
        with self._cv:
            self._closed = True
            self._queue.clear()
            self._cv.notify()
        self._thread.join(timeout=2.0)

    def _next(self, timeout: float) -> tuple[str, tuple[Any, ...]] | None:
        with self._cv:
            if not self._queue and not self._closed and timeout > 0:
                self._cv.wait(timeout=timeout)
            if self._closed:
                return ("close", ())
            if not self._queue:
                return None
            cmd = self._queue.popleft()
            # hold messages queued behind each other collapse into the last; a stop wins
            while cmd[0] == "hold" and self._queue and self._queue[0][0] in ("hold", "stop"):
                cmd = self._queue.popleft()
            return cmd

    def refuse(self, exc: Exception) -> None:
        """Show why a jog input was refused (at most once a second for the same text)."""
        self._refused(exc)

    def _refused(self, exc: Exception) -> None:
        text = reason(exc)
        self._log(f"refused: {text[:120]}")
        now = time.monotonic()
        # hold messages come at 20 Hz: the same refusal once a second, another one at once
        if now - self._last_refusal > 1.0 or text != self._last_refusal_text:
            self._last_refusal = now
            self._last_refusal_text = text
            title = "Refused" if isinstance(exc, Refused) else "jog failed"
            self.ctx.notify(title, text)

    def _log(self, what: str) -> None:
        self.sent.append((time.monotonic(), what))
        del self.sent[:-100]

    def _send_stop(self, why: str) -> None:
        self._held = None
        was_active, self.active = self.active, False
        client = self.ctx.session.control
        if not was_active or client is None:
            return
        client_id = self.ctx.session.client_id
        try:
            TIMING.record("stop_call", client_id, why=why)
            client.jog_stop()
            TIMING.record("stop_reply", client_id)
            self._log(f"stop:{why}")
        except Exception as exc:
            log.warning("jog stop failed: %s", exc)

    def _renew(self, args: tuple[Any, ...]) -> None:
        try:
            client = self.ctx.session.require("jog", "operator", lease=True)
            client.jog_renew(*args)
        except Exception as exc:
            self._held = None
            self.active = False
            # one refusal per press: the rest of this press' hold messages are ignored
            self._refused_press = True
            self._refused(exc)
            return
        self._held = args
        self.active = True
        self._last_renew = time.monotonic()
        self._log("renew")

    def _run(self) -> None:
        while True:
            wait = RENEW_S - (time.monotonic() - self._last_renew) if self.active else 0.2
            cmd = self._next(max(0.0, wait))
            now = time.monotonic()
            if cmd is not None:
                kind, args = cmd
                if kind == "close":
                    self._send_stop("closed")
                    return
                if kind == "stop":
                    self._send_stop("released")
                    self.released_at = now
                    self._refused_press = False
                elif kind == "hold":
                    if not self._refused_press and now - self._last_hold <= self.hold_timeout and (
                            not self.active or args != self._held):
                        self._renew(args)
                else:
                    self._send_stop("step")
                    try:
                        client = self.ctx.session.require("jog", "operator", lease=True)
                        client.jog_step(args[0], args[1], args[2], args[3], wait=False)
                        self._log("step")
                    except Exception as exc:
                        self._refused(exc)
            if self.active and self._held is not None:
                if now - self._last_hold > self.hold_timeout:
                    self._send_stop("hold timeout")
                elif now - self._last_renew >= RENEW_S:
                    self._renew(self._held)


def _hold_timeout() -> float:
    raw = os.environ.get("AGEBOT_HMI_HOLD_TIMEOUT_S")
    if raw is None:
        return HOLD_TIMEOUT_S
    try:
        value = float(raw)
    except ValueError:
        log.warning("AGEBOT_HMI_HOLD_TIMEOUT_S = %r is not a number; using %s s", raw,
                    HOLD_TIMEOUT_S)
        return HOLD_TIMEOUT_S
    return min(max(value, 0.1), 5.0)


def readout_html(state: dict[str, Any] | None, frame: str, pcs: str | None, ctx: Ctx) -> str:
    """Table of the 7 joints (ACS) and of X in the chosen frame, with units."""
    if state is None:
        return '<div class="ag-readout">no position: no connection to the controller</div>'
    joints = list(state.get("joints") or [float("nan")] * 7)
    x_mcs = list(state.get("X") or [float("nan")] * 7)
    x_shown = x_mcs
    label = "MCS"
    if frame == "PCS" and pcs:
        try:
            x_si = x_from_mcs(x_from_display(x_mcs), ctx.app.cell.frame(pcs))
            x_shown = list(x_to_display(x_si))
            label = f"PCS {pcs}"
        except (AgebotError, ValueError):
            label = "MCS"
    rows = []
    for i in range(7):
        rows.append(
            f'<tr><td>{AXIS_NAMES[i]}</td><td class="ag-num" data-axis="{AXIS_NAMES[i]}">'
            f'{_num(joints, i)}</td><td>{joint_unit(i)}</td>'
            f'<td>{X_NAMES[i]}</td><td class="ag-num" data-x="{X_NAMES[i]}">{_num(x_shown, i)}'
            f'</td><td>{x_unit(i)}</td></tr>')
    tcp = (state.get("tcp") or {}).get("position")
    tcp_text = ("TCP (MCS): " + ", ".join(f"{v:.1f}" for v in tcp) + " mm") if tcp else ""
    return (f'<table class="ag-readout"><tr><th colspan="3">ACS</th><th colspan="3">'
            f'{esc(label)}</th></tr>{"".join(rows)}</table><div class="ag-small">'
            f'{esc(tcp_text)}</div>')


def _num(values: list[Any], i: int) -> str:
    try:
        return f"{float(values[i]):.1f}"
    except (TypeError, ValueError, IndexError):
        return "-"


class TargetGizmo:
    """Per-browser transform gizmo dragging a target X, with a translucent ghost robot."""

    def __init__(self, ctx: Ctx, panel: JogPanel) -> None:
        self.ctx = ctx
        self.panel = panel
        self.scene = ctx.client.scene
        self.control: viser.TransformControlsHandle | None = None
        self.ghost: RobotView | None = None
        self.dragging = False
        self.target_x: np.ndarray | None = None
        self.message = ""
        self._last_snap = 0.0

    def ensure_ghost(self) -> RobotView:
        """The ghost robot (built on first use)."""
        if self.ghost is None:
            self.ghost = RobotView(self.scene, self.ctx.app.params, prefix="/ghost",
                                   opacity=0.3, tint=(90, 200, 130))
            self.ghost.set_visible(False)
        return self.ghost

    def set_mode(self, mode: str) -> None:
        """``off``, ``PTP`` or ``LIN``: show the gizmo (or not)."""
        if mode == "off":
            if self.control is not None:
                self.control.visible = False
            if self.ghost is not None:
                self.ghost.set_visible(False)
            return
        if self.control is None:
            self.control = self.scene.add_transform_controls(
                "/target", scale=0.35, line_width=3.0, depth_test=False)
            self.control.on_update(self._on_update)
        self.control.visible = True
        self._snap(force=True)

    def _snap(self, force: bool = False) -> None:
        """Put the gizmo on the robot's current wrist pose (when it is not being dragged)."""
        if self.control is None or self.dragging:
            return
        _, state = self.ctx.link.latest()
        if state is None:
            return
        try:
            theta, x = state_arrays(state)
            pose = robot_pose(theta, self.ctx.app.params, x)
        except (KeyError, TypeError, ValueError):
            return
        if not force and np.linalg.norm(self.control.position - pose.platform[:3, 3]) < 1e-3:
            return
        self.control.position = pose.platform[:3, 3]
        self.control.wxyz = wxyz(pose.platform[:3, :3])

    def _target_from_gizmo(self) -> np.ndarray | None:
        assert self.control is not None
        _, state = self.ctx.link.latest()
        if state is None:
            return None
        _, x = state_arrays(state)
        phi = float(x[3]) if x is not None else float(np.deg2rad(sum(state["joints"][1:4])))
        pose = np.eye(4)
        pose[:3, :3] = rotation_from_wxyz(self.control.wxyz)
        pose[:3, 3] = self.control.position
        p0 = self.ctx.app.params.with_tool((0.0,) * 6)
        return x_from_tcp_pose(pose, phi, p0)

    def preview(self) -> None:
        """Solve the IK of the dragged target and pose the ghost there."""
        target = self._target_from_gizmo()
        if target is None:
            return
        self.target_x = target
        _, state = self.ctx.link.latest()
        elbow = int((state or {}).get("elbow") or 1)
        ghost = self.ensure_ghost()
        try:
            theta = inverse_kinematics(target, self.ctx.app.params, elbow=elbow)
        except AgebotError as exc:
            self.message = f"target unreachable: {exc}"
            ghost.set_visible(False)
            return
        self.message = "target: " + ", ".join(
            f"{n} {v:.1f}" for n, v in zip(X_NAMES, x_to_display(target), strict=True))
        ghost.update(robot_pose(theta, self.ctx.app.params, target))
        ghost.set_visible(True)

    async def _on_update(self, event: viser.TransformControlsEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self.dragging = True
        self.ctx.app.run_in_thread(self.preview)
        if phase == "end":
            self.dragging = False
            self.ctx.app.run_in_thread(self.execute)

    def execute(self) -> None:
        """Move to the dragged target (PTP or LIN, as chosen) on release."""
        target = self.target_x
        try:
            mode = choice(self.panel.gizmo_mode)
            speed = number(self.panel.speed)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        if target is None or mode == "off":
            return
        values = [float(v) for v in x_to_display(target)]
        if mode == "PTP":
            self.ctx.act("move PTP to the target", "operator",
                         lambda c: c.move_ptp(values, frame="MCS", speed=speed / 100.0,
                                              wait=False), lease=True)
        else:
            mm_s = min(250.0, 10.0 * speed)
            self.ctx.act("move LIN to the target", "operator",
                         lambda c: c.move_lin(values, frame="MCS", speed=mm_s, wait=False),
                         lease=True)

    def update(self, state: dict[str, Any] | None) -> None:
        """Follow the robot while idle; show the commanded pose as ghost while jogging."""
        now = time.monotonic()
        gizmo_on = self.control is not None and self.control.visible
        if gizmo_on and not self.dragging and now - self._last_snap > 0.5:
            self._last_snap = now
            moving = state is not None and state.get("state") == "moving"
            if not moving:
                self._snap()
                if self.ghost is not None:
                    self.ghost.set_visible(False)
        if state is None or gizmo_on:
            return
        program = state.get("program") or {}
        jogging_cart = program.get("kind") == "jog" and self.panel.frame.value != "ACS"
        if jogging_cart and state.get("joints_cmd"):
            try:
                theta = np.asarray(state["joints_cmd"], dtype=float)
                pose = robot_pose(joints_from_display(theta), self.ctx.app.params,
                                  x_from_display(state["X_cmd"]) if state.get("X_cmd")
                                  else None)
            except (AgebotError, ValueError, KeyError, TypeError):
                return
            ghost = self.ensure_ghost()
            ghost.update(pose)
            ghost.set_visible(True)
        elif self.ghost is not None:
            self.ghost.set_visible(False)


def halt_html(state: dict[str, Any] | None) -> str:
    """Why the last jog stopped early (a range end, the workspace, the cell's walls), if it
    did."""
    message = (state or {}).get("jog_message")
    if not message:
        return '<div class="ag-jog-halt" data-halted="false"></div>'
    return f'<div class="ag-jog-halt" data-halted="true">{esc(str(message))}</div>'


class JogPanel(Panel):
    """Frame selector, continuous/incremental jog buttons, speed, readout, target gizmo."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.worker = JogWorker(ctx)
        pcs_names = tuple(ctx.app.cell.frames) or ("washing",)
        self.frame = gui.add_dropdown("Frame", FRAMES, initial_value="ACS",
                                      hint="ACS: joints; MCS: machine frame; PCS: a chamber's "
                                      "work-object frame")
        self.pcs = gui.add_dropdown("PCS", pcs_names, initial_value=pcs_names[0], visible=False)
        self.mode = gui.add_dropdown("Mode", ("continuous", "incremental"),
                                     initial_value="continuous")
        self.step_size = gui.add_dropdown("Step [mm|deg]", STEP_SIZES, initial_value="1",
                                          visible=False)
        self.speed = gui.add_slider("Jog speed [%]", 1, 100, 1, 20,
                                    hint="Fraction of each axis' jog velocity")
        self.limit = gui.add_html(f'<div class="ag-limit">{MODE_LIMITS["auto"]}</div>')
        self.halt = gui.add_html(halt_html(None))
        self.readout = gui.add_html(readout_html(None, "ACS", None, ctx))
        self.buttons: list[tuple[viser.GuiButtonHandle, viser.GuiButtonHandle]] = []
        for i in range(7):
            minus = gui.add_button(f"{AXIS_NAMES[i]} -", color="gray")
            plus = gui.add_button(f"{AXIS_NAMES[i]} +", color="blue")
            for handle, sign in ((minus, -1.0), (plus, 1.0)):
                self._bind(handle, i, sign)
            self.buttons.append((minus, plus))
        with gui.add_folder("Target gizmo", expand_by_default=False):
            self.gizmo_mode = gui.add_dropdown(
                "On release", ("off", "PTP", "LIN"), initial_value="off",
                hint="Drag the gizmo in 3D: a ghost shows the IK solution; releasing moves "
                "the robot there (PTP or LIN)")
            self.gizmo_text = gui.add_markdown("")
        self.gizmo = TargetGizmo(ctx, self)
        self.frame.on_update(self._frame_changed)
        self.mode.on_update(self._mode_changed)
        self.gizmo_mode.on_update(self._gizmo_changed)

    def _bind(self, handle: viser.GuiButtonHandle, index: int, sign: float) -> None:
        session = self.ctx.session

        async def on_hold(event: viser.GuiEvent) -> None:
            if event.client_id != session.client_id:
                return
            try:
                if choice(self.mode) != "continuous":
                    return
                axis, frame, pcs = self._axis(index)
                velocity = sign * number(self.speed) / 100.0
            except Refused as exc:
                self.worker.refuse(exc)
                return
            self.worker.hold(axis, velocity, frame, pcs)

        async def on_click(event: viser.GuiEvent) -> None:
            if event.client_id != session.client_id:
                return
            if self.mode.value == "continuous":
                TIMING.record("release", session.client_id)
                self.worker.release()
                return
            try:
                choice(self.mode)
                axis, frame, pcs = self._axis(index)
                step = sign * float(choice(self.step_size))
            except Refused as exc:
                self.worker.refuse(exc)
                return
            self.worker.step(axis, step, frame, pcs)

        handle.on_hold(on_hold, callback_hz=HOLD_HZ)
        handle.on_click(on_click)

    def _axis(self, index: int) -> tuple[str, str, str | None]:
        """Axis name, frame and PCS of button ``index``.

        Raises:
            Refused: when the frame or the PCS is not one of its options.
        """
        frame = choice(self.frame)
        names = AXIS_NAMES if frame == "ACS" else X_NAMES
        return names[index], frame, (choice(self.pcs) if frame == "PCS" else None)

    def _frame_changed(self, _: viser.GuiEvent) -> None:
        frame = self.frame.value
        self.worker.release()
        names = AXIS_NAMES if frame == "ACS" else X_NAMES
        for (minus, plus), name in zip(self.buttons, names, strict=True):
            minus.label = f"{name} -"
            plus.label = f"{name} +"
        self.pcs.visible = frame == "PCS"

    def _mode_changed(self, _: viser.GuiEvent) -> None:
        self.worker.release()
        self.step_size.visible = self.mode.value == "incremental"

    def _gizmo_changed(self, _: viser.GuiEvent) -> None:
        self.ctx.app.run_in_thread(lambda: self.gizmo.set_mode(self.gizmo_mode.value))

    def refresh_role(self) -> None:
        allowed = self.ctx.session.can("operator", lease=True)
        for minus, plus in self.buttons:
            self.ctx.set(minus, "disabled", not allowed)
            self.ctx.set(plus, "disabled", not allowed)

    def update(self, state: dict[str, Any] | None) -> None:
        self.refresh_role()
        sync_options(self.pcs, tuple(self.ctx.app.cell.frames))
        pcs = self.pcs.value if self.frame.value == "PCS" else None
        self.ctx.set(self.readout, "content", readout_html(state, self.frame.value, pcs,
                                                           self.ctx))
        self.ctx.set(self.halt, "content", halt_html(state))
        self.gizmo.update(state)
        self.ctx.set(self.gizmo_text, "content", esc(self.gizmo.message))
        if state is not None:
            mode = str(state.get("mode", "auto"))
            self.ctx.set(self.limit, "content", f'<div class="ag-limit" data-mode="{esc(mode)}">'
                         f'{esc(MODE_LIMITS.get(mode, mode))}</div>')

    def close(self) -> None:
        """Stop any jog of this browser now."""
        with contextlib.suppress(Exception):
            self.worker.close()

