"""Who calls the API and with which role: logins, their tokens and the local pendant.

``login`` checks a user's password against the store and hands out a token; every later call
carries it (``"token"``), as motion calls carry the control lease. A call without a token is
anonymous: on a local pendant cell (an open cell on loopback) that has no users yet it has the
operator role, as a KUKA pendant starts in its operator group; everywhere else it is a viewer.
A token's role is read again from the store at most every :data:`RECHECK_S`, so a user that an
admin removes or demotes loses the old rights within that time.
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from server.roles import ROLES, Role, role_at_least
from server.store import Store

RECHECK_S = 1.0
"""A token's role, and whether the store has users, are read again after this long [s]."""
MAX_TOKENS = 1000
"""Logins kept at most; the oldest is dropped first."""
LOCAL_PENDANT_USER = "local pendant"
"""How an anonymous caller of a local pendant cell is named in replies and the audit log."""


class RoleRefused(PermissionError):
    """A verb was called by a client whose role is below the verb's."""


@dataclass(frozen=True)
class Caller:
    """Who makes a call."""

    user: str | None
    """The logged-in user, or None for an anonymous caller."""
    role: Role
    local_pendant: bool
    """Anonymous caller of a local pendant cell without users (the operator role)."""

    def who(self, client: str) -> str:
        """The name for the audit log: the user, else the client's own name."""
        return self.user or client


@dataclass
class _Login:
    user: str
    role: Role
    checked: float


class Authenticator:
    """Logins and roles of the API's callers (thread-safe).

    Args:
        store: where users and their hashed passwords are.
        local_pendant: the cell is open and listens on loopback only: without users, an
            anonymous caller is an operator.
        clock: monotonic time [s].
    """

    def __init__(self, store: Store, local_pendant: bool,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.store = store
        self.local_pendant = local_pendant
        self._clock = clock
        self._lock = threading.Lock()
        self._logins: dict[str, _Login] = {}
        self._has_users: tuple[float, bool] | None = None

    def login(self, user: str, password: str) -> tuple[str, Role] | None:
        """A new token and the user's role, or None for a wrong name or password."""
        role = self.store.verify_user(user, password)
        if role is None:
            return None
        token = secrets.token_hex(16)
        with self._lock:
            if len(self._logins) >= MAX_TOKENS:
                self._logins.pop(next(iter(self._logins)))
            self._logins[token] = _Login(user, role, self._clock())
        return token, role

    def logout(self, token: str | None) -> str | None:
        """End a login; returns its user (None if the token was not a login)."""
        with self._lock:
            login = self._logins.pop(token, None) if token else None
        return None if login is None else login.user

    def logout_user(self, user: str) -> None:
        """End every login of ``user`` (removed, or its password changed)."""
        with self._lock:
            for token in [t for t, login in self._logins.items() if login.user == user]:
                del self._logins[token]

    def anonymous_role(self) -> Role:
        """The role of a call without a token."""
        if not self.local_pendant:
            return "viewer"
        now = self._clock()
        cached = self._has_users
        if cached is None or now - cached[0] > RECHECK_S:
            cached = (now, self.store.has_users())
            self._has_users = cached
        return "viewer" if cached[1] else "operator"

    def caller(self, token: str | None) -> Caller:
        """Who calls with ``token`` (None or an unknown token: anonymous).

        Raises:
            RoleRefused: the token is not (or no longer) a login: its user was removed, or
                the controller restarted since.
        """
        if not token:
            role = self.anonymous_role()
            return Caller(None, role, role == "operator")
        with self._lock:
            login = self._logins.get(token)
        if login is None:
            raise RoleRefused("token is not a current login (the controller restarted, the "
                              "user logged out or was removed): log in again")
        now = self._clock()
        if now - login.checked > RECHECK_S:
            current = self.store.user_role(login.user)
            if current is None:
                self.logout(token)
                raise RoleRefused(f"user {login.user!r} no longer exists: log in again")
            login.role, login.checked = current, now
        return Caller(login.user, login.role, False)

    def require(self, verb: str, needed: Role, token: str | None) -> Caller:
        """The caller, if its role is at least ``needed``.

        A verb open to every role (reads, ``stop``, ``estop``) never fails on its token: with
        a token that is no login any more it is served as an anonymous call, so that a script
        whose login ended still stops the robot.

        Raises:
            RoleRefused: naming the verb, the role needed and the role held.
        """
        try:
            caller = self.caller(token)
        except RoleRefused:
            if needed != "viewer":
                raise
            caller = self.caller(None)
        if not role_at_least(caller.role, needed):
            held = f"{caller.role} ({caller.user!r})" if caller.user else \
                f"{caller.role} (not logged in)"
            raise RoleRefused(f"{verb} refused: needs the {needed} role, this client has "
                              f"{held}; log in as {_article(needed)} {needed} or higher")
        return caller


def _article(role: str) -> str:
    return "an" if role[0] in "aeiou" else "a"


__all__ = ["ROLES", "Authenticator", "Caller", "RoleRefused"]
