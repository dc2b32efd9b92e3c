"""Teach panel: taught points (name, frame, coordinates), save, go to, rename, delete.

Points live in the cell's store behind the API (``points/*``), so they survive restarts; the
shared scene shows them as labelled frames (:class:`server.hmi.scene.PointsView`).
"""

from __future__ import annotations

from typing import Any

import viser

from agebot_core.params import AXIS_NAMES, X_NAMES
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc, fmt, number, sync_options

UNITS = {
    "ACS": ("mm", "deg", "deg", "deg", "mm", "mm", "mm"),
    "MCS": ("mm", "mm", "mm", "deg", "deg", "deg", "deg"),
}
NO_POINT = "(no points)"


def points_html(points: list[dict[str, Any]]) -> str:
    """Table of the taught points with their frame and coordinates (mm, deg)."""
    if not points:
        return '<div class="ag-points" data-count="0">no taught points yet</div>'
    rows = []
    for pt in points:
        frame = str(pt.get("frame", "?")).upper()
        names = AXIS_NAMES if frame == "ACS" else X_NAMES
        units = UNITS["ACS" if frame == "ACS" else "MCS"]
        values = list(pt.get("values") or [])
        coords = ", ".join(f"{n} {fmt(v)} {u}" for n, v, u in zip(names, values, units,
                                                                  strict=False))
        where = f"PCS {pt.get('pcs')}" if frame == "PCS" else frame
        rows.append(f'<tr data-point="{esc(pt.get("name"))}"><td><b>{esc(pt.get("name"))}</b>'
                    f'</td><td>{esc(where)}</td><td class="ag-small">{esc(coords)}</td></tr>')
    return (f'<table class="ag-points" data-count="{len(points)}"><tr><th>name</th><th>frame'
            f'</th><th>coordinates</th></tr>{"".join(rows)}</table>')


class TeachPanel(Panel):
    """List, save, go to, rename and delete points."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.table = gui.add_html(points_html([]))
        with gui.add_folder("Save the current position"):
            self.name = gui.add_text("Point name", "P1", hint="letters, digits, _ . - ; up to "
                                     "64 characters")
            self.frame = gui.add_dropdown("Frame", ("ACS", "MCS", "PCS"), initial_value="PCS")
            frames = tuple(ctx.app.cell.frames) or ("washing",)
            self.pcs = gui.add_dropdown("PCS", frames, initial_value=frames[0])
            self.save = gui.add_button("Save point", icon=viser.Icon.DEVICE_FLOPPY,
                                       hint="engineer role")
        with gui.add_folder("Selected point"):
            self.selected = gui.add_dropdown("Point", (NO_POINT,), initial_value=NO_POINT)
            self.go_ptp = gui.add_button("Go to point (PTP)", icon=viser.Icon.PLAYER_PLAY)
            self.go_lin = gui.add_button("Go to point (LIN)", icon=viser.Icon.ARROW_RIGHT)
            self.speed = gui.add_slider("Move speed [%]", 1, 100, 1, 30,
                                        hint="PTP: fraction of the axis limits; LIN: of 250 mm/s")
            self.new_name = gui.add_text("New name", "")
            self.rename = gui.add_button("Rename", icon=viser.Icon.PENCIL)
            self.delete = gui.add_button("Delete...", color="red", icon=viser.Icon.TRASH)
        self.frame.on_update(lambda _: setattr(self.pcs, "visible", self.frame.value == "PCS"))
        self.save.on_click(self._save)
        self.go_ptp.on_click(lambda e: self._go(e, "ptp"))
        self.go_lin.on_click(lambda e: self._go(e, "lin"))
        self.rename.on_click(self._rename)
        self.delete.on_click(self._delete)

    def _mine(self, event: viser.GuiEvent) -> bool:
        return event.client_id == self.ctx.session.client_id

    def _save(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        name = str(self.name.value).strip()
        frame = self.frame.value
        pcs = self.pcs.value if frame == "PCS" else None
        where = f"PCS {pcs}" if pcs else frame

        def save(c: Any) -> Any:
            chosen = choice(self.frame)
            return c.save_point(name, frame=chosen,
                                pcs=choice(self.pcs) if chosen == "PCS" else None)

        if self.ctx.act("save point", "engineer", save,
                        done=f"point {name!r} saved in {where}") is not None:
            self.ctx.app.refresh_points()

    def _point(self) -> str | None:
        """The selected point, None when there is none.

        Raises:
            Refused: when the value is not one of the listed points.
        """
        name = choice(self.selected)
        return None if name == NO_POINT else name

    def _chosen(self) -> str | None:
        """:meth:`_point`, a refusal shown to the operator as None."""
        try:
            return self._point()
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return None

    def _go(self, event: viser.GuiEvent, kind: str) -> None:
        if not self._mine(event):
            return
        if self.selected.value == NO_POINT:
            self.ctx.notify("Go to point", "select a point first")
            return
        name = self._chosen()
        if name is None:
            return
        if kind == "ptp":
            self.ctx.act(f"go to {name} (PTP)", "operator",
                         lambda c: c.move_ptp(name, frame="ACS",
                                              speed=number(self.speed) / 100.0, wait=False),
                         lease=True)
        else:
            self.ctx.act(f"go to {name} (LIN)", "operator",
                         lambda c: c.move_lin(name, speed=2.5 * number(self.speed), wait=False),
                         lease=True)

    def _rename(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        old = None if self.selected.value == NO_POINT else self._chosen()
        new = str(self.new_name.value).strip()
        if old is None or not new:
            if self.selected.value == NO_POINT or new == "":
                self.ctx.notify("Rename", "select a point and type its new name")
            return
        if self.ctx.act("rename point", "engineer", lambda c: c.rename_point(old, new),
                        done=f"{old!r} is now {new!r}") is not None:
            self.ctx.app.refresh_points()

    def _delete(self, event: viser.GuiEvent) -> None:
        if not self._mine(event):
            return
        if self.selected.value == NO_POINT:
            self.ctx.notify("Delete point", "select a point first")
            return
        name = self._chosen()
        if name is None:
            return
        if not self.ctx.session.can("engineer"):
            self.ctx.notify("Refused", f"delete point refused: the {self.ctx.session.role} "
                            "role may not do this (needs engineer)")
            return
        client = self.ctx.client
        with client.gui.add_modal(f"Delete point {name}?") as modal:
            client.gui.add_markdown(f"The point **{name}** will be deleted from the store. "
                                    "Recipes that use it will no longer check.")
            yes = client.gui.add_button("Delete", color="red")
            no = client.gui.add_button("Cancel")

        def confirm(e: viser.GuiEvent) -> None:
            if not self._mine(e):
                return
            modal.close()
            if self.ctx.act("delete point", "engineer", lambda c: c.delete_point(name),
                            done=f"point {name!r} deleted") is not None:
                self.ctx.app.refresh_points()

        yes.on_click(confirm)
        no.on_click(lambda e: modal.close() if self._mine(e) else None)

    def refresh_role(self) -> None:
        eng = self.ctx.session.can("engineer")
        op = self.ctx.session.can("operator", lease=True)
        for handle in (self.save, self.rename, self.delete):
            self.ctx.set(handle, "disabled", not eng)
        for handle in (self.go_ptp, self.go_lin):
            self.ctx.set(handle, "disabled", not op)

    def update(self, state: dict[str, Any] | None) -> None:
        self.refresh_role()
        sync_options(self.pcs, tuple(self.ctx.app.cell.frames))
        points = self.ctx.app.points
        self.ctx.set(self.table, "content", points_html(points))
        sync_options(self.selected, tuple(str(p.get("name")) for p in points) or (NO_POINT,))
