"""Monitoring inside the drive: following error, overcurrent, position limits, encoder link.

The monitor looks at the per-sample results of the model (:class:`~server.drives.model.Trace`)
and returns the first sample at which a fault trips, with its code and a message that names
the axis, the value and the limit. Counters (following-error time, encoder stand-still) carry
over between chunks. The setpoint watchdog and the controller's liveliness are watched by
:class:`~server.drives.drive.Drive`, which owns the setpoint stream.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from server.bus.codecs import FaultCode
from server.drives.model import Trace
from server.drives.params import SAMPLE_PERIOD, DriveParams


class Reaction(Enum):
    """What the drive does on a fault (the CiA 402 fault reaction)."""

    QUICK_STOP = "quick_stop"
    """Ramp the demand to standstill with the quick-stop ramp, then Fault."""
    DISABLE = "disable"
    """Switch the power stage off at once (the brake holds), then Fault."""


REACTIONS: dict[FaultCode, Reaction] = {
    FaultCode.OVERCURRENT: Reaction.DISABLE,
    FaultCode.ENCODER: Reaction.DISABLE,
    FaultCode.INVALID_SETPOINT: Reaction.QUICK_STOP,
    FaultCode.WATCHDOG: Reaction.QUICK_STOP,
    FaultCode.FOLLOWING_ERROR: Reaction.QUICK_STOP,
    FaultCode.POSITION_LIMIT: Reaction.QUICK_STOP,
    FaultCode.CONTROLLER_LOST: Reaction.QUICK_STOP,
}
"""Fault reaction of each fault code."""


@dataclass(frozen=True)
class Trip:
    """A fault detected at sample ``index`` of a chunk."""

    index: int
    code: FaultCode
    detail: str


class Monitor:
    """Following-error window and time, overcurrent, position limits, encoder link."""

    def __init__(self, params: DriveParams) -> None:
        self.params = params
        self.fe_samples = max(1, math.ceil(params.following_error_time / SAMPLE_PERIOD - 1e-9))
        self.encoder_samples = max(1, math.ceil(params.encoder_timeout / SAMPLE_PERIOD - 1e-9))
        self.fe_count = 0

    def reset(self) -> None:
        """Clear the counters (entering Operation enabled)."""
        self.fe_count = 0

    def check(self, trace: Trace, *, overcurrent: bool = False, check_following: bool = True,
              encoder_age: int | None = None) -> Trip | None:
        """The first trip in ``trace``, or None; updates the counters up to that sample.

        Args:
            trace: per-sample results of a powered chunk.
            overcurrent: an overcurrent is injected (the sensor reads twice the trip level).
            check_following: False during a fault reaction (the error is already known).
            encoder_age: samples since the encoder last refreshed its position, before this
                chunk (None: it refreshes normally).
        """
        p = self.params
        k = trace.position.shape[0]
        trips: list[Trip] = []
        peak = trace.peak_current
        trip_level = p.overcurrent_trip
        if overcurrent:
            trips.append(Trip(0, FaultCode.OVERCURRENT,
                              f"{p.axis}: current {2.0 * trip_level:.1f} A is over the trip "
                              f"level {trip_level:.1f} A (injected short)"))
        elif peak.max() > trip_level:
            i = int(np.argmax(peak > trip_level))
            trips.append(Trip(i, FaultCode.OVERCURRENT,
                              f"{p.axis}: current {peak[i]:.1f} A is over the trip level "
                              f"{trip_level:.1f} A"))
        demand = trace.references[:, 0]
        measured = trace.measured
        fe = demand - measured
        if check_following:
            over = np.abs(fe) > p.following_error_window
            if not over.any():
                self.fe_count = 0
            else:
                count = self.fe_count
                for i in range(k):
                    count = count + 1 if over[i] else 0
                    if count >= self.fe_samples:
                        trips.append(Trip(i, FaultCode.FOLLOWING_ERROR, (
                            f"{p.axis}: following error {fe[i] * p.scale:.3f} {p.unit} is "
                            f"outside the window {p.following_error_window * p.scale:.3f} "
                            f"{p.unit} for {count * SAMPLE_PERIOD * 1e3:.1f} ms")))
                        break
                self.fe_count = count
        lo, hi = p.min_position, p.max_position
        tol = 1e-9 * max(1.0, abs(lo), abs(hi))
        bad_demand = (demand < lo - tol) | (demand > hi + tol)
        if bad_demand.any():
            i = int(np.argmax(bad_demand))
            trips.append(Trip(i, FaultCode.POSITION_LIMIT, (
                f"{p.axis}: position demand {demand[i] * p.scale:.3f} {p.unit} is outside "
                f"{lo * p.scale:.1f}..{hi * p.scale:.1f} {p.unit}")))
        win = p.following_error_window
        bad_actual = (measured < lo - win) | (measured > hi + win)
        if bad_actual.any():
            i = int(np.argmax(bad_actual))
            trips.append(Trip(i, FaultCode.POSITION_LIMIT, (
                f"{p.axis}: position {measured[i] * p.scale:.3f} {p.unit} is outside "
                f"{lo * p.scale:.1f}..{hi * p.scale:.1f} {p.unit}")))
        if encoder_age is not None:
            enc = self.encoder_trip(encoder_age, k)
            if enc is not None:
                trips.append(enc)
        if not trips:
            return None
        return min(trips, key=lambda t: t.index)

    def encoder_trip(self, age: int, count: int) -> Trip | None:
        """Encoder link watchdog: the position word has not been refreshed for
        ``encoder_timeout``. ``age`` samples were stale before a chunk of ``count``."""
        index = self.encoder_samples - age - 1
        if index >= count:
            return None
        p = self.params
        return Trip(max(0, index), FaultCode.ENCODER, (
            f"{p.axis}: encoder position not refreshed for "
            f"{self.encoder_samples * SAMPLE_PERIOD * 1e3:.1f} ms (limit "
            f"{p.encoder_timeout * 1e3:.1f} ms)"))
