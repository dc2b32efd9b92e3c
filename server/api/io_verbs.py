"""The simulated line's signals through the API: ``io/list``, ``io/force``, ``io/release``.

Forcing overrides the simulation (an input) or the program (an output) until released; it needs
the engineer role and the control lease (commissioning). The signals and their behaviour are in
docs/recipes.md ("The simulated line"), the verbs in docs/api.md.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from server.api.validate import ApiError, show
from server.controller.controller import Controller
from server.roles import Role
from server.store import Store

Handler = Callable[[dict[str, Any]], dict[str, Any]]


class IoVerbs:
    """The ``io/*`` verbs of one controller."""

    def __init__(self, controller: Controller, store: Store) -> None:
        self.ctl = controller
        self.store = store

    def handlers(self) -> dict[str, tuple[Handler, bool, Role]]:
        """verb -> (handler, needs the lease, least role), for the API's table."""
        return {"io/list": (self.v_list, False, "viewer"),
                "io/force": (self.v_force, True, "engineer"),
                "io/release": (self.v_release, True, "engineer")}

    def _signal(self, payload: dict[str, Any]) -> str:
        names = self.ctl.io.line.names
        value = payload.get("signal")
        if not isinstance(value, str) or value not in names:
            raise ApiError(f"signal = {show(value)} is not a signal of the line (signals: "
                           f"{', '.join(names)})")
        return value

    def v_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"signals": self.ctl.call(self.ctl.io.line.listing)}

    def v_force(self, payload: dict[str, Any]) -> dict[str, Any]:
        signal = self._signal(payload)
        state = payload.get("state")
        if not isinstance(state, bool):
            raise ApiError(f"state = {show(state)} must be true or false")
        self.store.audit("io_force", who=payload["_holder"],
                         detail={"signal": signal, "state": state})
        return dict(self.ctl.call(lambda: self.ctl.cmd_io_force(signal, state)))

    def v_release(self, payload: dict[str, Any]) -> dict[str, Any]:
        signal = self._signal(payload)
        self.store.audit("io_release", who=payload["_holder"], detail={"signal": signal})
        return dict(self.ctl.call(lambda: self.ctl.cmd_io_release(signal)))
