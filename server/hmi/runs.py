"""Runs panel: the past recipe runs, one run's stored 2 kHz trace plotted, and its replay in 3D.

Picking a run fetches its trace through the API (``recipes/trace``: every k-th row, at most
:data:`REPLAY_POINTS`), plots positions, velocities, following errors and the TCP feed against
the programmed speed (the Plots panel's charts, decimated to its :data:`MAX_POINTS`), and a
time slider poses a translucent ghost robot, in this browser only, at the measured joints of
that moment. Play advances the slider in real time; the live robot keeps its real pose.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import viser

from agebot_core.errors import AgebotError
from agebot_core.params import AXIS_NAMES, X_NAMES, RobotParams
from agebot_core.units import joint_unit, joints_from_display, x_from_display, x_unit
from server.hmi.link import H_CMD, H_COLS, H_CUR, H_FERR, H_POS, H_T, H_TCP, H_VEL
from server.hmi.plots import COLORS, MAX_POINTS, chart_data, chart_series, decimate
from server.hmi.robot_model import RobotPose, robot_pose
from server.hmi.scene import RobotView
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, fmt, long_calls, number, sync_options

log = logging.getLogger(__name__)

NO_RUN = "(no run with a trace)"
REPLAY_POINTS = 2000
"""Rows of a run's trace fetched for the charts and the replay (the cell sends every k-th)."""
RATE_WINDOW_S = 0.05
"""Half width of the window over which measured velocities and the feed are taken [s]: the
measured values of a trace change once per actual (every 16 ms, at times 32 ms, on this
machine's real-time cell), and a difference over less than a few actuals shows that staircase
as spikes (+-60 % over 40 ms at 250 mm/s, +-10 % over 100 ms)."""
PLAY_PERIOD_S = 0.1
"""The slider advances this often while playing [s]."""
GHOST_TINT = (200, 60, 170)
"""Colour of the replay ghost: magenta, apart from the jog ghost (green), the chambers and the
paths."""
KINDS = (("position", "Position: actual vs commanded"),
         ("velocity", "Velocity: actual vs commanded"),
         ("ferr", "Following error"),
         ("feed", "TCP feed vs programmed speed"))


@dataclass(frozen=True)
class RunTrace:
    """A run's trace as the panel uses it (display units: mm, deg, s).

    ``rows`` has the layout of the live plot history (:mod:`server.hmi.link`), so the Plots
    panel's :func:`chart_data` draws it; what that layout lacks is beside it.
    """

    run: dict[str, Any]
    """The run's record (``recipes/runs``), with its ``version``."""
    rows: np.ndarray
    """(n, H_COLS): time from the run's first row [s], measured and commanded joints, measured
    velocities (from the positions), following errors, the measured TCP position (NaN when
    the trace has none)."""
    x_act: np.ndarray | None
    """(n, 7) measured X [mm, deg], None when the trace lacks it."""
    feed: np.ndarray
    """(n, 3): TCP feed measured and commanded [mm/s] (NaN without TCP columns), programmed
    speed [mm/s] (NaN outside a CP move, and for a trace that does not record it)."""
    samples: int
    """Rows of the stored trace (2 kHz)."""
    every: int
    """The cell sent every ``every``-th of them."""

    @property
    def duration(self) -> float:
        """From the first to the last row [s]."""
        return float(self.rows[-1, H_T]) if len(self.rows) else 0.0


def rate(t: np.ndarray, y: np.ndarray, half_window: float = RATE_WINDOW_S) -> np.ndarray:
    """d``y``/d``t`` of each row over the rows within ``half_window`` [s] of it (at least its
    neighbours), shape of ``y``; 0 for a single row."""
    n = len(t)
    if n < 2:
        return np.zeros_like(y, dtype=float)
    idx = np.arange(n)
    lo = np.minimum(np.searchsorted(t, t - half_window, side="left"), np.maximum(idx - 1, 0))
    hi = np.maximum(np.searchsorted(t, t + half_window, side="right") - 1,
                    np.minimum(idx + 1, n - 1))
    dt = t[hi] - t[lo]
    dy = y[hi] - y[lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = dy / (dt[:, None] if y.ndim == 2 else dt)
    return np.nan_to_num(np.where((dt > 0)[:, None] if y.ndim == 2 else dt > 0, out, 0.0))


def _column(table: np.ndarray, index: Mapping[str, int], names: Sequence[str]
            ) -> np.ndarray | None:
    if not all(n in index for n in names):
        return None
    return table[:, [index[n] for n in names]]


def run_trace(reply: Mapping[str, Any]) -> RunTrace:
    """The :class:`RunTrace` of a ``recipes/trace`` reply (columns by name: older traces lack
    the programmed speed and the TCP columns, and are drawn without them).

    Raises:
        ValueError: the reply has no rows, or lacks the time or the joints.
    """
    columns = [str(c) for c in reply.get("columns") or []]
    index = {name: k for k, name in enumerate(columns)}
    raw = reply.get("rows") or []
    if not raw:
        raise ValueError("the trace has no rows")
    table = np.array([[np.nan if v is None else float(v) for v in row] for row in raw])
    if table.ndim != 2 or table.shape[1] != len(columns):
        raise ValueError(f"the trace's rows do not match its {len(columns)} columns")
    t = _column(table, index, ["t_s"])
    act = _column(table, index, [f"{a}_act_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)])
    cmd = _column(table, index, [f"{a}_cmd_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)])
    if t is None or act is None or cmd is None:
        raise ValueError("the trace lacks t_s or the joints (columns: "
                         f"{', '.join(columns[:8])}...)")
    time_s = t[:, 0] - t[0, 0]
    n = len(table)
    rows = np.full((n, H_COLS), np.nan)
    rows[:, H_T] = time_s
    rows[:, H_POS] = act
    rows[:, H_CMD] = cmd
    rows[:, H_VEL] = rate(time_s, act)
    ferr = _column(table, index, [f"{a}_ferr_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)])
    rows[:, H_FERR] = 0.0 if ferr is None else ferr
    rows[:, H_CUR] = 0.0  # a trace records no currents
    feed = np.full((n, 3), np.nan)
    tcp_act = _column(table, index, [f"tcp_{c}_act_mm" for c in "xyz"])
    tcp_cmd = _column(table, index, [f"tcp_{c}_cmd_mm" for c in "xyz"])
    if tcp_act is not None:
        rows[:, H_TCP] = tcp_act
        feed[:, 0] = np.linalg.norm(rate(time_s, tcp_act), axis=1)
    if tcp_cmd is not None:
        feed[:, 1] = np.linalg.norm(rate(time_s, tcp_cmd, 0.0), axis=1)
    prog = _column(table, index, ["prog_speed_mm_s"])
    if prog is not None:
        feed[:, 2] = prog[:, 0]
    x_act = _column(table, index, [f"{x}_act_{x_unit(i)}" for i, x in enumerate(X_NAMES)])
    run = dict(reply.get("run") or {})
    return RunTrace(run=run, rows=rows, x_act=x_act, feed=feed,
                    samples=int(reply.get("samples") or n), every=int(reply.get("every") or 1))


def trace_charts(trace: RunTrace, axes: list[int], limit: int = MAX_POINTS
                 ) -> dict[str, tuple[np.ndarray, ...]]:
    """uPlot data of every chart (:data:`KINDS`), decimated to ``limit`` samples; time from
    the run's start [s]."""
    both = decimate(np.column_stack([trace.rows, trace.feed]), limit)
    rows, feed = both[:, :H_COLS], both[:, H_COLS:]
    t = rows[:, H_T]
    out: dict[str, tuple[np.ndarray, ...]] = {}
    for kind, _ in KINDS:
        if kind == "feed":
            out[kind] = (t, *(np.nan_to_num(feed[:, k]) for k in range(3)))
        else:  # the live charts' series, on the run's own time axis
            out[kind] = (t, *chart_data(rows, axes, kind)[1:])
    return out


def feed_series() -> tuple[dict[str, Any], ...]:
    """uPlot series of the feed chart."""
    return ({"label": "t [s]"},
            {"label": "TCP feed measured [mm/s]", "stroke": COLORS[0], "width": 1.5},
            {"label": "TCP feed commanded [mm/s]", "stroke": COLORS[2], "width": 1.0,
             "dash": (5.0, 4.0)},
            {"label": "programmed speed [mm/s]", "stroke": "#e03131", "width": 1.0,
             "dash": (6.0, 4.0)})


def joints_at(trace: RunTrace, t: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Measured joints and X at time ``t`` [s] from the run's start (linear between rows,
    clamped to the run), display units (mm, deg)."""
    times = trace.rows[:, H_T]
    theta = np.array([np.interp(t, times, trace.rows[:, H_POS][:, i]) for i in range(7)])
    if trace.x_act is None:
        return theta, None
    x = np.array([np.interp(t, times, trace.x_act[:, i]) for i in range(7)])
    return theta, x


def replay_pose(trace: RunTrace, t: float, params: RobotParams) -> RobotPose:
    """The robot's pose at time ``t`` [s] of the run (measured joints; the measured X gives
    the wrist's angles when the trace has it, else the wrist's forward kinematics)."""
    theta, x = joints_at(trace, t)
    measured = x is not None and bool(np.any(x != 0.0))  # all zero: no actual yet
    x_si = x_from_display(x) if measured and x is not None else None
    return robot_pose(joints_from_display(theta), params, x_si)


def runs_table(runs: Sequence[Mapping[str, Any]], shown: int | None = None) -> str:
    """The run history, newest first: recipe, version, start, who, outcome, cycle time, and
    whether its trace is stored."""
    if not runs:
        return '<div class="ag-runs" data-count="0">no runs yet</div>'
    rows = []
    for run in runs[:30]:
        started = run.get("started_unix_s")
        when = time.strftime("%m-%d %H:%M:%S", time.localtime(float(started))) if started else "-"
        version = run.get("version")
        mark = ' class="ag-picked"' if run.get("id") == shown else ""
        rows.append(
            f'<tr data-run="{esc(run.get("id", ""))}"{mark}><td>{esc(run.get("id", ""))}</td>'
            f'<td>{esc(run.get("recipe_name", ""))}</td>'
            f'<td>{"-" if version is None else esc(version)}</td><td>{esc(when)}</td>'
            f'<td>{esc(run.get("who", ""))}</td><td>{esc(run.get("outcome", ""))}</td>'
            f'<td>{fmt(run.get("cycle_time_s"))} s</td>'
            f'<td>{"yes" if run.get("trace_path") else "-"}</td></tr>')
    return (f'<table class="ag-runs ag-run-list" data-count="{len(runs)}"><tr><th>#</th>'
            "<th>recipe</th><th>version</th><th>started</th><th>by</th><th>outcome</th>"
            f'<th>cycle</th><th>trace</th></tr>{"".join(rows)}</table>')


def run_label(run: Mapping[str, Any]) -> str:
    """The dropdown's text of a run: ``#12 hmi-short v3 (completed)``."""
    version = run.get("version")
    return (f"#{run.get('id')} {run.get('recipe_name', '')}"
            f"{'' if version is None else f' v{version}'} ({run.get('outcome', '')})")


def trace_html(trace: RunTrace | None, note: str = "") -> str:
    """What is shown of the picked run."""
    if trace is None:
        return f'<div class="ag-run-trace ag-small" data-run="">{esc(note or "pick a run")}</div>'
    run = trace.run
    return (f'<div class="ag-run-trace ag-small" data-run="{esc(run.get("id", ""))}" '
            f'data-rows="{len(trace.rows)}" data-samples="{trace.samples}" '
            f'data-duration="{trace.duration:.3f}">run {esc(run.get("id", ""))}: '
            f'{esc(run_label(run))}, {trace.duration:.1f} s, {trace.samples} samples at 2 kHz '
            f"(every {trace.every}th fetched)</div>")


def replay_html(t: float, theta: np.ndarray | None) -> str:
    """The ghost's time and joints (mm, deg)."""
    if theta is None:
        return '<div class="ag-replay" data-t="">no replay</div>'
    joints = " ".join(f'data-{a}="{v:.3f}"' for a, v in zip(AXIS_NAMES, theta, strict=True))
    text = ", ".join(f"{a} {v:.1f}" for a, v in zip(AXIS_NAMES, theta, strict=True))
    return f'<div class="ag-replay ag-small" data-t="{t:.3f}" {joints}>t = {t:.2f} s: {text}</div>'


class RunsPanel(Panel):
    """Run list, the picked run's charts, time slider and play/pause of the ghost replay."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.table = gui.add_html(runs_table([]))
        self.pick = gui.add_dropdown("Run", (NO_RUN,), initial_value=NO_RUN,
                                     hint="Runs whose 2 kHz trace the cell keeps")
        self.info = gui.add_html(trace_html(None))
        self.time = gui.add_slider("Replay time [s]", min=0.0, max=1.0, step=0.01,
                                   initial_value=0.0, disabled=True,
                                   hint="Poses the magenta ghost at the run's measured joints")
        self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, disabled=True)
        self.replay = gui.add_html(replay_html(0.0, None))
        with gui.add_folder("Axes shown", expand_by_default=False):
            self.checks = [gui.add_checkbox(name, name == "d1") for name in AXIS_NAMES]
        self._axes = self._selected()
        empty = np.zeros((0, H_COLS))
        self.charts: dict[str, viser.GuiUplotHandle] = {}
        for kind, title in KINDS:
            data = ((np.zeros(1),) * 4 if kind == "feed" else chart_data(empty, self._axes, kind))
            series = feed_series() if kind == "feed" else chart_series(self._axes, kind)
            self.charts[kind] = gui.add_uplot(
                data, series, title=title, aspect=1.8,  # type: ignore[arg-type]
                scales={"x": {"time": False}})
        self.trace: RunTrace | None = None
        self.ghost: RobotView | None = None
        self.ghost_theta: np.ndarray | None = None
        """The joints the ghost was last posed at (mm, deg), None before a replay."""
        self.playing = False
        self._labels: dict[str, int] = {}
        self._lock = threading.Lock()
        self.pick.on_update(self._picked)
        self.time.on_update(self._moved)
        self.play.on_click(self._play)
        for check in self.checks:
            check.on_update(lambda _: self._draw())

    # -- picking and plotting -----------------------------------------------------------
    def _selected(self) -> list[int]:
        return [i for i, c in enumerate(self.checks) if c.value] or [0]

    def _mine(self, event: viser.GuiEvent) -> bool:
        return event.client_id in (None, self.ctx.session.client_id)

    def _picked(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            label = choice(self.pick)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        run_id = self._labels.get(label)
        if run_id is not None:
            self.ctx.app.run_in_thread(lambda: self.show(run_id))

    def show(self, run_id: int) -> bool:
        """Fetch run ``run_id``'s trace through the API, plot it, set up the replay."""

        def fetch(c: Any) -> dict[str, Any]:
            with long_calls(c):
                return dict(c.run_trace(run_id, REPLAY_POINTS))

        busy = self.ctx.busy("Run trace", f"fetching run {run_id}'s trace from the cell")
        try:
            reply = self.ctx.act(f"show run {run_id}", "viewer", fetch)
        finally:
            busy()
        if reply is None:
            return False
        try:
            trace = run_trace(reply)
        except ValueError as exc:
            self.ctx.notify(f"run {run_id}", f"its trace cannot be shown: {exc}")
            return False
        self.playing = False
        with self._lock:
            self.trace = trace
        with self.ctx.client.atomic():
            self.ctx.set(self.info, "content", trace_html(trace))
            self.time.value = 0.0  # type: ignore[misc]
            self.time.max = max(round(trace.duration, 2), 0.01)
            self.ctx.set(self.time, "disabled", False)
            self.ctx.set(self.play, "disabled", False)
            self.ctx.set(self.play, "label", "Play")
        self._draw()
        self.pose(0.0)
        return True

    def _draw(self) -> None:
        trace = self.trace
        axes = self._selected()
        changed = axes != self._axes
        self._axes = axes
        if trace is None and not changed:
            return
        with self.ctx.client.atomic():
            for kind, handle in self.charts.items():
                if changed and kind != "feed":
                    handle.series = chart_series(axes, kind)  # type: ignore[assignment]
            if trace is not None:
                for kind, data in trace_charts(trace, axes).items():
                    self.charts[kind].data = data

    # -- replay -------------------------------------------------------------------------
    def ensure_ghost(self) -> RobotView:
        """The replay's ghost robot in this browser's scene (built on first use)."""
        if self.ghost is None:
            self.ghost = RobotView(self.ctx.client.scene, self.ctx.app.params,
                                   prefix="/replay", opacity=0.35, tint=GHOST_TINT)
        return self.ghost

    def pose(self, t: float) -> None:
        """Pose the ghost at time ``t`` [s] of the picked run."""
        trace = self.trace
        if trace is None:
            return
        try:
            pose = replay_pose(trace, t, self.ctx.app.params)
        except (AgebotError, ValueError, ArithmeticError) as exc:  # a wrist that does not close
            self.ctx.set(self.replay, "content", f'<div class="ag-replay">t = {t:.2f} s: '
                         f"no pose ({esc(exc)})</div>")
            return
        theta, _ = joints_at(trace, t)
        ghost = self.ensure_ghost()
        with self.ctx.client.atomic():
            ghost.update(pose)
            ghost.set_visible(True)
        self.ghost_theta = theta
        self.ctx.set(self.replay, "content", replay_html(t, theta))

    def _moved(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            t = number(self.time)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        if event.client_id is not None:
            self.playing = False  # the operator took the slider
            self.ctx.set(self.play, "label", "Play")
        self.pose(t)

    def _play(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id or self.trace is None:
            return
        if self.playing:
            self.playing = False
            self.ctx.set(self.play, "label", "Play")
            return
        if float(self.time.value) >= float(self.time.max):
            self.time.value = 0.0  # type: ignore[misc]
        self.playing = True
        self.ctx.set(self.play, "label", "Pause")
        threading.Thread(target=self._advance, daemon=True, name="hmi-replay").start()

    def _advance(self) -> None:
        """Move the slider on in real time while playing (its callback poses the ghost)."""
        last = time.monotonic()
        while self.playing and not self.ctx.session.closed:
            time.sleep(PLAY_PERIOD_S)
            now = time.monotonic()
            end = float(self.time.max)
            value = min(end, float(self.time.value) + (now - last))
            last = now
            try:
                self.time.value = round(value, 2)  # type: ignore[misc]
            except Exception:  # the browser went away
                log.debug("replay slider not moved", exc_info=True)
                return
            if value >= end:
                break
        self.playing = False
        with contextlib.suppress(Exception):
            self.ctx.set(self.play, "label", "Play")

    # -- periodic -----------------------------------------------------------------------
    def update(self, state: dict[str, Any] | None) -> None:
        runs = list(self.ctx.app.runs)
        shown = None if self.trace is None else self.trace.run.get("id")
        self.ctx.set(self.table, "content", runs_table(runs, shown))
        labels = {run_label(r): int(r["id"]) for r in runs
                  if r.get("trace_path") and isinstance(r.get("id"), int)}
        self._labels = labels
        sync_options(self.pick, (NO_RUN, *labels))
