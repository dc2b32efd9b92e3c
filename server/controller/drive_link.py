"""The controller's side of the drive bus: setpoint frames out, actuals and liveliness in."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import zenoh

from agebot_core.params import AXIS_NAMES
from server.bus import codecs, keys

ACTUAL_QUEUE = 4096
"""Actuals the channel holds between two polls (7 drives x 62.5 Hz: 4 ms brings 1-2)."""
POLL_PERIOD_S = 0.002
"""How often :meth:`DriveLink.wait_until` takes in actuals itself while it waits [s]."""


class AxisView(Protocol):
    """What the controller reads of one drive, whichever bus carries it."""

    axis: str
    actual: codecs.DriveActual | None
    received: float
    alive: bool
    losses: int
    """Times the drive's liveliness went (latched)."""
    losses_seen: int
    """``losses`` when the controller last handled one."""

    @property
    def frame_seq(self) -> int: ...

    def control_pending(self, now: float, within: float = 0.25) -> bool: ...


class DriveBus(Protocol):
    """The drive bus as the controller uses it: :class:`DriveLink` over Zenoh, or
    :class:`~server.drives.inproc.InProcessDrives` (virtual time, in process)."""

    index: dict[str, int]

    @property
    def links(self) -> Sequence[AxisView]: ...

    def poll(self) -> int: ...

    def send_frame(self, seq: int, first_sample: int, t_ns: int, samples: np.ndarray) -> None: ...

    def send_control(self, controlword: int | None = None, axes: list[int] | None = None,
                     injection: codecs.Injection = codecs.Injection.NONE, value: float = 0.0,
                     clear: bool = False) -> int: ...

    def wait_frame(self, seq: int, timeout: float) -> bool: ...

    def wait_control(self, seq: int, axes: list[int] | None, timeout: float) -> bool: ...

    def wait_until(self, predicate: Any, timeout: float) -> bool: ...

    def close(self) -> None: ...


@dataclass
class AxisLink:
    """What the controller knows of one drive."""

    axis: str
    actual: codecs.DriveActual | None = None
    received: float = 0.0
    """Monotonic time the last actual arrived [s] (0: never)."""
    alive: bool = False
    """Liveliness token present."""
    losses: int = 0
    """Times the token went (DELETE samples). Latched: a token that goes and comes back
    between two supervision passes (a cut link whose client reconnects in a few ms) is a loss
    too, which ``alive`` alone would not show."""
    losses_seen: int = 0
    """``losses`` when the controller last handled one."""
    decode_errors: int = 0
    frame_seq: int = -1
    """Seq of the last setpoint frame this drive answered (virtual time)."""
    control_sent: int = 0
    """Seq of the last control message sent to this drive."""
    control_sent_at: float = 0.0
    """Monotonic time that message was sent [s]."""

    def control_pending(self, now: float, within: float = 0.25) -> bool:
        """The drive has not yet echoed the control message sent less than ``within`` s ago.

        Its reported state is then stale (a fault it had before a fault reset, say).
        """
        if self.actual is None or now - self.control_sent_at > within:
            return False
        behind = (self.control_sent - self.actual.control_seq) & 0xFFFFFFFF
        return 0 < behind < 0x80000000


class DriveLink:
    """Publishers and subscribers of the seven drives of one robot."""

    def __init__(self, session: zenoh.Session, robot_id: str,
                 axes: tuple[str, ...] = AXIS_NAMES, lockstep: bool = False) -> None:
        self.axes = axes
        self.index = {axis: i for i, axis in enumerate(axes)}
        self.links = [AxisLink(axis) for axis in axes]
        self._axis_by_key: dict[str, int | None] = {}
        self._cond = threading.Condition()
        # In lockstep (virtual time) never dropped, since the controller waits for the answer
        # to every frame; in real time a frame that cannot go now is stale. Not express: the
        # seven frames of a cycle travel in one batch (one write instead of seven, and no
        # queue overflow; an express message takes a batch of its own).
        congestion = (zenoh.CongestionControl.BLOCK if lockstep
                      else zenoh.CongestionControl.DROP)
        self._setpoint = [session.declare_publisher(keys.drive_setpoint_key(robot_id, a),
                                                    express=lockstep,
                                                    congestion_control=congestion)
                          for a in axes]
        self._control = [session.declare_publisher(keys.drive_control_key(robot_id, a),
                                                   express=lockstep,
                                                   congestion_control=congestion)
                         for a in axes]
        self._control_seq = 0
        # In real time the loop thread takes the actuals out of a channel (:meth:`poll`) once
        # per wake-up: a Python callback per actual (1,750 a second) made Zenoh's threads
        # contend for the GIL with the loop, which then sent its frames milliseconds late.
        # In lockstep the answers are awaited, so a callback hands them over at once.
        self._actuals: Any = None
        actual_sub: Any
        if lockstep:
            actual_sub = session.declare_subscriber(keys.drives_actual_wildcard(robot_id),
                                                    self._on_actual)
        else:
            actual_sub = session.declare_subscriber(keys.drives_actual_wildcard(robot_id),
                                                    zenoh.handlers.FifoChannel(ACTUAL_QUEUE))
            self._actuals = actual_sub
        self._subscribers = [
            actual_sub,
            session.liveliness().declare_subscriber(keys.drives_alive_wildcard(robot_id),
                                                    self._on_alive, history=True),
        ]

    def close(self) -> None:
        """Undeclare everything."""
        for sub in self._subscribers:
            sub.undeclare()
        for pub in self._setpoint + self._control:
            pub.undeclare()

    def _axis_of(self, key: str) -> int | None:
        known = self._axis_by_key.get(key, -1)  # each key parsed once (every actual asks)
        if known != -1:
            return known
        try:
            _, axis, _ = keys.parse_drive_key(key)
        except ValueError:
            return None
        i = self.index.get(axis)
        if len(self._axis_by_key) < 64:
            self._axis_by_key[key] = i
        return i

    def _on_actual(self, sample: zenoh.Sample) -> None:
        with self._cond:
            if self._take_actual(sample, time.monotonic()):
                self._cond.notify_all()

    def _take_actual(self, sample: zenoh.Sample, now: float) -> bool:
        """Store one actual (caller holds the lock); False if it was not a drive's."""
        i = self._axis_of(str(sample.key_expr))
        if i is None:
            return False
        link = self.links[i]
        try:
            actual = codecs.decode_actual(sample.payload.to_bytes())
        except codecs.CodecError:
            link.decode_errors += 1
            return False
        link.actual = actual
        link.received = now
        if actual.reason == codecs.ActualReason.FRAME:
            link.frame_seq = actual.seq
        link.alive = True
        return True

    def poll(self) -> int:
        """Take in the actuals that arrived since the last call (real time); returns how many.

        In lockstep the callback has already taken them: nothing to do.
        """
        if self._actuals is None:
            return 0
        taken = 0
        now = time.monotonic()
        with self._cond:
            while (sample := self._actuals.try_recv()) is not None:
                taken += self._take_actual(sample, now)
            if taken:
                self._cond.notify_all()
        return taken

    def _on_alive(self, sample: zenoh.Sample) -> None:
        i = self._axis_of(str(sample.key_expr))
        if i is None:
            return
        with self._cond:
            link = self.links[i]
            was_alive = link.alive
            link.alive = sample.kind == zenoh.SampleKind.PUT
            if was_alive and not link.alive:  # a duplicate DELETE is no second loss
                link.losses += 1
            self._cond.notify_all()

    def send_frame(self, seq: int, first_sample: int, t_ns: int, samples: np.ndarray,
                   flags: int = 0) -> None:
        """Send one frame to every drive; ``samples`` has shape (n, 7, 3) [SI].

        ``t_ns`` is the due time of the first sample: monotonic [ns] with
        ``codecs.SETPOINT_MONOTONIC`` in ``flags`` (real time), else virtual.
        """
        payloads = codecs.encode_setpoints(seq, first_sample, t_ns, samples, flags=flags)
        for pub, payload in zip(self._setpoint, payloads, strict=True):
            pub.put(payload)

    def send_control(self, controlword: int | None = None, axes: list[int] | None = None,
                     injection: codecs.Injection = codecs.Injection.NONE, value: float = 0.0,
                     clear: bool = False) -> int:
        """Send a control message to ``axes`` (all by default); returns its seq."""
        self._control_seq += 1
        msg = codecs.encode_control(codecs.ControlMessage(self._control_seq, controlword,
                                                          injection, value, clear))
        now = time.monotonic()
        for i in range(len(self.axes)) if axes is None else axes:
            self.links[i].control_sent = self._control_seq
            self.links[i].control_sent_at = now
            self._control[i].put(msg)
        return self._control_seq

    def wait_frame(self, seq: int, timeout: float) -> bool:
        """Wait until every drive has answered setpoint frame ``seq`` (virtual time)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if all(lk.frame_seq == seq for lk in self.links):
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._cond.wait(remaining):
                    return False

    def wait_control(self, seq: int, axes: list[int] | None, timeout: float) -> bool:
        """Wait until ``axes`` (all by default) have applied control message ``seq``."""
        chosen = [self.links[i] for i in (range(len(self.links)) if axes is None else axes)]
        return self.wait_until(lambda _links: all(
            lk.actual is not None and lk.actual.control_seq == seq for lk in chosen if lk.alive),
            timeout)

    def wait_until(self, predicate: object, timeout: float) -> bool:
        """Wait until ``predicate(links)`` is true (re-checked on every actual)."""
        deadline = time.monotonic() + timeout
        step = 0.05 if self._actuals is None else POLL_PERIOD_S
        while True:
            self.poll()
            with self._cond:
                if predicate(self.links):  # type: ignore[operator]
                    return True
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                self._cond.wait(min(remaining, step))
