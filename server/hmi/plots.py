"""Plots panel: live uPlot charts of the selected axes (commanded vs actual position, velocity,
following error, current) and of the TCP speed, over a selectable window; trace download."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import viser

from agebot_core.params import AXIS_NAMES
from server.hmi.link import H_CMD, H_CUR, H_FERR, H_POS, H_T, H_TCP, H_VEL
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice

WINDOWS = ("5", "10", "30", "60", "120")
"""Plot windows [s]."""
MAX_POINTS = 600
"""Most samples sent per series (the history is decimated to this)."""
PLOT_PERIOD_S = 0.5
"""Charts are refreshed at 2 Hz."""
COLORS = ("#1c7ed6", "#e8590c", "#2f9e44", "#ae3ec9", "#f08c00", "#0c8599", "#c2255c")


def decimate(rows: np.ndarray, limit: int = MAX_POINTS) -> np.ndarray:
    """Every k-th row so that at most ``limit`` remain (the last row is kept)."""
    if len(rows) <= limit:
        return rows
    k = math.ceil(len(rows) / limit)
    return rows[::-1][::k][::-1]


def tcp_speed(rows: np.ndarray) -> np.ndarray:
    """TCP speed [mm/s] from the history's TCP positions (first sample: 0)."""
    if len(rows) < 2:
        return np.zeros(len(rows))
    dp = np.linalg.norm(np.diff(rows[:, H_TCP], axis=0), axis=1)
    dt = np.diff(rows[:, H_T])
    with np.errstate(divide="ignore", invalid="ignore"):
        v = np.where(dt > 0, dp / dt, 0.0)
    return np.concatenate([[0.0], np.nan_to_num(v)])


def chart_data(rows: np.ndarray, axes: list[int], kind: str) -> tuple[np.ndarray, ...]:
    """Data tuple of one chart: time (s, relative to the newest sample), then the series."""
    if len(rows) == 0:
        return (np.zeros(1), *([np.zeros(1)] * (2 * len(axes) if kind != "tcp" else 2)))
    t = rows[:, H_T] - rows[-1, H_T]
    out: list[np.ndarray] = [t]
    if kind == "tcp":
        return (t, tcp_speed(rows), np.full(len(rows), 250.0))
    for i in axes:
        if kind == "position":
            out += [rows[:, H_POS][:, i], rows[:, H_CMD][:, i]]
        elif kind == "velocity":
            cmd = rows[:, H_CMD][:, i]
            dt = np.diff(rows[:, H_T])
            with np.errstate(divide="ignore", invalid="ignore"):
                v_cmd = np.concatenate([[0.0], np.where(dt > 0, np.diff(cmd) / dt, 0.0)])
            out += [rows[:, H_VEL][:, i], np.nan_to_num(v_cmd)]
        elif kind == "ferr":
            out += [rows[:, H_FERR][:, i], np.zeros(len(rows))]
        else:
            out += [rows[:, H_CUR][:, i], np.zeros(len(rows))]
    return tuple(np.nan_to_num(a) for a in out)


def chart_series(axes: list[int], kind: str) -> tuple[dict[str, Any], ...]:
    """uPlot series of one chart (labels carry the units)."""
    series: list[dict[str, Any]] = [{"label": "t [s]"}]
    if kind == "tcp":
        return ({"label": "t [s]"}, {"label": "TCP speed [mm/s]", "stroke": COLORS[0],
                                     "width": 1.5},
                {"label": "manual limit 250 mm/s", "stroke": "#e03131", "dash": (6.0, 4.0),
                 "width": 1.0})
    names = {"position": ("act", "cmd"), "velocity": ("act", "cmd"),
             "ferr": ("error", "zero"), "current": ("current", "zero")}[kind]
    unit = {"position": "mm|deg", "velocity": "mm/s|deg/s", "ferr": "mm|deg",
            "current": "A"}[kind]
    for i in axes:
        series.append({"label": f"{AXIS_NAMES[i]} {names[0]} [{unit}]", "stroke": COLORS[i],
                       "width": 1.5})
        series.append({"label": f"{AXIS_NAMES[i]} {names[1]}", "stroke": COLORS[i],
                       "dash": (5.0, 4.0), "width": 1.0, "show": kind in ("position",
                                                                           "velocity")})
    return tuple(series)


class PlotsPanel(Panel):
    """Axis selection, window, live charts, CSV download."""

    KINDS = (("position", "Position: actual vs commanded"),
             ("velocity", "Velocity: actual vs commanded"),
             ("ferr", "Following error"), ("current", "Motor current"),
             ("tcp", "TCP speed"))

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.live = gui.add_checkbox("Live", True, hint="Refresh the charts twice a second")
        self.window = gui.add_dropdown("Window [s]", WINDOWS, initial_value="10")
        with gui.add_folder("Axes shown", expand_by_default=False):
            self.checks = [gui.add_checkbox(name, name == "d1") for name in AXIS_NAMES]
        self._axes = self._selected()
        self.charts: dict[str, viser.GuiUplotHandle] = {}
        rows = np.zeros((0, 46))
        for kind, title in self.KINDS:
            axes = self._axes
            self.charts[kind] = gui.add_uplot(
                chart_data(rows, axes, kind), chart_series(axes, kind),  # type: ignore[arg-type]
                title=title, aspect=1.8, scales={"x": {"time": False}})
        self.download = gui.add_button("Download last run's trace (CSV)",
                                       icon=viser.Icon.DOWNLOAD)
        self.download.on_click(self._download)
        self._last = 0.0

    def _selected(self) -> list[int]:
        return [i for i, c in enumerate(self.checks) if c.value] or [0]

    def _download(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        text = self.ctx.act("download trace", "viewer", lambda c: c.trace_csv())
        if text is not None:
            self.ctx.client.send_file_download("agebot_trace.csv", str(text).encode("utf-8"),
                                               save_immediately=True)

    def update(self, state: dict[str, Any] | None) -> None:
        now = time.monotonic()
        if not self.live.value or now - self._last < PLOT_PERIOD_S:
            return
        self._last = now
        try:
            window = float(choice(self.window))
        except Refused:  # a forged value: the input's guard puts it back and says so
            return
        rows = decimate(self.ctx.link.history.window(window))
        axes = self._selected()
        changed = axes != self._axes
        self._axes = axes
        with self.ctx.client.atomic():
            for kind, handle in self.charts.items():
                if changed and kind != "tcp":
                    handle.series = chart_series(axes, kind)  # type: ignore[assignment]
                handle.data = chart_data(rows, axes, kind)
