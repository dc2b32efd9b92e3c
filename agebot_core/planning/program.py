"""Motion segments and programs: what an interpolator executes.

Every segment is a frozen dataclass in SI (m, rad, s). Its fields are checked when it is made,
and the messages name the field and the value in mm and degrees, as every external interface
shows them. Targets are resolved (PCS -> MCS -> IK) when a program is loaded, before anything
moves.

- :class:`Ptp`: point to point in ACS, MCS or PCS; ``speed`` is a fraction of the axis limits.
- :class:`Lin`, :class:`Circ`, :class:`Nurbs`: CP moves of the TCP; ``speed`` in m/s.
- ``blend`` [m] is the zone radius around the segment's end point within which the motion goes
  on into the next CP segment instead of stopping (0: exact stop).
- :class:`Dwell` waits, :class:`IoEvent` is a marker reported when passed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agebot_core.errors import PlanningError
from agebot_core.frames import Frame
from agebot_core.planning.paths import validate_nurbs

FRAMES = ("ACS", "MCS", "PCS")
"""Coordinate systems a target can be given in."""
SYNCHRONIZATIONS = ("time", "phase")
"""PTP synchronization modes (ruckig's Time and Phase)."""


def _vector(name: str, value: Any, n: int) -> tuple[float, ...]:
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise PlanningError(f"{name} = {value!r} must be {n} numbers") from None
    if arr.size != n:
        raise PlanningError(f"{name} has {arr.size} values, expected {n}")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        raise PlanningError(f"{name}[{bad[0]}] = {float(arr[bad[0]])!r} is not a finite number")
    return tuple(float(v) for v in arr)


def _frame(frame: str, pcs: Frame | None, allowed: tuple[str, ...]) -> None:
    if frame not in allowed:
        raise PlanningError(f"frame = {frame!r} must be one of {', '.join(allowed)}")
    if frame == "PCS" and not isinstance(pcs, Frame):
        raise PlanningError("frame = 'PCS' needs a pcs frame (pcs = None)")


def _cp_speed(speed: float) -> None:
    if isinstance(speed, bool) or not isinstance(speed, int | float) or not math.isfinite(speed):
        raise PlanningError(f"speed = {speed!r} must be a finite number in mm/s")
    if speed <= 0.0:
        raise PlanningError(f"speed = {speed * 1e3:.4g} mm/s must be > 0")


def _blend(blend: float) -> None:
    if isinstance(blend, bool) or not isinstance(blend, int | float) or not math.isfinite(blend):
        raise PlanningError(f"blend = {blend!r} must be a finite number in mm")
    if blend < 0.0:
        raise PlanningError(f"blend = {blend * 1e3:.4g} mm must be >= 0")


@dataclass(frozen=True)
class Ptp:
    """Point-to-point move (ruckig, all axes arrive together)."""

    target: tuple[float, ...]
    """7 values: joints [m, rad] in ACS, or X [m, rad] in MCS/PCS."""
    frame: str = "ACS"
    """``ACS``, ``MCS`` or ``PCS``."""
    pcs: Frame | None = None
    """The work-object frame of a PCS target."""
    speed: float = 1.0
    """Fraction (0, 1] of the axis velocity limits (acceleration and jerk scale with its square
    and cube, so the move is the same, only slower)."""
    blend: float = 0.0
    """Zone [m] for flying into a following CP segment (0: exact stop)."""
    elbow: int | None = None
    """Elbow branch for an MCS/PCS target: +1, -1, or None to keep the current one."""
    synchronization: str = "time"
    """``time`` (all axes arrive together) or ``phase`` (also in step, where possible)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _vector("target", self.target, 7))
        _frame(self.frame, self.pcs, FRAMES)
        if (isinstance(self.speed, bool) or not isinstance(self.speed, int | float)
                or not math.isfinite(self.speed) or not 0.0 < self.speed <= 1.0):
            raise PlanningError(f"speed = {self.speed!r} must be in (0, 1] (a fraction of the "
                                "axis velocity limits)")
        _blend(self.blend)
        if self.elbow not in (None, 1, -1):
            raise PlanningError(f"elbow = {self.elbow!r} must be +1, -1 or None")
        if self.synchronization not in SYNCHRONIZATIONS:
            raise PlanningError(f"synchronization = {self.synchronization!r} must be one of "
                                f"{', '.join(SYNCHRONIZATIONS)}")


@dataclass(frozen=True)
class Lin:
    """Straight TCP line to ``target``."""

    target: tuple[float, ...]
    """X [m, rad] in MCS or PCS."""
    frame: str = "MCS"
    pcs: Frame | None = None
    speed: float = 0.25
    """TCP speed [m/s]."""
    blend: float = 0.0
    """Zone radius [m] at the end point (0: exact stop)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _vector("target", self.target, 7))
        _frame(self.frame, self.pcs, ("MCS", "PCS"))
        _cp_speed(self.speed)
        _blend(self.blend)


@dataclass(frozen=True)
class Circ:
    """Circular TCP arc: through ``via`` to ``target``, or about ``centre`` by ``angle``.

    In the centre form the arc turns right-handed about ``normal`` (default MCS +y, a
    horizontal circle) and ``target``, when given, sets only the end orientation.
    """

    target: tuple[float, ...] | None = None
    """X [m, rad] in MCS or PCS (its position is the arc's end in the via form)."""
    via: tuple[float, ...] | None = None
    """A TCP point [m] on the arc between start and target (3 values)."""
    centre: tuple[float, ...] | None = None
    """Centre [m] (3 values) for the centre form."""
    angle: float | None = None
    """Turn [rad] for the centre form (any sign, several turns allowed)."""
    normal: tuple[float, ...] = (0.0, 1.0, 0.0)
    """Axis of the turn in the centre form (in the segment's frame)."""
    frame: str = "MCS"
    pcs: Frame | None = None
    speed: float = 0.25
    """TCP speed [m/s]."""
    blend: float = 0.0
    """Zone radius [m] at the end point (0: exact stop)."""

    def __post_init__(self) -> None:
        _frame(self.frame, self.pcs, ("MCS", "PCS"))
        _cp_speed(self.speed)
        _blend(self.blend)
        if self.target is not None:
            object.__setattr__(self, "target", _vector("target", self.target, 7))
        object.__setattr__(self, "normal", _vector("normal", self.normal, 3))
        if self.centre is not None or self.angle is not None:
            if self.centre is None or self.angle is None:
                raise PlanningError("a circle by centre needs both centre and angle")
            if self.via is not None:
                raise PlanningError("give either via (and target) or centre and angle, "
                                    "not both")
            object.__setattr__(self, "centre", _vector("centre", self.centre, 3))
            if not math.isfinite(self.angle) or abs(self.angle) < 1e-9:
                raise PlanningError(f"angle = {math.degrees(self.angle):.4g} deg must be a "
                                    "non-zero finite angle")
        else:
            if self.via is None or self.target is None:
                raise PlanningError("a circle needs via and target, or centre and angle")
            object.__setattr__(self, "via", _vector("via", self.via, 3))


@dataclass(frozen=True)
class Nurbs:
    """NURBS TCP path (clamped; clamped uniform knots when none are given)."""

    control_points: tuple[tuple[float, float, float], ...]
    """TCP control points [m], shape (n, 3). Without knots, a first point that is not the start
    gets the start put in front."""
    weights: tuple[float, ...] | None = None
    """n weights > 0 (all 1 when None)."""
    knots: tuple[float, ...] | None = None
    """n + degree + 1 non-decreasing, clamped values (clamped uniform when None)."""
    degree: int = 3
    orientation: tuple[float, ...] | None = None
    """End orientation ``[phi, alpha, beta, gamma]`` [rad]; None keeps the start's."""
    frame: str = "MCS"
    pcs: Frame | None = None
    speed: float = 0.25
    """TCP speed [m/s]."""
    blend: float = 0.0
    """Zone radius [m] at the end point (0: exact stop)."""

    def __post_init__(self) -> None:
        _frame(self.frame, self.pcs, ("MCS", "PCS"))
        _cp_speed(self.speed)
        _blend(self.blend)
        try:
            pts = np.asarray(self.control_points, dtype=float)
        except (TypeError, ValueError):
            raise PlanningError(f"control_points = {self.control_points!r} must be (n, 3) "
                                "numbers") from None
        weights = None if self.weights is None else np.asarray(self.weights, dtype=float)
        knots = None if self.knots is None else np.asarray(self.knots, dtype=float)
        # without knots the start may be put in front of the points when compiled
        pts, w, t = validate_nurbs(pts, weights, knots, self.degree, start_added=knots is None)
        object.__setattr__(self, "control_points", tuple(tuple(float(c) for c in row)
                                                         for row in pts))
        if self.weights is not None:
            object.__setattr__(self, "weights", tuple(float(v) for v in w))
        if self.knots is not None:
            object.__setattr__(self, "knots", tuple(float(v) for v in t))
        if self.orientation is not None:
            object.__setattr__(self, "orientation", _vector("orientation", self.orientation, 4))


@dataclass(frozen=True)
class Dwell:
    """Wait at rest."""

    duration: float
    """[s], >= 0."""

    def __post_init__(self) -> None:
        if (isinstance(self.duration, bool) or not isinstance(self.duration, int | float)
                or not math.isfinite(self.duration) or self.duration < 0.0):
            raise PlanningError(f"duration = {self.duration!r} s must be a finite number >= 0")


@dataclass(frozen=True)
class IoEvent:
    """A marker: reported by the interpolator when the motion passes it."""

    name: str
    value: bool | float | str = True

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise PlanningError(f"name = {self.name!r} must be a non-empty string")


Segment = Ptp | Lin | Circ | Nurbs | Dwell | IoEvent
CP_SEGMENTS = (Lin, Circ, Nurbs)


@dataclass(frozen=True)
class MotionProgram:
    """An ordered sequence of segments."""

    segments: tuple[Segment, ...]

    def __post_init__(self) -> None:
        segs = tuple(self.segments)
        for k, seg in enumerate(segs):
            if not isinstance(seg, Ptp | Lin | Circ | Nurbs | Dwell | IoEvent):
                raise PlanningError(f"segments[{k}] = {seg!r} is not a motion segment")
        object.__setattr__(self, "segments", segs)

    @classmethod
    def of(cls, segments: Sequence[Segment] | MotionProgram) -> MotionProgram:
        """A program from a sequence of segments (or the program itself)."""
        return segments if isinstance(segments, MotionProgram) else cls(tuple(segments))


__all__ = [
    "CP_SEGMENTS",
    "FRAMES",
    "SYNCHRONIZATIONS",
    "Circ",
    "Dwell",
    "IoEvent",
    "Lin",
    "MotionProgram",
    "Nurbs",
    "Ptp",
    "Segment",
]
