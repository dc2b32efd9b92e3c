"""The HMI's link to the cell: one shared read-only API client, state cache and history.

The HMI is a client of the public Zenoh API (docs/architecture.md): it uses
:class:`server.client.Agebot` like any script. :class:`CellLink` keeps one shared connection for
watching (state, events) and read-only queries, and survives a cell that does not answer: it
shows "no connection to the controller" and retries. Each browser that takes control gets its
own client (and lease) from :meth:`CellLink.open_client`.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol

import numpy as np

log = logging.getLogger(__name__)

STALE_S = 1.0
"""No state publication for this long means no connection to the controller [s]."""
RECONNECT_S = 1.0
"""Pause between two connection attempts [s]."""
REOPEN_AFTER_S = 5.0
"""A session that gets no state for this long is closed and opened again [s]."""
HISTORY_S = 120.0
"""Length of the plot history [s] (at up to 100 Hz)."""


class CellClient(Protocol):
    """The part of :class:`server.client.Agebot` the HMI uses (mm, deg, s)."""

    name: str

    def close(self) -> None: ...
    def call(self, verb: str, **payload: Any) -> dict[str, Any]: ...
    def state(self) -> dict[str, Any]: ...
    def subscribe_state(self, callback: Callable[[dict[str, Any]], None]) -> Any: ...
    def subscribe_events(self, callback: Callable[[dict[str, Any]], None]) -> Any: ...
    def acquire(self, holder: str | None = None) -> dict[str, Any]: ...
    def release(self) -> None: ...
    def enable(self) -> dict[str, Any]: ...
    def disable(self) -> dict[str, Any]: ...
    def reset(self) -> dict[str, Any]: ...
    def stop(self) -> dict[str, Any]: ...
    def estop(self) -> dict[str, Any]: ...
    def set_override(self, percent: float) -> dict[str, Any]: ...
    def set_mode(self, mode: str) -> dict[str, Any]: ...
    def jog_renew(self, axis: str, velocity: float, frame: str = "ACS",
                  pcs: str | None = None) -> dict[str, Any]: ...
    def jog_stop(self) -> dict[str, Any]: ...
    def jog_step(self, axis: str, step: float, frame: str = "ACS", pcs: str | None = None,
                 wait: bool = False) -> dict[str, Any]: ...
    def move_ptp(self, target: Any, frame: str = "ACS", pcs: str | None = None,
                 speed: float = 0.5, wait: bool = True) -> dict[str, Any]: ...
    def move_lin(self, target: Any, frame: str = "MCS", pcs: str | None = None,
                 speed: float = 100.0, wait: bool = True) -> dict[str, Any]: ...
    def save_point(self, name: str, frame: str = "MCS", pcs: str | None = None
                   ) -> dict[str, Any]: ...
    def list_points(self) -> list[dict[str, Any]]: ...
    def delete_point(self, name: str) -> dict[str, Any]: ...
    def rename_point(self, old: str, new: str) -> dict[str, Any]: ...
    def upload_recipe(self, text: str) -> dict[str, Any]: ...
    def check_recipe(self, text: str) -> dict[str, Any]: ...
    def list_recipes(self) -> list[dict[str, Any]]: ...
    def recipe_runs(self) -> list[dict[str, Any]]: ...
    def run_trace(self, run_id: int, points: int = 1000) -> dict[str, Any]: ...
    def preview_recipe(self, name: str) -> dict[str, Any]: ...
    def run_recipe(self, name: str, step_mode: bool = False, wait: bool = False
                   ) -> dict[str, Any]: ...
    def pause(self) -> dict[str, Any]: ...
    def resume(self) -> dict[str, Any]: ...
    def abort(self) -> dict[str, Any]: ...
    def step(self) -> dict[str, Any]: ...
    def login(self, user: str, password: str) -> dict[str, Any]: ...
    def logout(self) -> dict[str, Any]: ...
    def drives_restart(self, axis: str) -> dict[str, Any]: ...
    def inject_fault(self, axis: str, fault: str) -> dict[str, Any]: ...
    def trace_csv(self) -> str: ...


ClientFactory = Callable[[str], CellClient]
"""``factory(name)`` opens a new client connection shown as ``name``; raises if it cannot."""


def agebot_factory(connect: str, robot_id: str, timeout: float = 10.0, user: str | None = None,
                   password: str | None = None) -> ClientFactory:
    """Factory of :class:`server.client.Agebot` connections to ``connect`` / ``robot_id``.

    Args:
        connect: Zenoh endpoint of a router of the cell.
        robot_id: which robot.
        timeout: reply timeout of each API call [s].
        user: Zenoh user of the HMI when the cell runs ``--secure``.
        password: its password.
    """

    def open_client(name: str) -> CellClient:
        from server.client import Agebot  # the cell's public client; imported when used

        return Agebot(connect=connect, robot_id=robot_id, name=name, user=user,
                      password=password, timeout=timeout)

    return open_client


# Columns of the history ring buffer.
H_T = 0
H_POS = slice(1, 8)
H_CMD = slice(8, 15)
H_VEL = slice(15, 22)
H_FERR = slice(22, 29)
H_FWIN = slice(29, 36)
H_CUR = slice(36, 43)
H_TCP = slice(43, 46)
H_COLS = 46


class History:
    """Ring buffer of state samples for the plots (mm, deg, s as published)."""

    def __init__(self, capacity: int = int(HISTORY_S * 100)) -> None:
        self._data = np.full((capacity, H_COLS), np.nan)
        self._n = 0
        self._i = 0
        self._lock = threading.Lock()

    def append(self, state: Mapping[str, Any]) -> None:
        """Add one state publication (ignored if it lacks the joints)."""
        row = np.full(H_COLS, np.nan)
        try:
            row[H_T] = float(state["t"])
            row[H_POS] = state["joints"]
            row[H_CMD] = state.get("joints_cmd", state["joints"])
            row[H_VEL] = state.get("joint_velocities", [np.nan] * 7)
            drives = list(state.get("drives") or [])
            if len(drives) == 7:
                row[H_FERR] = [float(d.get("following_error") or 0.0) for d in drives]
                row[H_FWIN] = [float(d.get("following_window") or np.nan) for d in drives]
                row[H_CUR] = [float(d.get("current") or 0.0) for d in drives]
            tcp = (state.get("tcp") or {}).get("position")
            if tcp is not None:
                row[H_TCP] = tcp
        except (KeyError, TypeError, ValueError):
            return
        with self._lock:
            self._data[self._i] = row
            self._i = (self._i + 1) % len(self._data)
            self._n = min(self._n + 1, len(self._data))

    def window(self, seconds: float) -> np.ndarray:
        """Samples of the last ``seconds`` of state time, oldest first, shape (n, H_COLS)."""
        with self._lock:
            if self._n < len(self._data):
                rows = self._data[: self._n].copy()
            else:
                rows = np.concatenate([self._data[self._i:], self._data[: self._i]])
        if len(rows) == 0:
            return rows
        return rows[rows[:, H_T] >= rows[-1, H_T] - seconds]

    def clear(self) -> None:
        """Forget every sample."""
        with self._lock:
            self._n = 0
            self._i = 0


class CellLink:
    """Shared connection to the cell with reconnection, latest state, events and history.

    Args:
        factory: opens client connections (see :func:`agebot_factory`).
        name: name of the shared (watching) connection.
    """

    def __init__(self, factory: ClientFactory, name: str = "hmi") -> None:
        self._factory = factory
        self.name = name
        self.client: CellClient | None = None
        self._subs: list[Any] = []
        self._lock = threading.Lock()
        self._state: dict[str, Any] | None = None
        self._state_seq = 0
        self._state_rx = 0.0
        self._opened = 0.0
        self.history = History()
        self.error: str = "not connected yet"
        """Why there is no connection (shown to the operator)."""
        self._event_listeners: list[Callable[[dict[str, Any]], None]] = []
        self._state_listeners: list[Callable[[dict[str, Any]], None]] = []
        self.received = 0
        """State publications received."""

    # -- state ----------------------------------------------------------------------------
    def latest(self) -> tuple[int, dict[str, Any] | None]:
        """``(sequence number, state)`` of the latest publication (None before the first)."""
        with self._lock:
            return self._state_seq, self._state

    @property
    def connected(self) -> bool:
        """True while state publications arrive."""
        return self.client is not None and time.monotonic() - self._state_rx < STALE_S

    def on_event(self, callback: Callable[[dict[str, Any]], None]) -> None:
        """Call ``callback(event)`` for every event of the cell (on a Zenoh thread)."""
        self._event_listeners.append(callback)

    def on_state(self, callback: Callable[[dict[str, Any]], None]) -> None:
        """Call ``callback(state)`` for every state publication (on a Zenoh thread; be quick)."""
        self._state_listeners.append(callback)

    def _got_state(self, state: dict[str, Any]) -> None:
        if not isinstance(state, dict) or "joints" not in state:
            return
        with self._lock:
            self._state = state
            self._state_seq += 1
            self._state_rx = time.monotonic()
        self.received += 1
        self.history.append(state)
        for cb in self._state_listeners:
            try:
                cb(state)
            except Exception:  # a listener must not break the subscription
                log.exception("state listener failed")

    def _got_event(self, event: dict[str, Any]) -> None:
        for cb in self._event_listeners:
            try:
                cb(event)
            except Exception:
                log.exception("event listener failed")

    # -- connection -----------------------------------------------------------------------
    def open_client(self, name: str) -> CellClient:
        """A new connection of its own (e.g. for a browser that takes control)."""
        return self._factory(name)

    def _close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):
                sub.close()
        self._subs = []
        client, self.client = self.client, None
        if client is not None:
            with contextlib.suppress(Exception):
                client.close()

    def _open(self) -> None:
        client = self._factory(self.name)
        try:
            self._subs = [client.subscribe_state(self._got_state),
                          client.subscribe_events(self._got_event)]
        except Exception:
            with contextlib.suppress(Exception):
                client.close()
            raise
        self.client = client
        self._opened = time.monotonic()
        try:  # first state at once rather than at the next publication
            self._got_state(client.state())
        except Exception as exc:
            self.error = f"the controller does not answer ({exc})"

    def step(self) -> None:
        """One supervision step: connect if needed, reopen a session that went silent."""
        now = time.monotonic()
        if self.client is None:
            try:
                self._open()
            except Exception as exc:
                self.error = f"cannot reach the cell router ({type(exc).__name__}: {exc})"
                return
        if now - self._state_rx < STALE_S:
            self.error = ""
            return
        if not self.error:
            self.error = "no state publication from the controller"
        if now - max(self._state_rx, self._opened) > REOPEN_AFTER_S:
            self._close()

    def run(self, stop: threading.Event) -> None:
        """Supervise the connection until ``stop`` is set."""
        while not stop.is_set():
            self.step()
            stop.wait(RECONNECT_S if self.client is None else 0.2)
        self._close()

    def close(self) -> None:
        """Close the shared connection."""
        self._close()
