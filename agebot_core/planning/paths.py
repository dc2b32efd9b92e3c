"""Geometry of continuous-path (CP) moves: line, circle and NURBS, plus orientation.

A path piece maps a parameter ``s`` [m] on ``[0, length]`` to generalized coordinates X
(MCS, shape ``(..., 7)``). The TCP position runs along the geometry parametrized by its arc
length (exact for lines and circles, Gauss-Legendre plus Newton for NURBS); the wrist rotation
``R(alpha, beta, gamma)`` is slerped and ``phi`` is linear in the fraction ``s / length``. When
the tool (``p.tool``) is not the platform centre, the geometry is that of the TCP and X holds
the wrist centre that puts the TCP there. Pieces evaluate slightly outside ``[0, length]`` by
extrapolation (finite differences at the ends need it).

A move that only turns the wrist has no TCP length; its parameter then runs over
``ORIENTATION_RADIUS`` times the rotation angle, so that a path speed also bounds the turning
rate (``speed / ORIENTATION_RADIUS`` rad/s).
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.interpolate import BSpline
from scipy.spatial.transform import Rotation

from agebot_core.errors import PlanningError
from agebot_core.kinematics import tcp_pose
from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.sm import sm_end_rotation_xp
from agebot_core.params import DEFAULT_PARAMS, RobotParams

ORIENTATION_RADIUS = 0.1
"""Lever that turns wrist rotation [rad] into path parameter [m] for the path speed [m]."""
MIN_LENGTH = 1e-6
"""Shortest TCP path [m] that is a move; shorter ones count as a pure reorientation."""

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _mm(v: np.ndarray | list[float] | tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{1e3 * float(c):.3f}" for c in np.ravel(v)) + ") mm"


def _wrap(a: np.ndarray) -> np.ndarray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def tcp_position(x: np.ndarray, p: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """TCP position in MCS [m] of X [m, rad], shape (..., 3)."""
    if not any(p.tool[:3]):
        return np.asarray(x, dtype=float)[..., :3].copy()
    return tcp_pose(x, p)[..., :3, 3]


def _es_rotation(phi: np.ndarray) -> np.ndarray:
    return np.stack(sm_end_rotation_xp(phi, ARRAY), axis=-1).reshape((*np.shape(phi), 3, 3))


@dataclass(frozen=True)
class Orientation:
    """Orientation along a piece: ``phi`` linear, the wrist rotation slerped, both in ``f``.

    ``start``/``end`` are ``[phi, alpha, beta, gamma]`` [rad].
    """

    start: tuple[float, float, float, float]
    end: tuple[float, float, float, float]

    @cached_property
    def _rot(self) -> tuple[Rotation, np.ndarray]:
        r0 = Rotation.from_euler("XYZ", self.start[1:])
        r1 = Rotation.from_euler("XYZ", self.end[1:])
        return r0, (r0.inv() * r1).as_rotvec()

    @cached_property
    def angle(self) -> float:
        """Largest of the wrist rotation angle and the ``phi`` change [rad]."""
        return max(float(np.linalg.norm(self._rot[1])), abs(self.end[0] - self.start[0]))

    def evaluate(self, f: np.ndarray) -> np.ndarray:
        """``[phi, alpha, beta, gamma]`` at fractions ``f`` (any real), shape (n, 4)."""
        f = np.asarray(f, dtype=float).reshape(-1)
        out = np.empty((f.size, 4))
        s0 = np.array(self.start)
        s1 = np.array(self.end)
        out[:, 0] = s0[0] + f * (s1[0] - s0[0])
        r0, rv = self._rot
        if np.linalg.norm(rv) < 1e-15:
            out[:, 1:] = s0[1:]
        else:
            eul = (r0 * Rotation.from_rotvec(f[:, None] * rv)).as_euler("XYZ")
            ref = s0[1:] + f[:, None] * (s1[1:] - s0[1:])
            out[:, 1:] = ref + _wrap(eul - ref)
        out[f == 0.0] = s0
        out[f == 1.0] = s1
        return out

    def wrist_matrix(self, f: np.ndarray) -> np.ndarray:
        """Wrist rotation ``R(alpha, beta, gamma)`` at fractions ``f``, shape (n, 3, 3)."""
        r0, rv = self._rot
        f = np.asarray(f, dtype=float).reshape(-1)
        return (r0 * Rotation.from_rotvec(f[:, None] * rv)).as_matrix()


class Piece(ABC):
    """One CP geometry with its orientation; evaluated in arc length ``s`` of the TCP."""

    length: float
    """Parameter length [m] (the TCP arc length, or the reorientation equivalent)."""
    tcp_length: float
    """TCP arc length [m]."""
    orientation: Orientation
    params: RobotParams

    @abstractmethod
    def tcp_at_length(self, sigma: np.ndarray) -> np.ndarray:
        """TCP position [m] at TCP arc length ``sigma`` (may extrapolate), shape (n, 3)."""

    @property
    def start_x(self) -> np.ndarray:
        """X at ``s = 0`` [m, rad]."""
        return np.asarray(self._start_x, dtype=float)

    @property
    def end_x(self) -> np.ndarray:
        """X at ``s = length`` [m, rad]."""
        return np.asarray(self._end_x, dtype=float)

    _start_x: tuple[float, ...]
    _end_x: tuple[float, ...]

    def tcp(self, s: np.ndarray) -> np.ndarray:
        """TCP position [m] at parameter ``s``, shape (n, 3)."""
        s = np.asarray(s, dtype=float).reshape(-1)
        if self.tcp_length <= MIN_LENGTH:
            return np.broadcast_to(tcp_position(self.start_x, self.params), (s.size, 3)).copy()
        return self.tcp_at_length(s * (self.tcp_length / self.length))

    def evaluate(self, s: np.ndarray) -> np.ndarray:
        """X [m, rad] at parameter ``s`` [m], shape (n, 7); exact at both ends."""
        s = np.asarray(s, dtype=float).reshape(-1)
        f = s / self.length
        ori = self.orientation.evaluate(f)
        pos = self.tcp(s)
        out = np.empty((s.size, 7))
        out[:, 3:] = ori
        tool = self.params.tool
        if any(tool[:3]):
            r_w = self.orientation.wrist_matrix(f)
            r_platform = _es_rotation(ori[:, 0]) @ r_w
            out[:, :3] = pos - r_platform @ np.array(tool[:3])
        else:
            out[:, :3] = pos
        out[s == 0.0] = self.start_x
        out[s == self.length] = self.end_x
        return out


def _param_length(tcp_length: float, orientation: Orientation) -> float:
    return max(tcp_length, ORIENTATION_RADIUS * orientation.angle)


def _orientation(x0: np.ndarray, x1: np.ndarray) -> Orientation:
    return Orientation(tuple(float(v) for v in x0[3:]), tuple(float(v) for v in x1[3:]))  # type: ignore[arg-type]


@dataclass(frozen=True, eq=False)
class LinePath(Piece):
    """Straight TCP line from ``X0`` to ``X1`` [m, rad]."""

    x0: tuple[float, ...]
    x1: tuple[float, ...]
    params: RobotParams = DEFAULT_PARAMS
    p0: np.ndarray = field(init=False, repr=False)
    direction: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x0, x1 = np.asarray(self.x0, float), np.asarray(self.x1, float)
        p0, p1 = tcp_position(x0, self.params), tcp_position(x1, self.params)
        d = p1 - p0
        n = float(np.linalg.norm(d))
        ori = _orientation(x0, x1)
        length = _param_length(n, ori)
        if length <= MIN_LENGTH:
            raise PlanningError(f"target = {_mm(p1)} is the start position and orientation: "
                                "the line has no length")
        object.__setattr__(self, "p0", p0)
        object.__setattr__(self, "direction", d / n if n > 0 else np.zeros(3))
        object.__setattr__(self, "tcp_length", n)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "_start_x", tuple(x0))
        object.__setattr__(self, "_end_x", tuple(x1))

    def tcp_at_length(self, sigma: np.ndarray) -> np.ndarray:
        return self.p0 + np.asarray(sigma, float).reshape(-1, 1) * self.direction


@dataclass(frozen=True, eq=False)
class CirclePath(Piece):
    """Circular TCP arc: ``centre`` [m], unit ``normal``, from ``X0`` turning by ``sweep`` [rad].

    The arc starts at the TCP of ``X0`` and turns right-handed about ``normal``; ``x1`` gives
    the orientation (and exact X) at the end.
    """

    x0: tuple[float, ...]
    x1: tuple[float, ...]
    centre: tuple[float, float, float]
    normal: tuple[float, float, float]
    sweep: float
    params: RobotParams = DEFAULT_PARAMS
    radius: float = field(init=False)
    _e1: np.ndarray = field(init=False, repr=False)
    _e2: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        x0, x1 = np.asarray(self.x0, float), np.asarray(self.x1, float)
        p0 = tcp_position(x0, self.params)
        c = np.asarray(self.centre, float)
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        r_vec = p0 - c
        radius = float(np.linalg.norm(r_vec))
        if radius < 1e-4:
            raise PlanningError(f"centre = {_mm(c)} is the start point: the circle radius "
                                f"{radius * 1e3:.3f} mm is below 0.1 mm")
        e1 = r_vec / radius
        e2 = np.cross(n, e1)
        ori = _orientation(x0, x1)
        arc = radius * abs(self.sweep)
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "_e1", e1)
        object.__setattr__(self, "_e2", e2)
        object.__setattr__(self, "tcp_length", arc)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "length", _param_length(arc, ori))
        object.__setattr__(self, "_start_x", tuple(x0))
        object.__setattr__(self, "_end_x", tuple(x1))

    def tcp_at_length(self, sigma: np.ndarray) -> np.ndarray:
        ang = np.asarray(sigma, float).reshape(-1, 1) / self.radius * math.copysign(1.0,
                                                                                  self.sweep)
        return np.asarray(self.centre) + self.radius * (np.cos(ang) * self._e1
                                                         + np.sin(ang) * self._e2)


def circle_through(x0: np.ndarray, via: np.ndarray, x1: np.ndarray,
                   p: RobotParams = DEFAULT_PARAMS) -> CirclePath:
    """Arc from the TCP of ``x0`` through the TCP point ``via`` [m] to the TCP of ``x1``.

    Raises:
        PlanningError: when the three points are (nearly) collinear or coincide.
    """
    x0 = np.asarray(x0, float)
    x1 = np.asarray(x1, float)
    a = tcp_position(x0, p)
    b = np.asarray(via, float).reshape(3)
    c = tcp_position(x1, p)
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    nn = float(np.linalg.norm(n))
    scale = float(np.linalg.norm(ab) * np.linalg.norm(ac) * np.linalg.norm(c - b))
    if scale < 1e-12 or nn * max(np.linalg.norm(ab), np.linalg.norm(ac), np.linalg.norm(c - b)) \
            < 1e-6 * scale:
        raise PlanningError(f"via = {_mm(b)} is collinear with the start {_mm(a)} and the "
                            f"target {_mm(c)} (or coincides with one): a circle needs three "
                            "points off a line")
    # circumcentre of the triangle
    centre = a + (np.dot(ac, ac) * np.cross(n, ab) + np.dot(ab, ab) * np.cross(ac, n)) / (
        2.0 * nn * nn)
    n_unit = n / nn
    e1 = a - centre
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n_unit, e1)

    def angle_of(pt: np.ndarray) -> float:
        v = pt - centre
        ang = math.atan2(float(np.dot(v, e2)), float(np.dot(v, e1)))
        return ang if ang >= 0 else ang + 2.0 * math.pi

    sweep = angle_of(c)
    if angle_of(b) > sweep:  # the via point lies on the other side: go the long way round
        sweep -= 2.0 * math.pi
    return CirclePath(tuple(x0), tuple(x1), tuple(centre), tuple(n_unit), sweep, p)


def circle_by_centre(x0: np.ndarray, centre: np.ndarray, angle: float,
                     normal: np.ndarray = (0.0, 1.0, 0.0),  # type: ignore[assignment]
                     end_orientation: np.ndarray | None = None,
                     p: RobotParams = DEFAULT_PARAMS) -> CirclePath:
    """Arc about ``centre`` [m] by ``angle`` [rad] (right-handed about ``normal``).

    The arc lies in the plane through ``centre`` normal to ``normal``; the TCP of ``x0`` must lie
    in it. ``end_orientation`` ``[phi, alpha, beta, gamma]`` [rad] defaults to the start's.

    Raises:
        PlanningError: zero angle, zero normal, start off the plane or on the centre.
    """
    x0 = np.asarray(x0, float)
    c = np.asarray(centre, float).reshape(3)
    n = np.asarray(normal, float).reshape(3)
    if not math.isfinite(angle) or abs(angle) < 1e-9:
        raise PlanningError(f"angle = {math.degrees(angle):.4g} deg must be a non-zero finite "
                            "angle")
    if abs(angle) > 100 * math.pi:
        raise PlanningError(f"angle = {math.degrees(angle):.4g} deg is above 18000 deg")
    nn = float(np.linalg.norm(n))
    if nn < 1e-12:
        raise PlanningError(f"normal = {n.tolist()} must be a non-zero vector")
    n = n / nn
    a = tcp_position(x0, p)
    off = float(np.dot(a - c, n))
    if abs(off) > 1e-6:
        raise PlanningError(f"the start {_mm(a)} is {off * 1e3:.3f} mm off the plane of the "
                            f"circle about centre = {_mm(c)} with normal {n.round(6).tolist()}")
    radius = float(np.linalg.norm(a - c))
    if radius < 1e-4:
        raise PlanningError(f"centre = {_mm(c)} is the start point: the circle radius is below "
                            "0.1 mm")
    e1 = (a - c) / radius
    e2 = np.cross(n, e1)
    end_pos = c + radius * (math.cos(angle) * e1 + math.sin(angle) * e2)
    ori = x0[3:] if end_orientation is None else np.asarray(end_orientation, float).reshape(4)
    x1 = np.concatenate([end_pos, ori])
    if any(p.tool[:3]):
        x1[:3] = end_pos - (_es_rotation(np.array([ori[0]]))[0]
                            @ Rotation.from_euler("XYZ", ori[1:]).as_matrix()
                            @ np.array(p.tool[:3]))
    return CirclePath(tuple(x0), tuple(x1), tuple(c), tuple(n), float(angle), p)  # type: ignore[arg-type]


def clamped_uniform_knots(n_points: int, degree: int) -> np.ndarray:
    """Clamped uniform knot vector on [0, 1] for ``n_points`` control points."""
    inner = n_points - degree - 1
    return np.concatenate([np.zeros(degree + 1), np.arange(1, inner + 1) / (inner + 1),
                           np.ones(degree + 1)])


def validate_nurbs(control_points: np.ndarray, weights: np.ndarray | None,
                   knots: np.ndarray | None, degree: int, start_added: bool = False
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check NURBS data; returns ``(points (n, 3), weights (n,), knots (n + p + 1,))``.

    ``start_added``: the start will be put in front of the points (default knots), so one
    point fewer is enough.

    Raises:
        PlanningError: naming the field and the value (degree, point count, knot count,
            knot order, clamping, weights).
    """
    if isinstance(degree, bool) or not isinstance(degree, int | np.integer) or degree < 1:
        raise PlanningError(f"degree = {degree!r} must be an integer >= 1")
    pts = np.asarray(control_points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise PlanningError(f"control_points has shape {pts.shape}, expected (n, 3)")
    n = pts.shape[0]
    if n + int(start_added) < degree + 1:
        need = degree + 1 - int(start_added)
        raise PlanningError(f"control_points has {n} points; degree {degree} needs at least "
                            f"{need}" + (" besides the start" if start_added else ""))
    if not np.all(np.isfinite(pts)):
        raise PlanningError("control_points contains NaN or infinity")
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.size != n:
        raise PlanningError(f"weights has {w.size} values for {n} control points")
    bad = np.flatnonzero(~(np.isfinite(w) & (w > 0)))
    if bad.size:
        raise PlanningError(f"weights[{bad[0]}] = {float(w[bad[0]])!r} must be > 0")
    if knots is None:
        t = clamped_uniform_knots(n, degree) if n > degree else np.zeros(0)
    else:
        t = np.asarray(knots, dtype=float).reshape(-1)
        if t.size != n + degree + 1:
            raise PlanningError(f"knots has {t.size} values; {n} control points of degree "
                                f"{degree} need {n + degree + 1}")
        if not np.all(np.isfinite(t)):
            raise PlanningError("knots contains NaN or infinity")
        dec = np.flatnonzero(np.diff(t) < 0)
        if dec.size:
            k = int(dec[0])
            raise PlanningError(f"knots[{k + 1}] = {float(t[k + 1])!r} is below knots[{k}] = "
                                f"{float(t[k])!r}: knots must not decrease")
        if np.any(t[: degree + 1] != t[0]) or np.any(t[-degree - 1:] != t[-1]):
            raise PlanningError(f"knots = {t.tolist()} must be clamped: the first and last "
                                f"{degree + 1} values equal")
        if t[-1] <= t[0]:
            raise PlanningError(f"knots = {t.tolist()} span no interval")
        inner = t[degree + 1: -degree - 1]
        if inner.size:
            _, counts = np.unique(inner, return_counts=True)
            if counts.max() > degree:
                raise PlanningError(f"knots: an interior knot repeats {counts.max()} times, "
                                    f"more than the degree {degree}")
    return pts, w, t


@dataclass(frozen=True, eq=False)
class NurbsPath(Piece):
    """Rational B-spline TCP path (clamped), arc-length parametrized.

    ``C(u) = sum N_i,p(u) w_i P_i / sum N_i,p(u) w_i``, evaluated with scipy's BSpline on the
    homogeneous points ``(w P, w)``. The first control point must be the TCP of ``x0``; ``x1``
    gives the end orientation (its position is the last control point).
    """

    x0: tuple[float, ...]
    x1: tuple[float, ...]
    control_points: np.ndarray
    weights: np.ndarray
    knots: np.ndarray
    degree: int
    params: RobotParams = DEFAULT_PARAMS
    _spline: BSpline = field(init=False, repr=False)
    _dspline: BSpline = field(init=False, repr=False)
    _u_b: np.ndarray = field(init=False, repr=False)
    _s_b: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts, w, t = self.control_points, self.weights, self.knots
        hom = np.column_stack([pts * w[:, None], w])
        spline = BSpline(t, hom, self.degree, extrapolate=True)
        object.__setattr__(self, "_spline", spline)
        object.__setattr__(self, "_dspline", spline.derivative())
        # arc-length table: each knot span cut into sub-intervals, Gauss-Legendre on each
        spans = np.unique(t)
        sub = max(16, 8 * self.degree)
        u_b = np.unique(np.concatenate([np.linspace(a, b, sub + 1)
                                        for a, b in itertools.pairwise(spans)]))
        seg = self._integrate(u_b[:-1], u_b[1:])
        s_b = np.concatenate([[0.0], np.cumsum(seg)])
        object.__setattr__(self, "_u_b", u_b)
        object.__setattr__(self, "_s_b", s_b)
        arc = float(s_b[-1])
        ori = _orientation(np.asarray(self.x0, float), np.asarray(self.x1, float))
        object.__setattr__(self, "tcp_length", arc)
        object.__setattr__(self, "orientation", ori)
        object.__setattr__(self, "length", _param_length(arc, ori))
        object.__setattr__(self, "_start_x", tuple(self.x0))
        object.__setattr__(self, "_end_x", tuple(self.x1))
        if self.length <= MIN_LENGTH:
            raise PlanningError("control_points: the NURBS has no length")

    def curve(self, u: np.ndarray) -> np.ndarray:
        """Point C(u) [m], shape (n, 3)."""
        h = self._spline(np.asarray(u, float).reshape(-1))
        return h[:, :3] / h[:, 3:4]

    def curve_derivative(self, u: np.ndarray) -> np.ndarray:
        """dC/du [m per knot unit], shape (n, 3)."""
        u = np.asarray(u, float).reshape(-1)
        h = self._spline(u)
        dh = self._dspline(u)
        c = h[:, :3] / h[:, 3:4]
        return (dh[:, :3] - dh[:, 3:4] * c) / h[:, 3:4]

    def _speed(self, u: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.curve_derivative(u), axis=1)

    def _integrate(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        a = np.asarray(a, float).reshape(-1)
        b = np.asarray(b, float).reshape(-1)
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        u = mid[:, None] + half[:, None] * _GL_X[None, :]
        sp = self._speed(u.reshape(-1)).reshape(u.shape)
        return half * (sp @ _GL_W)

    def arc_length(self, u: np.ndarray) -> np.ndarray:
        """Arc length s(u) [m] from the start, for u inside the knot range."""
        u = np.clip(np.asarray(u, float).reshape(-1), self._u_b[0], self._u_b[-1])
        k = np.clip(np.searchsorted(self._u_b, u, side="right") - 1, 0, self._u_b.size - 2)
        return self._s_b[k] + self._integrate(self._u_b[k], u)

    def parameter_at(self, sigma: np.ndarray) -> np.ndarray:
        """Knot parameter u at arc length ``sigma`` [m] (Newton on the exact arc length)."""
        sig = np.asarray(sigma, float).reshape(-1)
        u_lo, u_hi = self._u_b[0], self._u_b[-1]
        inside = np.clip(sig, 0.0, self.tcp_length)
        k = np.clip(np.searchsorted(self._s_b, inside, side="right") - 1, 0, self._s_b.size - 2)
        ua, ub = self._u_b[k], self._u_b[k + 1]
        sa, sb = self._s_b[k], self._s_b[k + 1]
        frac = np.where(sb > sa, (inside - sa) / np.where(sb > sa, sb - sa, 1.0), 0.0)
        u = ua + frac * (ub - ua)
        lo, hi = ua.copy(), ub.copy()
        for _ in range(40):  # Newton, safeguarded by bisection inside the sub-interval
            err = self._s_b[k] + self._integrate(ua, u) - inside
            if np.max(np.abs(err)) < 1e-13:
                break
            lo = np.where(err < 0, u, lo)
            hi = np.where(err > 0, u, hi)
            sp = self._speed(u)
            newton = u - err / np.maximum(sp, 1e-12)
            bad = (newton <= lo) | (newton >= hi) | (sp < 1e-12)
            u = np.where(bad, 0.5 * (lo + hi), newton)
        # beyond the ends: extrapolate along the end tangents
        lo = sig < 0.0
        hi = sig > self.tcp_length
        if np.any(lo):
            u[lo] = u_lo + sig[lo] / max(float(self._speed(np.array([u_lo]))[0]), 1e-12)
        if np.any(hi):
            u[hi] = u_hi + (sig[hi] - self.tcp_length) / max(
                float(self._speed(np.array([u_hi]))[0]), 1e-12)
        return u

    def tcp_at_length(self, sigma: np.ndarray) -> np.ndarray:
        return self.curve(self.parameter_at(sigma))

    def corner_lengths(self) -> list[float]:
        """Arc lengths [m] of interior knots where the curve is not curvature-continuous.

        The TCP must stop there (a corner or a curvature jump needs infinite jerk at speed).
        """
        t = self.knots
        p = self.degree
        inner, counts = np.unique(t[p + 1: -p - 1], return_counts=True)
        out = []
        for u, m in zip(inner, counts, strict=True):
            if p - m >= 2:
                continue
            eps = 1e-9 * (t[-1] - t[0])
            d1 = self.curve_derivative(np.array([u - eps, u + eps]))
            # second derivative from the spline pieces on each side
            h = self._spline(np.array([u - eps, u + eps]))
            dh = self._dspline(np.array([u - eps, u + eps]))
            ddh = (self._spline(np.array([u - eps, u + eps]), nu=2) if p >= 2
                   else np.zeros_like(h))
            c = h[:, :3] / h[:, 3:4]
            dc = d1
            ddc = (ddh[:, :3] - 2 * dh[:, 3:4] * dc - ddh[:, 3:4] * c) / h[:, 3:4]
            sp = np.linalg.norm(dc, axis=1)
            if np.any(sp < 1e-12):
                out.append(float(self.arc_length(np.array([u]))[0]))
                continue
            tang = dc / sp[:, None]
            curv = (ddc - np.sum(ddc * tang, axis=1)[:, None] * tang) / (sp**2)[:, None]
            if (np.linalg.norm(tang[0] - tang[1]) > 1e-6
                    or np.linalg.norm(curv[0] - curv[1]) > 1e-3 * (1.0 + np.max(
                        np.linalg.norm(curv, axis=1)))):
                out.append(float(self.arc_length(np.array([u]))[0]))
        return out


def nurbs_path(x0: np.ndarray, control_points: np.ndarray, weights: np.ndarray | None = None,
               knots: np.ndarray | None = None, degree: int = 3,
               end_orientation: np.ndarray | None = None,
               p: RobotParams = DEFAULT_PARAMS) -> NurbsPath:
    """NURBS TCP path from the robot's pose ``x0``.

    With default (clamped uniform) knots and a first control point away from the start, the
    start is put in front of the given points. ``end_orientation`` ``[phi, alpha, beta, gamma]``
    [rad] defaults to the start's.

    Raises:
        PlanningError: bad NURBS data (see :func:`validate_nurbs`) or a first control point that
            is not the start when knots are given.
    """
    x0 = np.asarray(x0, float)
    pts = np.asarray(control_points, dtype=float)
    start = tcp_position(x0, p)
    if (knots is None and pts.ndim == 2 and pts.shape[1:] == (3,) and pts.shape[0] > 0
            and np.linalg.norm(pts[0] - start) > 1e-6):
        pts = np.vstack([start, pts])
        if weights is not None:
            weights = np.concatenate([[1.0], np.asarray(weights, float).reshape(-1)])
    pts, w, t = validate_nurbs(pts, weights, knots, degree)
    gap = float(np.linalg.norm(pts[0] - start))
    if gap > 1e-6:
        raise PlanningError(f"control_points[0] = {_mm(pts[0])} is {gap * 1e3:.3f} mm from the "
                            f"start {_mm(start)}: with given knots the NURBS must start at the "
                            "robot's position")
    ori = x0[3:] if end_orientation is None else np.asarray(end_orientation, float).reshape(4)
    x1 = np.concatenate([pts[-1], ori])
    if any(p.tool[:3]):
        x1[:3] = pts[-1] - (_es_rotation(np.array([ori[0]]))[0]
                            @ Rotation.from_euler("XYZ", ori[1:]).as_matrix()
                            @ np.array(p.tool[:3]))
    pts = pts.copy()
    pts[0] = start
    return NurbsPath(tuple(x0), tuple(x1), pts, w, t, int(degree), p)


class SubPiece(Piece):
    """The stretch ``[s0, s1]`` of another piece, as a piece of its own (e.g. between the
    corners of a NURBS where the TCP must stop)."""

    def __init__(self, base: Piece, s0: float, s1: float) -> None:
        """View of ``base`` on its parameters ``s0 < s1`` [m]."""
        self.base = base
        self.s0 = float(s0)
        self.length = float(s1) - float(s0)
        self.tcp_length = base.tcp_length * self.length / base.length
        self.orientation = base.orientation
        self.params = base.params
        self._start_x = tuple(base.evaluate(np.array([s0]))[0])
        self._end_x = tuple(base.evaluate(np.array([s1]))[0])

    def tcp_at_length(self, sigma: np.ndarray) -> np.ndarray:  # pragma: no cover - unused
        return self.base.tcp_at_length(np.asarray(sigma) + self.base.tcp_length * self.s0
                                       / self.base.length)

    def tcp(self, s: np.ndarray) -> np.ndarray:
        return self.base.tcp(np.asarray(s, dtype=float).reshape(-1) + self.s0)

    def evaluate(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float).reshape(-1)
        out = self.base.evaluate(s + self.s0)
        out[s == 0.0] = self.start_x
        out[s == self.length] = self.end_x
        return out


def split_at(piece: Piece, cuts: list[float]) -> list[Piece]:
    """``piece`` cut at the parameters ``cuts`` [m] (ignoring cuts within 1 mm of an end)."""
    inner = sorted(c for c in cuts if 1e-3 < c < piece.length - 1e-3)
    if not inner:
        return [piece]
    bounds = [0.0, *inner, piece.length]
    return [SubPiece(piece, a, b) for a, b in itertools.pairwise(bounds)]


def line_path(x0: np.ndarray, x1: np.ndarray, p: RobotParams = DEFAULT_PARAMS) -> LinePath:
    """Straight line from X ``x0`` to X ``x1`` [m, rad] (the TCP moves on the line)."""
    return LinePath(tuple(np.asarray(x0, float)), tuple(np.asarray(x1, float)), p)


__all__ = [
    "MIN_LENGTH",
    "ORIENTATION_RADIUS",
    "CirclePath",
    "LinePath",
    "NurbsPath",
    "Orientation",
    "Piece",
    "SubPiece",
    "circle_by_centre",
    "circle_through",
    "clamped_uniform_knots",
    "line_path",
    "nurbs_path",
    "split_at",
    "tcp_position",
    "validate_nurbs",
]
