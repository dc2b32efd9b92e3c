"""Login panel: user and password (checked by the cell against the hashed store), logout."""

from __future__ import annotations

from typing import Any

import viser

from server.hmi.session import Refused
from server.hmi.ui import Ctx, Panel, esc
from server.roles import ROLE_TEXT


def mask_css(uuid: str) -> str:
    """CSS that shows the password field's characters as dots (viser has no password input)."""
    return (f'<style>div:has(> div > p > label[for="{uuid}"]) input '
            "{-webkit-text-security: disc; text-security: disc;}</style>")


class LoginPanel(Panel):
    """Log in with a user of the store; the role decides what this browser may do."""

    def __init__(self, ctx: Ctx, gui: viser.GuiApi) -> None:
        super().__init__(ctx)
        self.info = gui.add_html("")
        self.user = gui.add_text("User", "")
        self.password = gui.add_text("Password", "")
        gui.add_html(mask_css(self.password._impl.uuid))
        self.login = gui.add_button("Log in", icon=viser.Icon.LOGIN)
        self.logout = gui.add_button("Log out", icon=viser.Icon.LOGOUT, visible=False)
        self.login.on_click(self._login)
        self.logout.on_click(self._logout)
        gui.add_markdown("\n".join(f"- **{role}**: {text}" for role, text in ROLE_TEXT.items()))

    def _login(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        user, password = self.user.value, self.password.value
        self.password.value = ""  # type: ignore[misc]
        try:
            role = self.ctx.session.login(user, password)
        except Refused as exc:
            self.ctx.notify("Login failed", str(exc))
            return
        self.ctx.notify("Logged in", f"{user} ({role})", color="green", seconds=3.0)

    def _logout(self, event: viser.GuiEvent) -> None:
        if event.client_id != self.ctx.session.client_id:
            return
        self.ctx.session.logout()

    def update(self, state: dict[str, Any] | None) -> None:
        s = self.ctx.session
        who = f"logged in as <b>{esc(s.user)}</b>" if s.user else "not logged in"
        self.ctx.set(self.info, "content",
                     f'<div class="ag-login" data-role="{esc(s.role)}">{who}; role: '
                     f'<b>{esc(s.role)}</b> ({esc(ROLE_TEXT[s.role])})</div>')
        self.ctx.set(self.logout, "visible", s.user is not None)
