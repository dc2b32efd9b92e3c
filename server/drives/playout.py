"""Jitter buffer of a real-time drive: streamed samples played out on the drive's own clock.

The drive counts its clock in 0.5 ms ticks from its start (tick c is due at
``t0 + c x 0.5 ms`` of its monotonic clock) and plays, at each wake-up, every tick that has
come due. Each sample of a frame is assigned a tick:

- **timestamped** frames (flag ``SETPOINT_MONOTONIC``: ``t_ns`` is the controller's
  CLOCK_MONOTONIC due time, same host): the first tick at or after the sample's due time. The
  controller's look-ahead is then the drive's slack, and a restarted controller just works.
- other frames: the first frame of a stream anchors it, its first sample plays ``delay``
  ticks after its arrival and each following sample one tick later (as distributed clocks do
  on EtherCAT). After ``idle_after`` missing ticks in a row the stream is over and the next
  frame anchors a new one. The slack is ``delay`` plus whatever look-ahead that first frame
  carried.

A sample that is not in the buffer when its tick comes is missing (an underrun, which the
drive counts in Operation enabled); one that arrives after its tick is late and dropped.
Frames may overlap: a later copy of a sample replaces an earlier one until it is played.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import repeat

import numpy as np

from server.bus.codecs import SAMPLE_PERIOD_NS, SETPOINT_MONOTONIC, SetpointFrame

MAX_AHEAD = 4000
"""Samples further ahead than this (2 s) are refused, so the buffer stays small."""


class Playout:
    """Samples by drive tick, taken out in order."""

    def __init__(self, delay: int, idle_after: int, t0_ns: int = 0) -> None:
        """Args: ``delay`` ticks from arrival to play-out of an untimestamped stream's first
        sample; ``idle_after`` missing ticks end such a stream; ``t0_ns`` is the monotonic
        time of tick 0 [ns]."""
        if delay < 0 or idle_after < 1:
            raise ValueError(f"delay = {delay} must be >= 0 and idle_after = {idle_after} >= 1")
        self.delay = delay
        self.idle_after = idle_after
        self.t0_ns = t0_ns
        self.offset: int | None = None
        """Untimestamped stream: drive tick minus stream index while anchored."""
        self._buf: dict[int, tuple[int, float, float, float]] = {}
        """Tick -> (stream index, position, velocity, acceleration)."""
        self.late = 0
        """Samples that came after their tick (dropped), cumulative."""
        self.refused = 0
        """Samples more than :data:`MAX_AHEAD` ahead (dropped), cumulative."""
        self.last_index = -1
        """Stream index of the sample played last (-1 before any)."""
        self._missing_run = 0
        self._timestamped = False

    @property
    def anchored(self) -> bool:
        """True while a stream is being played."""
        return self.offset is not None or (self._timestamped and bool(self._buf))

    def put(self, frame: SetpointFrame, clock: int) -> None:
        """Store a frame that arrived while ``clock`` is the next tick to play."""
        self.put_values(frame.first_sample, frame.t_ns, frame.flags,
                        frame.samples.ravel().tolist(), clock)

    def put_values(self, first_sample: int, t_ns: int, flags: int, values: Sequence[float],
                   clock: int) -> None:
        """:meth:`put` of a frame given by its header fields and its 3 n sample values in frame
        order (:func:`~server.bus.codecs.decode_setpoint_values`)."""
        if flags & SETPOINT_MONOTONIC:
            self._timestamped = True
            first_tick = math.ceil((t_ns - self.t0_ns) / SAMPLE_PERIOD_NS)
        else:
            if self.offset is None:
                self.offset = clock + self.delay - first_sample
                self._missing_run = 0
            first_tick = first_sample + self.offset
        n = len(values) // 3
        buf = self._buf
        if clock <= first_tick and first_tick + n - 1 - clock <= MAX_AHEAD:  # the common case
            rows = iter(values)
            buf.update(zip(range(first_tick, first_tick + n),
                           zip(range(first_sample, first_sample + n), rows, rows, rows,
                               strict=True), strict=True))
            return
        for m in range(n):
            tick = first_tick + m
            if tick < clock:
                self.late += 1
            elif tick - clock > MAX_AHEAD:
                self.refused += 1
            else:
                pos, vel, acc = values[3 * m:3 * m + 3]
                buf[tick] = (first_sample + m, pos, vel, acc)

    def take(self, count: int, clock: int) -> tuple[np.ndarray, np.ndarray]:
        """The samples of ticks ``clock .. clock+count-1``: values (count, 3), present (count,)."""
        values, present = self.take_values(count, clock)
        return values, np.ones(count, dtype=bool) if present is None else present

    def take_values(self, count: int, clock: int) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`take`, with ``present`` None when every sample is there (the common case,
        which then costs no array of flags, nor a test of them in
        :meth:`~server.drives.drive.Drive.advance`)."""
        if not self._buf and self.offset is None:
            return np.zeros((count, 3)), np.zeros(count, dtype=bool)
        # C-level loops and one conversion: at this size the interpreter's and numpy's
        # per-call costs are the whole cost
        entries = list(map(self._buf.pop, range(clock, clock + count), repeat(None, count)))
        last = entries[-1] if count else None
        if last is not None and None not in entries:
            self.last_index = last[0]
            self._missing_run = 0
            return np.array(entries, dtype=float)[:, 1:], None
        present = np.zeros(count, dtype=bool)
        over = False
        for m, entry in enumerate(entries):
            if entry is None or over:
                entries[m] = _NONE
                if self.last_index >= 0:
                    self.last_index += 1
                if self.offset is not None:
                    self._missing_run += 1
                    if self._missing_run >= self.idle_after:
                        self.offset = None  # the stream is over: forget what it left
                        self._buf.clear()
                        over = True  # (the rest of these ticks included)
            else:
                self.last_index = entry[0]
                present[m] = True
                self._missing_run = 0
        return np.array(entries, dtype=float).reshape(count, 4)[:, 1:], present


_NONE = (-1, 0.0, 0.0, 0.0)
"""Entry of a missing sample."""
