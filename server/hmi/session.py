"""One browser's session: its role, its login and its control lease.

Every panel callback runs server-side and goes through :meth:`Session.require`, which checks the
session's role and, for anything that moves the robot, that this session holds the control
lease (DESIGN.md section 4). A forged GUI message from a viewer therefore reaches
:meth:`require` and stops there. Roles, from least to most privileged:

- ``viewer`` (default): watches, previews, downloads traces, may press E-STOP;
- ``operator``: jogs, moves, runs recipes, enables and resets;
- ``engineer``: also teaches points, uploads recipes and commissions the drives.
"""

from __future__ import annotations

import contextlib
import logging
import secrets
import threading
from collections.abc import Callable
from typing import Any

from server.hmi.link import CellClient, CellLink

log = logging.getLogger(__name__)

ROLES: tuple[str, ...] = ("viewer", "operator", "engineer")
"""HMI roles, from least to most privileged."""


class Refused(Exception):
    """An HMI action is not allowed for this session; the message says why."""


def role_at_least(role: str, needed: str) -> bool:
    """True if ``role`` grants what ``needed`` grants."""
    return ROLES.index(role) >= ROLES.index(needed)


class Session:
    """Role, user and control lease of one browser tab.

    Args:
        link: the shared cell link.
        client_id: viser client id.
        local_pendant: True when this HMI serves loopback only: with no users configured,
            ``Take control`` grants the operator role as a local pendant would.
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
    def users_configured(self) -> bool:
        """Whether HMI users exist in the store (``users/exists``).

        When the cell cannot tell (no connection, or an API without that verb), the answer is
        True: control then needs a login, never the anonymous local-pendant shortcut.
        """
        client = self.link.client
        if client is None:
            return True
        try:
            reply = client.call("users/exists")
        except Exception:
            return True
        return bool(reply.get("exists", True))

    def login(self, user: str, password: str) -> str:
        """Check the credentials with the cell; the session takes the returned role.

        Raises:
            Refused: on wrong credentials or no connection.
        """
        client = self.link.client
        if client is None:
            raise Refused("login: no connection to the controller")
        user = user.strip()
        if not user:
            raise Refused("login: the user name is empty")
        try:
            reply = client.login(user, password)
        except Exception as exc:
            raise Refused(f"login as {user!r} failed: {_reason(exc)}") from exc
        role = str(reply.get("role", "viewer"))
        if role not in ROLES:
            raise Refused(f"login: the cell answered role = {role!r}, expected one of "
                          f"{', '.join(ROLES)}")
        with self._lock:
            self.user = user
            self.role = role
        self._changed()
        return role

    def logout(self) -> None:
        """Back to viewer; gives control back."""
        self.release_control()
        with self._lock:
            self.user = None
            self.role = "viewer"
        self._changed()

    def take_control(self) -> None:
        """Acquire the control lease for this browser.

        A viewer on a local pendant (loopback, no users configured) becomes operator;
        otherwise control needs a login with the operator or engineer role.

        Raises:
            Refused: saying what is missing, or who holds control.
        """
        with self._lock:
            if self.role == "viewer":
                if self.local_pendant and not self.users_configured():
                    self.role = "operator"
                    self.user = self.user or "local pendant"
                else:
                    raise Refused("take control refused: log in as operator or engineer first")
            if self.control is None:
                try:
                    self.control = self.link.open_client(self.holder)
                except Exception as exc:
                    raise Refused(f"take control: cannot reach the cell ({exc})") from exc
            try:
                self.control.acquire(self.holder)
            except Exception as exc:
                self._drop_control()
                raise Refused(f"take control refused: {_reason(exc)}") from exc
        self._changed()

    def release_control(self) -> None:
        """Give the lease back and close this session's own connection."""
        with self._lock:
            self._drop_control()
        self._changed()

    def _drop_control(self) -> None:
        control, self.control = self.control, None
        if control is None:
            return
        with contextlib.suppress(Exception):
            control.jog_stop()
        with contextlib.suppress(Exception):
            control.release()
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
        who = f" {self.user!r}" if self.user else ""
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
