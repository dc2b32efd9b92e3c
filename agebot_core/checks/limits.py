"""Limit checks on sampled trajectories: joint ranges, PM strokes, velocity, acceleration, jerk
and the PM singularity margin.

A trajectory is given as samples every ``dt`` seconds (2 kHz in the controller) of the joint
positions, optionally with their velocities and accelerations (finite differences otherwise);
the jerk is the finite difference of the accelerations. A violation is reported once per kind
and axis, at its worst sample, with the number of samples out of the limit. Messages name the
axis, the value and the limit in display units: ``th2 = 171.0 deg is outside -150..150 deg``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.pm import pm_inverse_xp
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS, ROTARY_AXES, RobotParams

DEFAULT_TOLERANCE = 0.01
"""Relative numerical tolerance on velocity, acceleration and jerk limits (1 %)."""
POSITION_TOLERANCE = 1e-9
"""Absolute tolerance on the position ranges [m or rad]."""

KINDS: tuple[str, ...] = ("position", "velocity", "acceleration", "jerk", "singular",
                          "unreachable")


@dataclass(frozen=True)
class LimitViolation:
    """The worst sample of one kind of limit on one axis (or on the wrist)."""

    kind: str
    """One of :data:`KINDS`."""
    axis: str
    """Axis name, or ``wrist`` for ``singular`` and ``unreachable``."""
    sample: int
    """Index of the worst sample."""
    value: float
    """Worst value [SI]."""
    limit: float
    """The limit it exceeds [SI] (the nearer range end for ``position``)."""
    samples: int
    """How many samples violate it."""
    message: str

    def as_dict(self) -> dict[str, object]:
        """JSON-ready fields (``value`` and ``limit`` in SI)."""
        return {"kind": self.kind, "axis": self.axis, "sample": self.sample,
                "value": self.value, "limit": self.limit, "samples": self.samples,
                "message": self.message}


def _scale(i: int) -> tuple[float, str]:
    return (180.0 / np.pi, "deg") if ROTARY_AXES[i] else (1000.0, "mm")


def _rate_unit(unit: str, order: int) -> str:
    return f"{unit}/s" if order == 1 else f"{unit}/s^{order}"


def derivatives(position: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and acceleration of samples ``position`` (n, 7) by central differences."""
    pos = np.asarray(position, dtype=float)
    if pos.shape[0] < 3:
        return np.zeros_like(pos), np.zeros_like(pos)
    vel = np.gradient(pos, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    return vel, acc


def pm_margins(wrist: np.ndarray, p: RobotParams = DEFAULT_PARAMS) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """``(margin, disc)`` per sample: the smallest ``bd_z - l_i`` [m] and ``l^2 - bd_xy^2``.

    Args:
        wrist: ``[alpha, beta, gamma]`` [rad], shape (n, 3).
    """
    w = np.asarray(wrist, dtype=float).reshape(-1, 3)
    _, margins, discs, _ = pm_inverse_xp(w[:, 0], w[:, 1], w[:, 2], p, ARRAY)
    return np.min(np.stack(margins), axis=0), np.min(np.stack(discs), axis=0)


def check_trajectory(position: np.ndarray, dt: float, p: RobotParams = DEFAULT_PARAMS,
                     velocity: np.ndarray | None = None,
                     acceleration: np.ndarray | None = None,
                     wrist: np.ndarray | None = None,
                     tolerance: float = DEFAULT_TOLERANCE,
                     check_jerk: bool = True) -> list[LimitViolation]:
    """Every limit that the samples break.

    Args:
        position: joints [m, rad], shape (n, 7), one row every ``dt``.
        dt: sample period [s].
        p: robot parameters (ranges, limits, ``singular_margin``).
        velocity: joint velocities (n, 7); finite differences of ``position`` if None.
        acceleration: joint accelerations (n, 7); finite differences if None.
        wrist: ``[alpha, beta, gamma]`` [rad] per sample (n, 3) for the singularity margin;
            skipped if None.
        tolerance: relative tolerance on velocity, acceleration and jerk.
        check_jerk: also check the jerk (finite difference of the accelerations).

    Returns:
        One :class:`LimitViolation` per kind and axis that is broken, in :data:`KINDS` order.
    """
    pos = np.asarray(position, dtype=float).reshape(-1, 7)
    out: list[LimitViolation] = []
    if pos.shape[0] == 0:
        return out
    if velocity is None or acceleration is None:
        vel_fd, acc_fd = derivatives(pos, dt)
        vel = vel_fd if velocity is None else np.asarray(velocity, dtype=float).reshape(-1, 7)
        acc = acc_fd if acceleration is None else np.asarray(acceleration,
                                                             dtype=float).reshape(-1, 7)
    else:
        vel = np.asarray(velocity, dtype=float).reshape(-1, 7)
        acc = np.asarray(acceleration, dtype=float).reshape(-1, 7)
    lo, hi = p.min_position, p.max_position
    for i, name in enumerate(AXIS_NAMES):
        scale, unit = _scale(i)
        col = pos[:, i]
        bad = (col < lo[i] - POSITION_TOLERANCE) | (col > hi[i] + POSITION_TOLERANCE) \
            | ~np.isfinite(col)
        if np.any(bad):
            excess = np.where(np.isfinite(col), np.maximum(lo[i] - col, col - hi[i]), np.inf)
            k = int(np.argmax(excess))
            v = float(col[k])
            what = "PM stroke" if name.startswith("l") else "range"
            out.append(LimitViolation(
                "position", name, k, v, float(lo[i] if v < lo[i] else hi[i]), int(bad.sum()),
                f"{name} = {v * scale:.1f} {unit} is outside {lo[i] * scale:.4g}.."
                f"{hi[i] * scale:.4g} {unit} ({what})"))
    rates = [("velocity", vel, p.max_velocity, 1), ("acceleration", acc, p.max_acceleration, 2)]
    if check_jerk and acc.shape[0] >= 2:
        jerk = np.diff(acc, axis=0) / dt
        rates.append(("jerk", jerk, p.max_jerk, 3))
    for kind, values, limits, order in rates:
        for i, name in enumerate(AXIS_NAMES):
            scale, unit = _scale(i)
            mag = np.abs(values[:, i])
            lim = float(limits[i])
            bad = (mag > lim * (1.0 + tolerance)) | ~np.isfinite(mag)
            if np.any(bad):
                k = int(np.argmax(np.where(np.isfinite(mag), mag, np.inf)))
                v = float(values[k, i])
                out.append(LimitViolation(
                    kind, name, k, v, lim, int(bad.sum()),
                    f"{name} {kind} = {v * scale:.4g} {_rate_unit(unit, order)} is above the "
                    f"limit {lim * scale:.4g} {_rate_unit(unit, order)}"))
    if wrist is not None:
        margin, disc = pm_margins(wrist, p)
        unreachable = disc < 0
        if np.any(unreachable):
            k = int(np.argmin(disc))
            out.append(LimitViolation(
                "unreachable", "wrist", k, float(disc[k]), 0.0, int(unreachable.sum()),
                "wrist orientation is unreachable: a wrist link cannot close "
                f"(l^2 - bd_x^2 - bd_y^2 = {disc[k] * 1e6:.1f} mm^2 < 0)"))
        need = p.singular_margin * p.l
        singular = (margin < need) & ~unreachable
        if np.any(singular):
            k = int(np.argmin(np.where(unreachable, np.inf, margin)))
            out.append(LimitViolation(
                "singular", "wrist", k, float(margin[k]), need, int(singular.sum()),
                f"the wrist comes near a singularity: a link is nearly horizontal "
                f"(bd_z - l_i = {margin[k] * 1e3:.2f} mm, limit {need * 1e3:.2f} mm)"))
    return out


__all__ = [
    "DEFAULT_TOLERANCE",
    "KINDS",
    "POSITION_TOLERANCE",
    "LimitViolation",
    "check_trajectory",
    "derivatives",
    "pm_margins",
]
