"""Recipes panel: upload (YAML), check report, 3D preview, run/pause/resume/abort, step mode,
progress and run history."""

from __future__ import annotations

import time
from typing import Any

import viser

from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, fmt, long_calls, sync_options

NO_RECIPE = "(no recipes)"
MAX_UPLOAD_BYTES = 256 * 1024
"""Largest recipe file the HMI forwards [bytes] (the cell caps recipes at 256 KiB)."""


def check_html(check: dict[str, Any] | None, title: str = "", stored: int | None = None) -> str:
    """Check report: errors at their line and column, warnings, estimated cycle time.

    Args:
        check: the cell's check result (``ok``, ``errors``, ``warnings``, ``cycle_time_s``...).
        title: shown first (the file name).
        stored: version number if the cell stored the recipe, else None.
    """
    if check is None:
        return '<div class="ag-check" data-ok="none">no recipe checked yet</div>'
    ok = bool(check.get("ok"))
    errors = list(check.get("errors") or [])
    warnings = list(check.get("warnings") or [])
    parts = [f'<div class="ag-check" data-ok="{str(ok).lower()}" data-errors="{len(errors)}">',
             f'<b>{esc(title)}</b> ' if title else "",
             '<span class="ag-badge ag-green">check passed</span>' if ok
             else '<span class="ag-badge ag-red">check failed</span>']
    if stored is not None:
        parts.append(f" stored as version {esc(stored)}" + ("" if ok else
                     " (it cannot run until a version passes)"))
    elif not ok:
        parts.append(" nothing was stored")
    if errors:
        items = "".join(
            f'<li class="ag-err" data-line="{esc(e.get("line", ""))}">line '
            f'{esc(e.get("line", "?"))}, column {esc(e.get("column", "?"))}: '
            f'<code>{esc(e.get("path", ""))}</code> '
            f'{esc(e.get("message", ""))}</li>' if isinstance(e, dict) else f"<li>{esc(e)}</li>"
            for e in errors[:50])
        parts.append(f"<ul>{items}</ul>")
    if warnings:
        items = "".join(
            f'<li class="ag-warn">line {esc(w.get("line", "?"))}: {esc(w.get("message", w))}'
            f"</li>" if isinstance(w, dict) else f'<li class="ag-warn">{esc(w)}</li>'
            for w in warnings[:50])
        parts.append(f"<div>warnings:</div><ul>{items}</ul>")
    cycle = check.get("cycle_time_s")
    if cycle is not None:
        chambers = check.get("chambers") or {}
        per = ", ".join(f"{esc(k)} {fmt(v)} s" for k, v in chambers.items())
        parts.append(f'<div data-cycle="{fmt(cycle)}">estimated cycle time: <b>{fmt(cycle)} s'
                     f'</b>{" (" + per + ")" if per else ""}</div>')
    parts.append("</div>")
    return "".join(parts)


def runs_html(runs: list[dict[str, Any]]) -> str:
    """Run history, newest first."""
    if not runs:
        return '<div class="ag-runs" data-count="0">no runs yet</div>'
    rows = []
    for run in runs[:15]:
        started = run.get("started_unix_s")
        when = time.strftime("%m-%d %H:%M:%S", time.localtime(float(started))) if started else "-"
        cycle = run.get("cycle_time_s")
        rows.append(f'<tr><td>{esc(run.get("id", ""))}</td><td>{esc(when)}</td><td>'
                    f'{esc(run.get("recipe_name", run.get("recipe", "")))}</td><td>'
                    f'{esc(run.get("outcome", ""))}</td><td>{fmt(cycle)} s</td><td>'
                    f'{esc(run.get("who", ""))}</td></tr>')
    return (f'<table class="ag-runs" data-count="{len(runs)}"><tr><th>#</th><th>started</th>'
            f'<th>recipe</th><th>outcome</th><th>cycle</th><th>by</th></tr>{"".join(rows)}'
            "</table>")


def progress_text(program: dict[str, Any]) -> str:
    """``step 3/42 | chamber washing | spray on | 63 s left`` for the progress line."""
    if program.get("kind") != "recipe":
        return "no recipe running"
    step = program.get("step")
    shown = step + 1 if isinstance(step, int) else "?"  # the state counts steps from 0
    bits = [f"recipe {program.get('recipe')}", f"step {shown} of {program.get('steps', '?')}"]
    if program.get("chamber"):
        bits.append(f"chamber {program.get('chamber')}")
    if program.get("remaining_s") is not None:
        bits.append(f"{fmt(program.get('remaining_s'), 0)} s left")
    if program.get("paused"):
        bits.append("PAUSED")
    return " | ".join(bits)


class RecipesPanel(Panel):
    """Upload and check, preview, run control, progress, history."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.upload = gui.add_upload_button("Upload recipe (YAML)", icon=viser.Icon.UPLOAD,
                                            mime_type="*/*", hint="engineer role; checked "
                                            "before it is stored")
        self.report = gui.add_html(check_html(None))
        self.selected = gui.add_dropdown("Recipe", (NO_RECIPE,), initial_value=NO_RECIPE)
        self.preview = gui.add_button("Preview path in 3D", icon=viser.Icon.EYE)
        self.step_mode = gui.add_checkbox("Step mode", False,
                                          hint="Run one step at a time: press Next step")
        self.run = gui.add_button("Run", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.control = gui.add_button_group("Program", ("Pause", "Resume", "Abort",
                                                        "Next step"))
        self.progress = gui.add_progress_bar(0.0, animated=False)
        self.progress_line = gui.add_html('<div class="ag-progress">no recipe running</div>')
        with gui.add_folder("Run history", expand_by_default=False):
            self.history = gui.add_html(runs_html([]))
        self.upload.on_upload(self._upload)
        self.preview.on_click(self._preview)
        self.run.on_click(self._run)
        self.control.on_click(self._control)

    def _mine(self, event: viser.GuiEvent) -> bool:
        return event.client_id == self.ctx.session.client_id

    def _upload(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        file = self.upload.value
        if len(file.content) > MAX_UPLOAD_BYTES:
            self.ctx.notify("Upload refused", f"{file.name} is {len(file.content)} bytes, over "
                            f"{MAX_UPLOAD_BYTES}")
            return
        try:
            text = file.content.decode("utf-8")
        except UnicodeDecodeError as exc:
            self.ctx.notify("Upload refused", f"{file.name} is not UTF-8 text ({exc})")
            return

        def upload(c: Any) -> dict[str, Any]:
            try:
                with long_calls(c):
                    return dict(c.upload_recipe(text))
            except Exception as exc:
                reply = getattr(exc, "reply", None) or {}
                if "check" in reply:
                    return dict(reply)
                raise

        busy = self.ctx.busy("Checking", f"{file.name}: the cell checks the whole recipe "
                             "(limits, reach, collisions) before it stores it")
        try:
            reply = self.ctx.act("upload recipe", "engineer", upload)
        finally:
            busy()
        if reply is None:
            return
        check = reply.get("check") or {"ok": bool(reply.get("ok")), "errors": []}
        name = reply.get("recipe") or reply.get("name")
        if isinstance(name, dict):
            name = name.get("name")
        version = reply.get("version") if reply.get("ok", True) else None
        self.ctx.set(self.report, "content", check_html(check, f"{file.name}:", version))
        if check.get("ok") and reply.get("ok", True):
            self.ctx.notify("Recipe stored", f"{name or file.name} passed the check",
                            color="green", seconds=3.0)
            self.ctx.app.refresh_recipes()
            if name:
                self._pending_select = str(name)
        else:
            where = "stored, but it cannot run" if version is not None else "nothing was stored"
            self.ctx.notify("Recipe refused", f"{file.name}: {len(check.get('errors') or [])} "
                            f"error(s); {where}")
            if version is not None:
                self.ctx.app.refresh_recipes()

    _pending_select: str | None = None

    def _recipe(self) -> str | None:
        """The selected recipe, None when there is none.

        Raises:
            Refused: when the value is not one of the listed recipes.
        """
        name = choice(self.selected)
        return None if name == NO_RECIPE else name

    def _show_stored(self, stored: dict[str, Any]) -> None:
        """The stored check of the recipe picked in the list (examples say so)."""
        name = str(stored.get("name"))
        self._shown = (name, stored.get("version"), stored.get("check") is not None)
        kind = "example recipe" if stored.get("example") else f"version {stored.get('version')}"
        if stored.get("check") is None:
            self.ctx.set(self.report, "content",
                         f'<div class="ag-check" data-ok="pending"><b>{esc(name)}</b> '
                         f"({esc(kind)}): the cell is checking it</div>")
            return
        self.ctx.set(self.report, "content", check_html(stored["check"], f"{name} ({kind}):"))

    _shown: tuple[str, Any, bool] | None = None

    def _preview(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            name = self._recipe()
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        if name is None:
            self.ctx.notify("Preview", "upload or select a recipe first")
            return

        def preview(c: Any) -> dict[str, Any]:
            with long_calls(c):
                return dict(c.preview_recipe(name))

        reply = self.ctx.act("preview recipe", "viewer", preview)
        if reply is not None:
            path = reply.get("path_mm") or []
            self.ctx.app.scene.paths.set_preview(path)
            self.ctx.notify("Preview", f"{name}: {len(path)} path points shown in purple",
                            color="violet", seconds=3.0)

    def _run(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            name = self._recipe()
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        if name is None:
            self.ctx.notify("Run", "upload or select a recipe first")
            return
        step_mode = bool(self.step_mode.value)
        self.ctx.act(f"run {name}", "operator",
                     lambda c: c.run_recipe(name, step_mode=step_mode, wait=False), lease=True,
                     done=f"{name} started{' in step mode' if step_mode else ''}")
        self.ctx.app.refresh_runs()

    def _control(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        try:
            pick = choice(self.control)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        calls = {"Pause": lambda c: c.pause(), "Resume": lambda c: c.resume(),
                 "Abort": lambda c: c.abort(), "Next step": lambda c: c.step()}
        self.ctx.act(pick.lower(), "operator", calls[pick], lease=True)
        self.ctx.app.refresh_runs()

    def refresh_role(self) -> None:
        self.ctx.set(self.upload, "disabled", not self.ctx.session.can("engineer"))
        self.ctx.set(self.run, "disabled", not self.ctx.session.can("operator", lease=True))

    def update(self, state: dict[str, Any] | None) -> None:
        self.refresh_role()
        names = tuple(str(r.get("name", r.get("recipe"))) for r in self.ctx.app.recipes)
        sync_options(self.selected, names or (NO_RECIPE,), self._pending_select)
        if self._pending_select in names:
            self._pending_select = None
        picked = str(self.selected.value)
        stored = next((r for r in self.ctx.app.recipes if r.get("name") == picked), None)
        if stored is not None and self._shown != (picked, stored.get("version"),
                                                  stored.get("check") is not None):
            self._show_stored(stored)  # a new pick, version or check result
        self.ctx.set(self.history, "content", runs_html(self.ctx.app.runs))
        program = (state or {}).get("program") or {}
        running = program.get("kind") == "recipe"
        try:
            pct = float(program.get("progress") or 0.0) * 100.0 if running else 0.0
        except (TypeError, ValueError):
            pct = 0.0
        self.ctx.set(self.progress, "value", round(max(0.0, min(100.0, pct)), 1))
        self.ctx.set(self.progress, "animated", running and not program.get("paused"))
        self.ctx.set(self.progress_line, "content",
                     f'<div class="ag-progress" data-running="{str(running).lower()}" '
                     f'data-progress="{pct:.1f}">{esc(progress_text(program))}</div>')

