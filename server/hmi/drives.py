"""Drives panel: per axis the CiA 402 state, statusword, actuals, following error against its
window and fault; enable/disable/reset, restart of a dead drive process, fault injection."""

from __future__ import annotations

from typing import Any

import viser

from agebot_core.params import AXIS_NAMES
from agebot_core.units import joint_unit
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, fmt

FAULTS = ("overcurrent", "following_error", "encoder_freeze", "kill")
"""Faults that can be injected for commissioning and training."""


def _ferr_bar(ferr: Any, window: Any) -> str:
    try:
        ratio = abs(float(ferr)) / float(window)
    except (TypeError, ValueError, ZeroDivisionError):
        return ""
    color = "#2f9e44" if ratio < 0.5 else ("#f08c00" if ratio < 1.0 else "#e03131")
    width = min(100.0, 100.0 * ratio)
    return (f'<div class="ag-bar"><div style="width:{width:.0f}%;background:{color}"></div>'
            "</div>")


def drives_html(state: dict[str, Any] | None) -> str:
    """Table of the seven drives (units per axis: mm or deg)."""
    drives = list((state or {}).get("drives") or [])
    if not drives:
        return '<div class="ag-drives">no drive data (no connection to the controller)</div>'
    rows = []
    for i, d in enumerate(drives):
        axis = str(d.get("axis", AXIS_NAMES[i] if i < 7 else "?"))
        unit = joint_unit(AXIS_NAMES.index(axis)) if axis in AXIS_NAMES else ""
        alive = d.get("alive", True)
        fault = d.get("fault") or ""
        sw = d.get("statusword")
        sw_text = f"0x{int(sw):04X}" if isinstance(sw, int | float) else "-"
        cls = "ag-dead" if not alive else ("ag-fault" if fault else "")
        bar = _ferr_bar(d.get("following_error"), d.get("following_window"))
        rows.append(
            f'<tr class="{cls}" data-drive="{esc(axis)}" data-cia="{esc(d.get("state", ""))}">'
            f'<td><b>{esc(axis)}</b></td><td title="statusword {sw_text}">'
            f'{esc(d.get("state", "?"))}{"" if alive else " (lost: last reported)"}'
            f'<div class="ag-small">{sw_text}</div></td>'
            f'<td class="ag-num">{fmt(d.get("position"), 1)}<br>{fmt(d.get("velocity"), 1)}</td>'
            f'<td class="ag-num">{fmt(d.get("current"), 2)}</td>'
            f'<td class="ag-num">{fmt(d.get("following_error"), 3)}<div class="ag-small">'
            f'/ {fmt(d.get("following_window"), 2)} {unit}</div>{bar}</td>'
            f'<td class="ag-small">{esc(fault)}</td></tr>')
    return ('<table class="ag-drives"><tr><th>axis</th><th>CiA 402 / statusword</th>'
            '<th>pos [mm|deg]<br>vel [/s]</th><th>I [A]</th><th>following error / window</th>'
            f'<th>fault</th></tr>{"".join(rows)}</table>')


class DrivesPanel(Panel):
    """Drive table and commissioning actions."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.table = gui.add_html(drives_html(None))
        self.power = gui.add_button_group("All drives", ("Enable", "Disable", "Reset"))
        self.power.on_click(self._power)
        self.axis = gui.add_dropdown("Axis", AXIS_NAMES, initial_value="d1")
        self.restart = gui.add_button("Restart drive process", icon=viser.Icon.REFRESH,
                                      hint="Only while the robot stands; operator with control")
        self.restart.on_click(self._restart)
        with gui.add_folder("Fault injection (engineer)", expand_by_default=False):
            self.fault = gui.add_dropdown("Fault", FAULTS, initial_value="following_error")
            self.inject = gui.add_button("Inject fault", color="orange",
                                         icon=viser.Icon.ALERT_TRIANGLE,
                                         hint="Commissioning and training; engineer role")
            self.inject.on_click(self._inject)

    def _mine(self, event: viser.GuiEvent) -> bool:
        return event.client_id == self.ctx.session.client_id

    def _power(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            pick = choice(self.power)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        calls = {"Enable": lambda c: c.enable(), "Disable": lambda c: c.disable(),
                 "Reset": lambda c: c.reset()}
        self.ctx.act(pick.lower(), "operator", calls[pick], lease=True)

    def _restart(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        axis = self.axis.value
        self.ctx.act(f"restart drive {axis}", "operator",
                     lambda c: c.drives_restart(choice(self.axis)), lease=True,
                     done=f"drive {axis} restarted")

    def _inject(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        axis, fault = self.axis.value, self.fault.value
        self.ctx.act(f"inject {fault} on {axis}", "engineer",
                     lambda c: c.inject_fault(choice(self.axis), choice(self.fault)),
                     lease=True, done=f"{fault} injected on {axis}")

    def refresh_role(self) -> None:
        self.ctx.set(self.restart, "disabled", not self.ctx.session.can("operator", lease=True))
        self.ctx.set(self.inject, "disabled", not self.ctx.session.can("engineer", lease=True))

    def update(self, state: dict[str, Any] | None) -> None:
        self.refresh_role()
        self.ctx.set(self.table, "content", drives_html(state))
