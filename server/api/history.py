"""The alarm history and the audit log through the API: ``alarms/history`` and ``audit/list``.

The controller's loop never waits on SQLite: :class:`AlarmRecorder` takes the controller's
events (``alarm``, ``reset``) on the thread that emits them, stamps them with the wall clock
and queues them; a thread of its own writes them to the store in order. A reset's event names
who reset (the caller of ``reset``), so the alarms it acknowledges are exactly those raised
before it.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

from server.api.validate import ApiError, number, show
from server.store import CELL_ACK, Store, StoreError
from server.store.db import MAX_ALARM_TEXT_CHARS, MAX_WHO_CHARS

log = logging.getLogger(__name__)

MAX_LIMIT = 1000
"""Most entries one ``alarms/history`` or ``audit/list`` answers."""
DEFAULT_LIMIT = 100
FLUSH_TIMEOUT_S = 2.0
"""How long a history read waits for the alarms queued before it to be written [s]."""

_Item = tuple[str, float, dict[str, Any]] | threading.Event


class AlarmRecorder:
    """Writes the controller's alarms and resets to the store's alarm history.

    Args:
        store: the cell's store.
        clock: wall clock [Unix s].

    At start, alarms that a previous controller process left active are cleared by the cell
    (:data:`server.store.CELL_ACK`): the alarms of a new controller start empty.
    """

    def __init__(self, store: Store, clock: Any = time.time) -> None:
        self.store = store
        self._clock = clock
        self._queue: queue.SimpleQueue[_Item | None] = queue.SimpleQueue()
        try:
            store.acknowledge_alarms(CELL_ACK)
        except StoreError as exc:
            log.warning("alarms left active by the last controller not cleared: %s", exc)
        self._thread = threading.Thread(target=self._drain, name="agebot-alarm-history",
                                        daemon=True)
        self._thread.start()

    def note(self, event: dict[str, Any]) -> None:
        """Take one controller event (any thread; never blocks): alarms and resets are kept."""
        kind = event.get("kind")
        if kind in ("alarm", "reset"):
            self._queue.put((str(kind), self._clock(), event))

    def flush(self, timeout: float = FLUSH_TIMEOUT_S) -> bool:
        """Wait until the events noted before this call are written; False on timeout."""
        done = threading.Event()
        self._queue.put(done)
        return done.wait(timeout)

    def close(self) -> None:
        """Write what is queued, then stop the thread."""
        self._queue.put(None)
        self._thread.join(timeout=5.0)

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            kind, at, event = item
            try:
                self._write(kind, at, event)
            except (StoreError, TypeError, ValueError) as exc:  # the next ones are kept
                log.warning("alarm history: %s event not recorded: %s", kind, exc)

    def _write(self, kind: str, at: float, event: dict[str, Any]) -> None:
        if kind == "alarm":
            axis = event.get("axis")
            self.store.record_alarm(str(event.get("code", "")),
                                    str(event.get("text", ""))[:MAX_ALARM_TEXT_CHARS],
                                    None if axis is None else str(axis), raised_unix_s=at)
        else:
            by = str(event.get("by") or CELL_ACK)[:MAX_WHO_CHARS]
            self.store.acknowledge_alarms(by, at_unix_s=at)


def limit_field(payload: dict[str, Any]) -> int:
    """``limit``: an integer in 1..:data:`MAX_LIMIT` (default :data:`DEFAULT_LIMIT`)."""
    value = payload.get("limit", DEFAULT_LIMIT)
    if value is None:
        return DEFAULT_LIMIT
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= MAX_LIMIT:
        raise ApiError(f"limit = {show(value)} must be an integer in 1..{MAX_LIMIT}")
    return value


def since_field(payload: dict[str, Any]) -> float | None:
    """``since``: a Unix time [s] >= 0, or None."""
    if payload.get("since") is None:
        return None
    return number(payload, "since", low=0.0, unit="s")


class HistoryVerbs:
    """Handlers of ``alarms/history`` and ``audit/list`` (their roles: service.py)."""

    def __init__(self, store: Store, recorder: AlarmRecorder | None = None) -> None:
        self.store = store
        self.recorder = recorder

    def v_alarms_history(self, payload: dict[str, Any]) -> dict[str, Any]:
        limit, since = limit_field(payload), since_field(payload)
        if self.recorder is not None:  # a reset just answered is in the history
            self.recorder.flush()
        return {"alarms": [a.as_dict() for a in self.store.alarm_history(limit, since)]}

    def v_audit_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        limit, since = limit_field(payload), since_field(payload)
        return {"entries": [e.as_dict() for e in self.store.audit_log(limit, since)]}
