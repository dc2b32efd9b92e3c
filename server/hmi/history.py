"""Alarms and Audit tabs: the cell's alarm history (``alarms/history``, every role) and its
audit log (``audit/list``, engineers only).

Both lists are fetched off the GUI thread: the alarm history again as soon as the cell's
active alarms change (raised, or cleared by a reset), both at least every
:data:`LIST_PERIOD_S` while the browser is connected.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import viser

from server.hmi.ui import Ctx, Panel, esc

LIST_PERIOD_S = 5.0
"""The lists are fetched again at least this often [s]."""
ALARM_ROWS = 100
"""Alarms shown, newest first."""
AUDIT_ROWS = 200
"""Audit entries shown, newest first."""
DETAIL_CHARS = 160
"""An audit entry's detail is cut to this many characters."""


def _when(t: Any) -> str:
    """``12-24 15:04:05`` (local time) of a Unix time [s], ``-`` when there is none."""
    try:
        return time.strftime("%m-%d %H:%M:%S", time.localtime(float(t)))
    except (TypeError, ValueError, OverflowError):
        return "-"


def alarm_history_html(alarms: list[dict[str, Any]]) -> str:
    """The alarm history table, newest first: raised, code, text, axis, acknowledged, cleared."""
    if not alarms:
        return '<div class="ag-alarm-history" data-count="0">no alarms recorded</div>'
    rows = []
    for a in alarms:
        by = a.get("acknowledged_by")
        active = a.get("cleared_unix_s") is None
        ack = "-" if by is None else f"{esc(by)}, {esc(_when(a.get('acknowledged_unix_s')))}"
        rows.append(
            f'<tr data-id="{esc(a.get("id", ""))}" data-code="{esc(a.get("code", ""))}" '
            f'data-acknowledged-by="{esc(by or "")}" data-active="{str(active).lower()}"'
            f"{' class=ag-active' if active else ''}>"
            f'<td>{esc(_when(a.get("raised_unix_s")))}</td><td>{esc(a.get("code", ""))}</td>'
            f'<td>{esc(a.get("text", ""))}</td><td>{esc(a.get("axis") or "")}</td>'
            f'<td>{ack}</td>'
            f'<td>{"active" if active else esc(_when(a.get("cleared_unix_s")))}</td></tr>')
    return (f'<table class="ag-alarm-history" data-count="{len(alarms)}"><tr><th>raised</th>'
            "<th>code</th><th>text</th><th>axis</th><th>acknowledged</th><th>cleared</th></tr>"
            f'{"".join(rows)}</table>')


def audit_html(entries: list[dict[str, Any]]) -> str:
    """The audit log table, newest first: time, who, action, detail."""
    if not entries:
        return '<div class="ag-audit" data-count="0">no audit entries</div>'
    rows = []
    for e in entries:
        detail = e.get("detail") or {}
        text = json.dumps(detail, separators=(", ", ": "), default=str) if detail else ""
        if len(text) > DETAIL_CHARS:
            text = text[:DETAIL_CHARS - 3] + "..."
        rows.append(f'<tr data-action="{esc(e.get("action", ""))}">'
                    f'<td>{esc(_when(e.get("time_unix_s")))}</td><td>{esc(e.get("who", ""))}'
                    f'</td><td>{esc(e.get("action", ""))}</td><td>{esc(text)}</td></tr>')
    return (f'<table class="ag-audit" data-count="{len(entries)}"><tr><th>time</th><th>who</th>'
            f'<th>action</th><th>detail</th></tr>{"".join(rows)}</table>')


class _Fetcher:
    """Fetches one list in the HMI's task pool, one fetch at a time."""

    def __init__(self, ctx: Ctx) -> None:
        self.ctx = ctx
        self.fetched = -LIST_PERIOD_S
        self._running = threading.Lock()

    def due(self, now: float) -> bool:
        return now - self.fetched >= LIST_PERIOD_S

    def start(self, fetch: Any) -> bool:
        """Run ``fetch()`` in the background unless the last one still runs; whether it runs."""
        if not self._running.acquire(blocking=False):
            return False
        self.fetched = time.monotonic()

        def run() -> None:
            try:
                fetch()
            finally:
                self._running.release()

        self.ctx.app.run_in_thread(run)
        return True


class AlarmHistoryPanel(Panel):
    """Every alarm the cell raised, newest first, with who acknowledged it and when."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        gui.add_markdown("Alarms raised by the cell, newest first: acknowledged by the user "
                         "whose **Reset** cleared them.")
        self.table = gui.add_html(alarm_history_html([]))
        self._fetch = _Fetcher(ctx)
        self._seen: tuple[Any, ...] | None = None

    def update(self, state: dict[str, Any] | None) -> None:
        if state is None:
            return
        active = tuple((a.get("code"), a.get("axis"), a.get("t"))
                       for a in state.get("alarms") or [])
        if (active != self._seen or self._fetch.due(time.monotonic())) \
                and self._fetch.start(self._load):
            self._seen = active

    def _load(self) -> None:
        try:
            client = self.ctx.session.require("alarm history", "viewer")
            alarms = client.call("alarms/history", limit=ALARM_ROWS).get("alarms")
        except Exception:  # tried again at the next change or period
            return
        self.ctx.set(self.table, "content", alarm_history_html(list(alarms or [])))


class AuditPanel(Panel):
    """The audit log (who did what, when); shown to engineers and above."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.notice = gui.add_html('<div class="ag-small ag-audit-locked">The audit log needs '
                                   "the engineer role: log in as an engineer.</div>")
        self.folder = gui.add_folder("Audit log (engineer)", expand_by_default=True,
                                     visible=False)
        with self.folder:
            self.table = gui.add_html(audit_html([]))
        self._fetch = _Fetcher(ctx)

    def refresh_role(self) -> None:
        allowed = self.ctx.session.can("engineer")
        self.ctx.set(self.folder, "visible", allowed)
        self.ctx.set(self.notice, "visible", not allowed)
        if allowed:
            self._fetch.fetched = -LIST_PERIOD_S
        else:
            self.ctx.set(self.table, "content", audit_html([]))

    def update(self, state: dict[str, Any] | None) -> None:
        if state is None or not self.ctx.session.can("engineer"):
            return
        if self._fetch.due(time.monotonic()):
            self._fetch.start(self._load)

    def _load(self) -> None:
        try:
            client = self.ctx.session.require("audit log", "engineer")
            entries = client.call("audit/list", limit=AUDIT_ROWS).get("entries")
        except Exception:  # tried again at the next period
            return
        if self.ctx.session.can("engineer"):  # not shown to a browser that logged out since
            self.ctx.set(self.table, "content", audit_html(list(entries or [])))


def add_history_tabs(ctx: Ctx, gui: viser.GuiApi, tabs: Any) -> list[Panel]:
    """Add the Alarms and Audit tabs to ``tabs``; returns their panels."""
    with tabs.add_tab("Alarms", viser.Icon.ALERT_TRIANGLE):
        alarms = AlarmHistoryPanel(ctx, gui)
    with tabs.add_tab("Audit", viser.Icon.LIST_SEARCH):
        audit = AuditPanel(ctx, gui)
    return [alarms, audit]
