"""One browser's session: its role, its login and its control lease.

The cell's API enforces every role (:mod:`server.roles`); the HMI mirrors it so that a button
a role may not use is disabled and says why. Every panel callback goes through
:meth:`Session.require`, which checks the session's role and, for anything that moves the
robot, that this session holds the control lease: a forged GUI message from a viewer stops
there, and would be refused by the cell anyway.

A browser that logs in or takes control gets a connection of its own to the cell
(:attr:`Session.control`): it carries the login's token and the lease. Without a login the
browser is anonymous: on a local pendant (an HMI and a cell on loopback, with no users yet) the
cell gives it the operator role, elsewhere it is a viewer.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
from collections.abc import Callable
from typing import Any

from server.hmi.link import CellClient, CellLink
from server.roles import ROLES, role_at_least

log = logging.getLogger(__name__)


class Refused(Exception):
    """An HMI action is not allowed for this session; the message says why."""


class Session:
    """Role, user and control lease of one browser tab.

    Args:
        link: the shared cell link.
        client_id: viser client id.
        local_pendant: True when this HMI serves loopback only: then a browser that is not
            logged in has the cell's anonymous role (operator on a local cell without users);
            an HMI reachable from elsewhere keeps such a browser a viewer.
    """

    def __init__(self, link: CellLink, client_id: int, local_pendant: bool = True) -> None:
        self.link = link
        self.client_id = client_id
        self.local_pendant = local_pendant
        self.role = "viewer"
        self.user: str | None = None
        self.control: CellClient | None = None
        self.holder = f"hmi-{client_id}-{secrets.token_hex(3)}"
        self._lock = threading.RLock()
        self.closed = False
        self.listeners: list[Callable[[], None]] = []
        """Called after the role or the lease changed (to refresh the GUI)."""

    # -- queries --------------------------------------------------------------------------
    def holds_lease(self) -> bool:
        """True if this session holds control, as the latest state publication confirms."""
        control = self.control
        if control is None or getattr(control, "_lease", "") is None:
            return False
        _, state = self.link.latest()
        holder = ((state or {}).get("control") or {}).get("holder")
        return holder == self.holder

    def can(self, role: str, lease: bool = False) -> bool:
        """Whether :meth:`require` would let ``role`` (and ``lease``) pass."""
        return role_at_least(self.role, role) and (not lease or self.holds_lease())

    def require(self, action: str, role: str, lease: bool = False) -> CellClient:
        """The client to perform ``action`` with, or :class:`Refused`.

        Args:
            action: what is asked, for the message (``"jog"``).
            role: least role needed.
            lease: whether the action moves the robot (needs this session's control lease).

        Returns:
            The session's own client when ``lease`` (or when it holds one), else the shared one.

        Raises:
            Refused: naming the action, the role held and the role or lease needed.
        """
        if self.closed:
            raise Refused(f"{action} refused: this browser session has ended")
        if not role_at_least(self.role, role):
            raise Refused(f"{action} refused: the {self.role} role may not do this (needs "
                          f"{role}{' and control' if lease else ''}; log in or take control)")
        if lease:
            if self.control is None or not self.holds_lease():
                raise Refused(f"{action} refused: this browser does not hold control (press "
                              "Take control)")
            return self.control
        if self.control is not None:
            return self.control
        client = self.link.client
        if client is None:
            raise Refused(f"{action}: no connection to the controller")
        return client

    # -- role and control -----------------------------------------------------------------
    def _own_client(self) -> CellClient:
        """This browser's own connection (its token and lease), opened when first needed."""
        if self.control is None:
            try:
                self.control = self.link.open_client(self.holder)
            except Exception as exc:
                raise Refused(f"cannot reach the cell ({exc})") from exc
        return self.control

    def anonymous_role(self) -> str:
        """The role the cell gives this browser without a login: operator on a local pendant
        cell without users, else viewer (also when the cell cannot tell)."""
        if not self.local_pendant:
            return "viewer"
        client = self.link.client
        if client is None:
            return "viewer"
        try:
            role = str(client.call("auth/whoami").get("role", "viewer"))
        except Exception:
            return "viewer"
        return role if role in ROLES else "viewer"

    def login(self, user: str, password: str) -> str:
        """Log in with the cell; the session takes the returned role.

        Raises:
            Refused: on wrong credentials or no connection.
        """
        user = user.strip()
        if not user:
            raise Refused("login: the user name is empty")
        with self._lock:
            try:
                reply = self._own_client().login(user, password)
            except Refused:
                raise
            except Exception as exc:
                raise Refused(f"login as {user!r} failed: {_reason(exc)}") from exc
            role = str(reply.get("role", "viewer"))
            if role not in ROLES:
                raise Refused(f"login: the cell answered role = {role!r}, expected one of "
                              f"{', '.join(ROLES)}")
            self.user = user
            self.role = role
        self._changed()
        return role

    def logout(self) -> None:
        """Back to anonymous viewer; gives control back."""
        with self._lock:
            self._drop_control()
            self.user = None
            self.role = "viewer"
        self._changed()

    def take_control(self) -> None:
        """Acquire the control lease for this browser.

        Without a login the session takes the cell's anonymous role first (operator on a local
        pendant cell without users); control needs the operator role.

        Raises:
            Refused: saying what is missing, or who holds control.
        """
        with self._lock:
            if self.user is None:
                self.role = self.anonymous_role()
            if not role_at_least(self.role, "operator"):
                raise Refused(f"take control refused: needs the operator role, this browser "
                              f"has {self.role}; log in as an operator or engineer first")
            client = self._own_client()
            try:
                client.acquire(self.holder)
            except Exception as exc:
                if self.user is None:
                    self._drop_control()
                raise Refused(f"take control refused: {_reason(exc)}") from exc
        self._changed()

    def release_control(self) -> None:
        """Give the lease back; a browser that is not logged in also closes its connection."""
        with self._lock:
            control = self.control
            if control is not None:
                with contextlib.suppress(Exception):
                    control.jog_stop()
                with contextlib.suppress(Exception):
                    control.release()
                if self.user is None:
                    self._drop_control()
        self._changed()

    def _drop_control(self) -> None:
        """Stop a jog, give the lease back, end the login and close the own connection."""
        control, self.control = self.control, None
        if control is None:
            return
        with contextlib.suppress(Exception):
            control.jog_stop()
        with contextlib.suppress(Exception):
            control.release()
        if self.user is not None:
            with contextlib.suppress(Exception):
                control.logout()
        with contextlib.suppress(Exception):
            control.close()

    def close(self) -> None:
        """The browser went away: stop a jog at once, give control back."""
        self.closed = True
        with self._lock:
            self._drop_control()

    def _changed(self) -> None:
        for cb in list(self.listeners):
            try:
                cb()
            except Exception:
                log.exception("session listener failed")

    def describe(self) -> str:
        """``operator 'anna', holds control`` for the status bar."""
        who = f" {self.user!r}" if self.user else (" (local pendant)" if self.role != "viewer"
                                                   else "")
        return f"{self.role}{who}" + (", holds control" if self.holds_lease() else "")


def _reason(exc: BaseException) -> str:
    """The cell's message without the verb prefix of AgebotApiError."""
    text = str(exc)
    verb = getattr(exc, "verb", None)
    if verb and text.startswith(f"{verb}: "):
        text = text[len(verb) + 2:]
    return text


def reason(exc: BaseException) -> str:
    """Readable message of an exception raised by an HMI action."""
    return _reason(exc)


def summary(value: Any, limit: int = 200) -> str:
    """Short text of a value for notifications."""
    text = str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
