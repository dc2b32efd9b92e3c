"""Users panel (admin role): the cell's users and roles, added, changed and removed.

Everything goes through the API's ``users/*`` verbs, which only an admin's login may call;
the first admin comes from ``agebot users add NAME --role admin`` on the cell's host.
"""

from __future__ import annotations

import time
from typing import Any

import viser

from server.hmi.login import mask_css
from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, choice, esc
from server.roles import ROLES

LIST_PERIOD_S = 5.0
"""The user list is fetched again this often while an admin looks at it [s]."""


def users_html(users: list[dict[str, Any]]) -> str:
    """The user table."""
    rows = "".join(f'<tr><td>{esc(u.get("name"))}</td><td>{esc(u.get("role"))}</td>'
                   f'<td>{esc(u.get("who"))}</td></tr>' for u in users)
    return (f'<table class="ag-users" data-count="{len(users)}"><tr><th>user</th><th>role</th>'
            f"<th>changed by</th></tr>{rows}</table>")


class UsersPanel(Panel):
    """Add, change and remove users; shown to admins only."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.folder = gui.add_folder("Users (admin)", expand_by_default=True, visible=False)
        with self.folder:
            self.table = gui.add_html(users_html([]))
            self.name = gui.add_text("User name", "")
            self.role = gui.add_dropdown("Role", ROLES, initial_value="operator")
            self.password = gui.add_text("New password", "")
            gui.add_html(mask_css(self.password._impl.uuid))
            self.actions = gui.add_button_group("User", ("Add", "Set role", "Set password",
                                                         "Remove"))
        self.actions.on_click(self._action)
        self._fetched = 0.0

    def _action(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        try:
            pick = choice(self.actions)
            role = choice(self.role)
        except Refused as exc:
            self.ctx.notify("Refused", str(exc))
            return
        name = str(self.name.value).strip()
        password = str(self.password.value)
        self.password.value = ""  # type: ignore[misc]
        calls = {
            "Add": lambda c: c.call("users/add", name=name, role=role, password=password),
            "Set role": lambda c: c.call("users/update", name=name, role=role),
            "Set password": lambda c: c.call("users/update", name=name, password=password),
            "Remove": lambda c: c.call("users/remove", name=name),
        }
        if self.ctx.act(f"{pick.lower()} {name!r}", "admin", calls[pick],
                        done=f"{pick.lower()}: {name}") is not None:
            self._fetched = 0.0

    def refresh_role(self) -> None:
        self.ctx.set(self.folder, "visible", self.ctx.session.can("admin"))

    def update(self, state: dict[str, Any] | None) -> None:
        if not self.ctx.session.can("admin"):
            return
        now = time.monotonic()
        if now - self._fetched < LIST_PERIOD_S:
            return
        self._fetched = now
        try:
            users = self.ctx.session.require("list users", "admin").call("users/list")["users"]
        except Exception:
            return
        self.ctx.set(self.table, "content", users_html(list(users)))
