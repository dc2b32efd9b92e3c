"""Status bar: mode, state, E-stop, enable, override, control holder, the line's cycles and
parts per hour, alarms; E-STOP button."""

from __future__ import annotations

import time
from typing import Any

import viser

from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, fmt, number

STATE_COLORS = {
    "disabled": "grey", "standby": "green", "moving": "blue", "stopping": "orange",
    "error_stop": "red", "estop": "red",
}


MODE_BUTTONS = ("T1", "AUTO")
"""The mode selector's buttons (``MODE_BUTTONS_TO_API`` gives the API's names)."""
MODE_BUTTONS_TO_API = {"T1": "t1", "AUTO": "auto"}


PART_TEXT = {"none": "no part", "load": "part on the load station",
             "gripper": "part in the gripper", "unload": "part on the unload station"}


def line_html(line: Any) -> str:
    """The line's counters: cycles done, parts per hour (``-`` before the first cycle) and
    where the part is; ``data-*`` carry the raw values."""
    if not isinstance(line, dict):
        return '<div class="ag-cycle" data-cycles="">line: no line model</div>'
    cycles = line.get("cycles")
    pph = line.get("parts_per_hour")
    part = str(line.get("part", ""))
    count = str(int(cycles)) if isinstance(cycles, int | float) else "-"
    rate = fmt(pph, 1) if isinstance(pph, int | float) else "-"
    return (f'<div class="ag-cycle" data-cycles="{count}" data-pph="{rate}" '
            f'data-part="{esc(part)}">line: <b>{count}</b> cycles | <b>{rate}</b> parts/h | '
            f'{esc(PART_TEXT.get(part, part or "-"))}</div>')


def status_html(state: dict[str, Any] | None, link_error: str, session_text: str,
                my_holder: str) -> str:
    """HTML of the status bar (``data-*`` attributes carry the raw values for tests)."""
    if state is None or link_error:
        msg = link_error or "waiting for the first state publication"
        return (f'<div class="ag-status ag-offline" data-connected="false">'
                f'<b>no connection to the controller</b><div class="ag-line">{esc(msg)} - '
                f'retrying</div><div class="ag-alarm-box">you: {esc(session_text)}</div></div>')
    st = str(state.get("state", "?"))
    mode = str(state.get("mode", "?"))
    estop = bool(state.get("estop"))
    enabled = bool(state.get("enabled"))
    holder = (state.get("control") or {}).get("holder")
    prog = state.get("program") or {}
    def badge(text, color, key):
        return (f'<span class="ag-badge ag-{color}" data-key="{key}">'
                 f'{esc(text)}</span>')
    parts = [
        badge(mode.upper(), "dark", "mode"),
        badge(st.replace("_", " ").upper(), STATE_COLORS.get(st, "grey"), "state"),
        badge("E-STOP ACTIVE" if estop else "E-stop ok", "red" if estop else "green", "estop"),
        badge("ENABLED" if enabled else "disabled", "green" if enabled else "grey", "enabled"),
        badge(f"override {fmt(state.get('override'), 0)} %", "dark", "override"),
    ]
    who = "nobody" if not holder else ("this browser" if holder == my_holder else holder)
    kind = prog.get("kind", "idle")
    prog_text = str(kind)
    if kind == "recipe":
        prog_text = (f"recipe {prog.get('recipe')}: step {prog.get('step')}/{prog.get('steps')}"
                     f"{' (paused)' if prog.get('paused') else ''}")
    alarms = list(state.get("alarms") or [])
    rows = "".join(
        f'<li data-code="{esc(a.get("code", ""))}"><b>{esc(_clock(a.get("t")))}</b> '
        f'{esc(a.get("axis") or "")} {esc(a.get("code", ""))}: {esc(a.get("text", ""))}</li>'
        for a in reversed(alarms[-20:]))
    alarm_html = ('<div class="ag-alarm-box">' + (f'<ul class="ag-alarms">{rows}</ul>' if alarms
                  else '<div class="ag-noalarm">no active alarms</div>') + "</div>")
    return (f'<div class="ag-status" data-connected="true" data-state="{esc(st)}" '
            f'data-estop="{str(estop).lower()}" data-enabled="{str(enabled).lower()}" '
            f'data-holder="{esc(holder or "")}" data-alarms="{len(alarms)}">'
            f'{"".join(parts)}<div class="ag-line">control: <b>{esc(who)}</b> | you: '
            f'{esc(session_text)} | program: {esc(prog_text)}</div>'
            f'{line_html(state.get("line"))}{alarm_html}</div>')


def _clock(t: Any) -> str:
    """Wall-clock time of an alarm, or the cell time [s] when ``t`` is not a Unix time."""
    try:
        value = float(t)
    except (TypeError, ValueError):
        return "--:--:--"
    if value < 1e9:  # cell time since start (e.g. virtual time)
        return f"t={value:.1f} s"
    try:
        return time.strftime("%H:%M:%S", time.localtime(value))
    except (ValueError, OverflowError):
        return "--:--:--"


class StatusBar(Panel):
    """Always visible at the top of the control panel."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.html = gui.add_html(status_html(None, ctx.link.error, ctx.session.describe(),
                                             ctx.session.holder))
        self.estop = gui.add_button("E-STOP", color="red", icon=viser.Icon.HAND_STOP,
                                    hint="Emergency stop (category 1). Latches until reset.")
        self.estop.on_click(self._estop)
        self.power = gui.add_button_group("Drives", ("Enable", "Disable", "Stop", "Reset"))
        self.power.on_click(self._power)
        self.mode = gui.add_button_group("Mode", MODE_BUTTONS,
                                         hint="Operating mode: T1 jogs, moves and steps "
                                         "recipes with every point of the robot under "
                                         "250 mm/s; AUTO runs recipes and moves at speed")
        self.mode.on_click(self._mode)
        self.override = gui.add_slider("Override [%]", 0, 100, 5, 100,
                                       hint="Speed override of the running motion, 0..100 %")
        self.override.on_update(self._override)
        self.take = gui.add_button("Take control", color="teal", icon=viser.Icon.LOCK_OPEN,
                                   hint="Acquire the control lease: only the browser holding it "
                                   "can move the robot")
        self.take.on_click(self._take)
        self.give = gui.add_button("Release control", icon=viser.Icon.LOCK, visible=False)
        self.give.on_click(self._release)
        self._override_from_state = False

    def _estop(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        self.ctx.act("E-STOP", "viewer", lambda c: c.estop())

    def _picked(self, event: viser.GuiEvent, group: Any) -> str | None:
        """The button of ``group`` this browser pressed, or None (another browser's event, or
        a forged value, which is refused with a notice)."""
        if event.client_id != self.ctx.session.client_id:
            return None
        try:
            return choice(group)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return None

    def _power(self, event: viser.GuiEvent) -> None:
        pick = self._picked(event, self.power)
        if pick is None:
            return
        calls = {"Enable": lambda c: c.enable(), "Disable": lambda c: c.disable(),
                 "Stop": lambda c: c.stop(), "Reset": lambda c: c.reset()}
        self.ctx.act(pick.lower(), "operator", calls[pick], lease=True)

    def _mode(self, event: viser.GuiEvent) -> None:
        pick = self._picked(event, self.mode)
        if pick is None:
            return
        mode = MODE_BUTTONS_TO_API[pick]
        self.ctx.act(f"mode {pick}", "operator", lambda c: c.set_mode(mode), lease=True)

    def _override(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id or self._override_from_state:
            return
        self.ctx.act("override", "operator", lambda c: c.set_override(number(self.override)),
                     lease=True)

    def _take(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        try:
            self.ctx.session.take_control()
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        self.ctx.notify("Control", f"this browser holds control as {self.ctx.session.role}",
                        color="green", seconds=3.0)

    def _release(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        self.ctx.session.release_control()

    def update(self, state: dict[str, Any] | None) -> None:
        s = self.ctx.session
        err = self.ctx.link.error if not self.ctx.link.connected else ""
        self.ctx.set(self.html, "content", status_html(state, err, s.describe(), s.holder))
        holds = s.holds_lease()
        self.ctx.set(self.take, "visible", not holds)
        self.ctx.set(self.give, "visible", holds)
        self.ctx.set(self.override, "disabled", not s.can("operator", lease=True))
        if state is not None and not holds:
            try:
                value = int(round(float(state.get("override", 100)) / 5.0) * 5)
            except (TypeError, ValueError):
                return
            if value != self.override.value:
                self._override_from_state = True
                try:
                    self.override.value = value  # type: ignore[misc]
                finally:
                    self._override_from_state = False
