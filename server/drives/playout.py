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
        self._buf: dict[int, tuple[int, np.ndarray]] = {}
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
        if frame.flags & SETPOINT_MONOTONIC:
            self._timestamped = True
            first_tick = math.ceil((frame.t_ns - self.t0_ns) / SAMPLE_PERIOD_NS)
        else:
            if self.offset is None:
                self.offset = clock + self.delay - frame.first_sample
                self._missing_run = 0
            first_tick = frame.first_sample + self.offset
        for m in range(frame.samples.shape[0]):
            tick = first_tick + m
            if tick < clock:
                self.late += 1
            elif tick - clock > MAX_AHEAD:
                self.refused += 1
            else:
                self._buf[tick] = (frame.first_sample + m, frame.samples[m])

    def take(self, count: int, clock: int) -> tuple[np.ndarray, np.ndarray]:
        """The samples of ticks ``clock .. clock+count-1``: values (count, 3), present (count,)."""
        samples = np.zeros((count, 3))
        present = np.zeros(count, dtype=bool)
        if not self._buf and self.offset is None:
            return samples, present
        for m in range(count):
            entry = self._buf.pop(clock + m, None)
            if entry is None:
                if self.last_index >= 0:
                    self.last_index += 1
                if self.offset is not None:
                    self._missing_run += 1
                    if self._missing_run >= self.idle_after:
                        self.offset = None  # the stream is over: forget what it left
                        self._buf.clear()
            else:
                self.last_index, samples[m] = entry
                present[m] = True
                self._missing_run = 0
        return samples, present
