"""The control lease: one client at a time may move the robot (like ABB's mastership)."""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

LEASE_TTL_S = 1.0
"""A lease not renewed for this long expires [s]; the holder's motion is then stopped."""


@dataclass(frozen=True)
class LeaseInfo:
    """Who holds control."""

    holder: str
    token: str
    acquired: float
    """Monotonic time of acquisition [s]."""


class ControlLease:
    """Thread-safe lease with expiry; ``on_expire(holder)`` runs when a lease times out."""

    def __init__(self, ttl: float = LEASE_TTL_S, clock: Callable[[], float] = time.monotonic,
                 on_expire: Callable[[str], None] | None = None) -> None:
        self.ttl = ttl
        self._clock = clock
        self._on_expire = on_expire
        self._lock = threading.Lock()
        self._info: LeaseInfo | None = None
        self._deadline = 0.0

    def holder(self) -> str | None:
        """The current holder's name, or None."""
        self.expire_if_due()
        info = self._info
        return None if info is None else info.holder

    def acquire(self, holder: str, token: str | None = None) -> LeaseInfo:
        """Take control for ``holder``; refused while another client holds it.

        Re-acquiring with the current token (or by the same holder name) renews the lease.

        Raises:
            PermissionError: naming the current holder.
        """
        self.expire_if_due()
        with self._lock:
            info = self._info
            if info is not None and info.token != token and info.holder != holder:
                raise PermissionError(f"control is held by {info.holder!r}; it must release it "
                                      "first (or let its lease expire)")
            if info is None or (info.token != token and info.holder != holder):
                info = LeaseInfo(holder, secrets.token_hex(12), self._clock())
            elif info.holder != holder:
                info = LeaseInfo(holder, info.token, info.acquired)
            self._info = info
            self._deadline = self._clock() + self.ttl
            return info

    def check(self, token: str | None, action: str) -> str:
        """Return the holder if ``token`` is the current lease; renews it.

        Raises:
            PermissionError: naming the holder (or saying that nobody holds control).
        """
        self.expire_if_due()
        with self._lock:
            info = self._info
            if info is None:
                raise PermissionError(f"{action} needs the control lease: nobody holds it; "
                                      "call control/acquire first")
            if token != info.token:
                raise PermissionError(f"{action} refused: control is held by {info.holder!r}")
            self._deadline = self._clock() + self.ttl
            return info.holder

    def release(self, token: str | None) -> str:
        """Give the lease back; returns the former holder.

        Raises:
            PermissionError: when ``token`` is not the current lease.
        """
        with self._lock:
            info = self._info
            if info is None:
                raise PermissionError("control/release: nobody holds control")
            if token != info.token:
                raise PermissionError(f"control/release refused: control is held by "
                                      f"{info.holder!r}")
            self._info = None
            return info.holder

    def expire_if_due(self) -> None:
        """Drop an expired lease and report it through ``on_expire``."""
        expired = None
        with self._lock:
            if self._info is not None and self._clock() > self._deadline:
                expired = self._info.holder
                self._info = None
        if expired is not None and self._on_expire is not None:
            self._on_expire(expired)
