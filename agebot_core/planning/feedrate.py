"""Feedrate control: the time law ``s(t)`` of a CP path under path and axis limits.

Planning (once per block of blended CP segments, :func:`build_table`) samples the path on a
fine grid (1 mm; finer for turns tighter than 20 grid steps), solves the IK of every grid pose
in one batch (keeping the start's elbow branch) and takes the derivatives of X, theta and the
TCP position at the nodes by differences over 20 µm. Every joint and the TCP arc length sigma
are "coordinates" y(s) with y', y'', y''' known per node; their rates are
``y' v``, ``y'' v^2 + y' a`` and ``y''' v^3 + 3 y'' v a + y' j`` for the path speed v,
acceleration a and jerk j. The plan gives the path constant-per-node limits:

- ``acc_lim`` A(s) and ``jerk_lim`` J(s): a share of every coordinate's acceleration and jerk
  limit (``A |y'| <= share * a_max``), lowered in tight turns where the speed-dependent terms
  need the room, and walked backwards so that the acceleration can always come down in time;
  the share with the shortest estimated time is kept;
- ``vel_lim`` U(s): the highest speed at which, with ``|a| <= A`` and ``|j| <= J``, every
  coordinate stays within its velocity, acceleration and jerk limits (``y'' v^2`` and
  ``y''' v^3 + 3 y'' v A`` take the rest), plus the programmed TCP speed, the TCP normal
  acceleration and the turning rate;
- ``brake`` B(s): the look-ahead envelope. From ``(s, v <= B(s), a = 0)`` a time-optimal
  jerk-limited brake (with the lowest A and J on its way) reaches every U ahead in time and
  stops at the end. It is exact for that brake model (closed-form brake distances, on a
  4x coarser grid with cell minima, refined conservatively; the end exactly). Brakes are then
  chained: one may end at any node ahead at that node's B with zero acceleration, so a slow
  stretch with low limits (a tight corner) costs its low A and J only once the feed is in it;
- ``level_acc``: per speed level w, the path acceleration every coordinate allows at speeds
  up to w. At low speed the speed-dependent terms need little room, so the feed may speed up
  harder than A(s) while the ramp of its acceleration to zero keeps it under the level.

Run time (:class:`FeedrateGenerator`, once per 0.5 ms cycle): a 1-DoF ruckig velocity step
towards ``override * U(s)`` (0 for a stop) is taken if the state it leads to is *safe*: ramping
its acceleration to zero (or ending its deceleration at once) lands under B and U, never
needs the path to run backwards, and an acceleration above A(s) stays within its speed level.
Otherwise the largest constant jerk that keeps the state safe is found by bisection. Near the
end a 1-DoF ruckig position move lands exactly on ``(length, 0, 0)``. Override, pause and stop
therefore act at any cycle, jerk-limited, and never push an axis past a limit. A feed that
stays far below its wanted speed for seconds (a stall, never expected) raises a
:class:`PlanningError` instead of creeping on without end.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from enum import IntEnum
from functools import cached_property

import numpy as np
from ruckig import (
    ControlInterface,
    DurationDiscretization,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Trajectory,
)

from agebot_core.errors import PlanningError
from agebot_core.kinematics import explain_ik, inverse_kinematics_codes
from agebot_core.params import DEFAULT_PARAMS, RobotParams

DS_TARGET = 1e-3
"""Grid step of the path tables [m of parameter]."""
MAX_NODES = 200_000
"""Most grid nodes of one block (a 200 m path at 1 mm)."""
STALL_TIME = 2.0
"""A feed that runs below ``STALL_RATIO`` of its wanted speed this long [s] is a stall."""
STALL_RATIO = 1e-3
"""Share of the wanted speed ``override * U(s)`` under which the feed counts as stalled [-]."""
MIN_TURN_RADIUS = 1e-3
"""Smallest turn radius [m] of a CP path: a tighter turn (a near-cusp of a NURBS whose control
polygon doubles back, a tiny blend zone at a sharp corner) is refused before any motion, as the
feed could not be planned within the axis limits there. It is ``TURN_STEPS`` of the finest grid
step ``MIN_TURN_RADIUS / TURN_STEPS``."""
TURN_STEPS = 20
"""Grid steps per turn radius the tables are refined to [-] (a turn counts as resolved from 14
steps on: 0.7 of it)."""


@dataclass(frozen=True)
class FeedMargins:
    """How the limits are shared out when the path is time-parametrized."""

    safety: float = 0.99
    """Fraction of every limit the plan may use [-]."""
    shares: tuple[float, ...] = (0.97, 0.9, 0.8, 0.7, 0.6, 0.5, 0.35, 0.2)
    """Shares of each axis's acceleration and jerk tried for the path's own acceleration and
    jerk; the rest is left to the speed-dependent terms (theta'' v^2, theta''' v^3). The share
    with the shortest estimated time is kept [-]."""
    corner_speed: float = 0.8
    """Where a larger path acceleration would cost more speed than this fraction of the best
    speed limit (tight curves), the acceleration limit is lowered [-]."""


DEFAULT_MARGINS = FeedMargins()
"""The margins used unless told otherwise."""


# ---------------------------------------------------------------------------------------------
# numerics


def fd_derivatives(y: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First, second and third derivative of samples ``y`` (n, ...) with step ``h``.

    Five-point stencils: central inside (4th order for y', y''), one-sided at the ends.
    Needs ``n >= 5``.
    """
    y = np.asarray(y, dtype=float)
    n = y.shape[0]
    assert n >= 5
    d1 = np.empty_like(y)
    d2 = np.empty_like(y)
    d3 = np.empty_like(y)
    ym2, ym1, y0, yp1, yp2 = y[:-4], y[1:-3], y[2:-2], y[3:-1], y[4:]
    d1[2:-2] = (-yp2 + 8 * yp1 - 8 * ym1 + ym2) / (12 * h)
    d2[2:-2] = (-yp2 + 16 * yp1 - 30 * y0 + 16 * ym1 - ym2) / (12 * h * h)
    d3[2:-2] = (yp2 - 2 * yp1 + 2 * ym1 - ym2) / (2 * h**3)
    f = y[:5]
    d1[0] = (-25 * f[0] + 48 * f[1] - 36 * f[2] + 16 * f[3] - 3 * f[4]) / (12 * h)
    d1[1] = (-3 * f[0] - 10 * f[1] + 18 * f[2] - 6 * f[3] + f[4]) / (12 * h)
    d2[0] = (35 * f[0] - 104 * f[1] + 114 * f[2] - 56 * f[3] + 11 * f[4]) / (12 * h * h)
    d2[1] = (11 * f[0] - 20 * f[1] + 6 * f[2] + 4 * f[3] - f[4]) / (12 * h * h)
    d3[0] = (-5 * f[0] + 18 * f[1] - 24 * f[2] + 14 * f[3] - 3 * f[4]) / (2 * h**3)
    d3[1] = (-3 * f[0] + 10 * f[1] - 12 * f[2] + 6 * f[3] - f[4]) / (2 * h**3)
    b = y[-5:][::-1]
    d1[-1] = -(-25 * b[0] + 48 * b[1] - 36 * b[2] + 16 * b[3] - 3 * b[4]) / (12 * h)
    d1[-2] = -(-3 * b[0] - 10 * b[1] + 18 * b[2] - 6 * b[3] + b[4]) / (12 * h)
    d2[-1] = (35 * b[0] - 104 * b[1] + 114 * b[2] - 56 * b[3] + 11 * b[4]) / (12 * h * h)
    d2[-2] = (11 * b[0] - 20 * b[1] + 6 * b[2] + 4 * b[3] - b[4]) / (12 * h * h)
    d3[-1] = -(-5 * b[0] + 18 * b[1] - 24 * b[2] + 14 * b[3] - 3 * b[4]) / (2 * h**3)
    d3[-2] = -(-3 * b[0] + 10 * b[1] - 12 * b[2] + 6 * b[3] - b[4]) / (2 * h**3)
    return d1, d2, d3


def quintic_coefficients(y: np.ndarray, d1: np.ndarray, d2: np.ndarray, h: float) -> np.ndarray:
    """Quintic Hermite coefficients per cell: ``y(i + t) = sum_k c[i, k] t^k``, t in [0, 1].

    Matches value, first and second derivative at both nodes, so the curve is C2.
    Shape (n - 1, 6, ...).
    """
    y0, y1 = y[:-1], y[1:]
    a0, a1 = h * d1[:-1], h * d1[1:]
    b0, b1 = h * h * d2[:-1], h * h * d2[1:]
    dy = y1 - y0
    c3 = 10 * dy - 6 * a0 - 4 * a1 - 1.5 * b0 + 0.5 * b1
    c4 = -15 * dy + 8 * a0 + 7 * a1 + 1.5 * b0 - b1
    c5 = 6 * dy - 3 * a0 - 3 * a1 - 0.5 * b0 + 0.5 * b1
    return np.stack([y0, a0, 0.5 * b0, c3, c4, c5], axis=1)


class RangeMin:
    """Sparse table for minimum queries over index ranges of a fixed array."""

    def __init__(self, values: np.ndarray) -> None:
        v = np.ascontiguousarray(values, dtype=float)
        levels = [v]
        k = 1
        while 2 * k <= v.size:
            prev = levels[-1]
            levels.append(np.minimum(prev[:-k], prev[k:]))
            k *= 2
        self.levels = levels
        # scalar reads through memoryviews: Python floats as fast as from lists, no copies
        self.lists = [lv.data for lv in levels]

    def query(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """min(values[i..j]) elementwise, inclusive, for index arrays with i <= j."""
        i = np.asarray(i)
        j = np.asarray(j)
        k = np.floor(np.log2(np.maximum(j - i + 1, 1))).astype(int)
        out = np.empty(np.broadcast(i, j).shape)
        for lev in np.unique(k):
            m = k == lev
            arr = self.levels[lev]
            out[m] = np.minimum(arr[i[m]], arr[j[m] - (1 << lev) + 1])
        return out

    def query1(self, i: int, j: int) -> float:
        """min(values[i..j]) for scalar indices, i <= j."""
        k = (j - i + 1).bit_length() - 1
        lv = self.lists[k]
        a: float = lv[i]
        b: float = lv[j - (1 << k) + 1]
        return a if a < b else b


# ---------------------------------------------------------------------------------------------
# planning


class GeometricPath:
    """What :func:`build_table` needs from a block of CP geometry."""

    length: float

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        """``(X (n, 7), tcp (n, 3))`` at parameters ``s`` [m]."""
        raise NotImplementedError

    def speed_at(self, s: np.ndarray) -> np.ndarray:  # pragma: no cover
        """Programmed TCP speed [m/s] at parameters ``s``."""
        raise NotImplementedError

    def describe(self, s: float) -> str:  # pragma: no cover
        """Which programmed segment holds parameter ``s`` (for messages)."""
        raise NotImplementedError

    def turn_hint(self, s: float) -> str:
        """What to change where the path turns too tightly at ``s`` (for messages)."""
        return ("move the control points apart (a control polygon that doubles back makes a "
                "near-cusp), use a larger blend zone or an exact stop (blend 0) there")


_BIG = 1e9


def speed_for_distance(d: np.ndarray | float, w: np.ndarray | float,
                       a_max: np.ndarray | float, j_max: np.ndarray | float) -> np.ndarray:
    """Highest speed [m/s] from which a jerk-limited brake reaches ``w`` within ``d`` [m].

    Both ends have zero acceleration; the brake is the time-optimal one with ``a_max`` and
    ``j_max`` (its distance is ``(v + w)/2 * (dv/A + A/J)``, or ``(2w + dv) sqrt(dv/J)`` when
    ``A`` is not reached). Elementwise on broadcastable arrays.
    """
    d = np.maximum(np.asarray(d, dtype=float), 0.0)
    w = np.maximum(np.asarray(w, dtype=float), 0.0)
    # short brake: x^3 + 2 w x = d sqrt(J) with x = sqrt(dv); Cardano's real root, written as
    # q / (u^2 + p/3 + (p/3)^2 / u^2) (free of cancellation)
    q = d * np.sqrt(j_max)
    p3 = (2.0 / 3.0) * w
    u2 = np.cbrt(0.5 * q + np.sqrt(0.25 * q * q + p3 * p3 * p3)) ** 2
    x = q / np.maximum(u2 + p3 + p3 * p3 / np.maximum(u2, 1e-300), 1e-300)
    dv_short = x * x
    a2 = 0.5 / a_max
    b2 = w / a_max + 0.5 * a_max / j_max
    c2 = w * a_max / j_max - d
    dv_long = (-b2 + np.sqrt(np.maximum(b2 * b2 - 4.0 * a2 * c2, 0.0))) / (2.0 * a2)
    dv = np.where(dv_short < a_max * a_max / j_max, dv_short, dv_long)
    return w + np.maximum(dv, 0.0) * (1.0 - 1e-9)


def stop_distance(v: float, a_max: float, j_max: float) -> float:
    """Distance [m] to stop from ``(v, a = 0)`` with jerk-limited braking."""
    if v <= 0.0:
        return 0.0
    if v >= a_max * a_max / j_max:
        return 0.5 * v * (v / a_max + a_max / j_max)
    return v * math.sqrt(v / j_max)


def _brake_pass(ue: np.ndarray, acc: np.ndarray, jerk: np.ndarray, h: float,
                b0: np.ndarray | None = None) -> np.ndarray:
    """One pass over the node pairs ``i < k`` of a grid with step ``h``.

    Without ``b0``: the direct envelope, the highest speed at node i from which a brake (with
    the lowest A and J between i and k) reaches every ``ue[k]`` by node k. With ``b0`` (a valid
    envelope): ``b0`` raised by chaining, as a brake may also end at any node k ahead at
    ``b0[k]`` with zero acceleration (from where ``b0``'s own brake goes on), if it honours
    every ``ue`` up to k with the lowest limits up to k only. So a slow stretch with low limits
    (a tight corner) costs its own low limits only once the feed is in it.
    """
    n1 = ue.size
    reach = stop_distance(float(ue.max()), float(acc.min()), float(jerk.min()))
    width = int(min(n1 - 1, math.ceil(reach / h) + 2))
    a_w = acc.copy()
    j_w = jerk.copy()
    pref = ue.copy()
    best = None if b0 is None else b0.copy()
    for k in range(1, width + 1):
        m = n1 - k
        a_w = np.minimum(a_w[:m], acc[k:])
        j_w = np.minimum(j_w[:m], jerk[k:])
        pref[:m] = np.minimum(pref[:m], speed_for_distance(k * h, ue[k:], a_w, j_w))
        if best is not None and b0 is not None:
            cand = np.minimum(pref[:m], speed_for_distance(k * h, b0[k:], a_w, j_w))
            best[:m] = np.maximum(best[:m], cand)
    return pref if best is None else best


CHAIN_PASSES = 2
"""Chaining passes of :func:`_brake_pass` over the look-ahead envelope [-]."""


def brake_envelope(u_lim: np.ndarray, acc: np.ndarray, jerk: np.ndarray, ds: float,
                   v_end: float = 0.0, coarse: int = 4, chain: int = CHAIN_PASSES
                   ) -> np.ndarray:
    """B(s): highest speed at zero acceleration that can still honour U ahead and the end.

    For every pair of nodes ``i < c`` the brake from node i must reach ``U(c)`` by node c with
    the lowest acceleration and jerk limits between them, and ``v_end`` at the last node. The
    speed limits are handled on a grid ``coarse`` times coarser with cell minima (then refined
    conservatively); the end exactly. ``chain`` passes of :func:`_brake_pass` then raise it
    where a brake may end in front of a slow stretch with lower limits.
    """
    n1 = u_lim.size
    # the end: exact, with the lowest limits from each node to the end
    a_suf = np.minimum.accumulate(acc[::-1])[::-1]
    j_suf = np.minimum.accumulate(jerk[::-1])[::-1]
    dist = (n1 - 1 - np.arange(n1)) * ds
    end = speed_for_distance(dist, min(v_end, float(u_lim[-1])), a_suf, j_suf)
    if coarse <= 1 or n1 < 8 * coarse:
        b_f = _brake_pass(u_lim, acc, jerk, ds)
        for _ in range(chain):
            b_f = _brake_pass(u_lim, acc, jerk, ds, b_f)
        return np.minimum(b_f, end)
    nc = (n1 - 1 + coarse - 1) // coarse
    pad = nc * coarse + 1 - n1
    up = np.r_[u_lim, np.full(pad, u_lim[-1])]
    ap = np.r_[acc, np.full(pad, acc[-1])]
    jp = np.r_[jerk, np.full(pad, jerk[-1])]
    # coarse node c (fine node c * coarse) stands for the cell of fine nodes
    # (c - 1) * coarse + 1 .. c * coarse, whose lowest U is put at its start
    cells_u = np.r_[up[0], up[1:].reshape(nc, coarse).min(axis=1)]
    cells_a = np.r_[ap[0], ap[1:].reshape(nc, coarse).min(axis=1)]
    cells_j = np.r_[jp[0], jp[1:].reshape(nc, coarse).min(axis=1)]
    # limits of a coarse interval: the lower of its two cells
    lim_a = np.minimum(cells_a, np.r_[cells_a[1:], cells_a[-1]])
    lim_j = np.minimum(cells_j, np.r_[cells_j[1:], cells_j[-1]])
    b_c = _brake_pass(cells_u, lim_a, lim_j, coarse * ds)
    for _ in range(chain):
        b_c = _brake_pass(cells_u, lim_a, lim_j, coarse * ds, b_c)
    # refine: from fine node i, reach the next coarse node's envelope by it, under the cell's U
    i = np.arange(n1)
    c_next = np.minimum((i + coarse - 1) // coarse, nc)
    d = (c_next * coarse - i) * ds
    brake = np.minimum.reduce([u_lim, cells_u[c_next], end,
                               speed_for_distance(d, b_c[c_next], cells_a[c_next],
                                                  cells_j[c_next])])
    on_node = c_next * coarse == i
    brake[on_node] = np.minimum(brake[on_node], b_c[c_next[on_node]])
    return brake


def _cubic_speed(a3: np.ndarray, b: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Positive root v of ``a3 v^3 + b v = r`` (a3, b >= 0, r > 0), elementwise."""
    v = np.minimum(np.cbrt(r / np.maximum(a3, 1e-300)), r / np.maximum(b, 1e-300))
    v = np.minimum(v, _BIG)
    for _ in range(30):
        f = a3 * v * v * v + b * v - r
        v = v - f / (3.0 * a3 * v * v + b + 1e-300)
    return np.maximum(v, 0.0)


@dataclass(frozen=True, eq=False)
class PathTable:
    """Sampled CP block: geometry, joints and the feed limits on a uniform grid."""

    length: float
    """Parameter length [m]."""
    ds: float
    """Grid step [m]."""
    elbow: int
    x_coef: np.ndarray
    """Quintic Hermite coefficients of X per cell, (n, 6, 7)."""
    q_coef: np.ndarray
    """Quintic Hermite coefficients of theta per cell, (n, 6, 7)."""
    x_nodes: np.ndarray
    """X at the nodes, (n + 1, 7)."""
    q_nodes: np.ndarray
    """theta at the nodes, (n + 1, 7)."""
    vel_lim: np.ndarray
    """U(s): path speed limit [m/s], (n + 1,)."""
    acc_lim: np.ndarray
    """A(s): path acceleration limit [m/s^2], (n + 1,)."""
    jerk_lim: np.ndarray
    """J(s): path jerk limit [m/s^3], (n + 1,)."""
    brake: np.ndarray
    """B(s): braking envelope [m/s], (n + 1,)."""
    min_vel: RangeMin
    min_acc: RangeMin
    min_jerk: RangeMin
    nominal_time: float
    """Estimated duration at 100 % override from rest [s]."""
    speed_levels: tuple[float, ...] = ()
    """Path speeds [m/s], rising, of the tables in ``level_acc``."""
    level_acc: tuple[list[float], ...] = ()
    """Per speed level: the path acceleration [m/s^2] every coordinate allows at any speed up
    to that level (with ``|j| <= J``), the lowest over the stretch a ramp of the acceleration
    to zero covers from each node on, never below A(s). The feed may speed up harder than A(s)
    at low speed with it; one list per level, (n + 1,)."""

    @property
    def nodes(self) -> int:
        """Number of grid cells."""
        return int(self.x_coef.shape[0])

    @cached_property
    def lists(self) -> tuple[list[float], list[float], list[float], list[float]]:
        """U, B, A, J as Python lists (fast scalar access in the cycle)."""
        return (self.vel_lim.tolist(), self.brake.tolist(), self.acc_lim.tolist(),
                self.jerk_lim.tolist())

    def node(self, s: float) -> int:
        """Nearest grid node of ``s``."""
        i = int(s / self.ds + 0.5)
        return 0 if i < 0 else min(i, self.nodes)

    def start_state(self, s: float = 0.0, v: float = 0.0, a: float = 0.0
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ACS ``(theta, dtheta, ddtheta)`` at path state ``(s, v, a)``."""
        _, q, q1, q2 = self.evaluate(s)
        return q, q1 * v, q2 * v * v + q1 * a

    def evaluate(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(X, theta, theta', theta'')`` interpolated at ``s`` (theta from the table)."""
        n = self.nodes
        u = s / self.ds
        i = min(max(int(u), 0), n - 1)
        t = min(max(u - i, 0.0), 1.0)
        t2 = t * t
        t3 = t2 * t
        basis = np.array([[1.0, t, t2, t3, t3 * t, t3 * t2],
                          [0.0, 1.0, 2 * t, 3 * t2, 4 * t3, 5 * t3 * t],
                          [0.0, 0.0, 2.0, 6 * t, 12 * t2, 20 * t3]])
        x = basis[0] @ self.x_coef[i]
        qq = basis @ self.q_coef[i]
        return x, qq[0], qq[1] / self.ds, qq[2] / (self.ds * self.ds)

    def evaluate_many(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray]:
        """Vectorized :meth:`evaluate` for an array of ``s``: shapes (m, 7)."""
        s = np.asarray(s, dtype=float).reshape(-1)
        u = s / self.ds
        i = np.clip(u.astype(int), 0, self.nodes - 1)
        t = np.clip(u - i, 0.0, 1.0)[:, None]
        k = np.arange(6)[None, :]
        p0 = t**k
        p1 = np.where(k >= 1, k * t ** np.maximum(k - 1, 0), 0.0)
        p2 = np.where(k >= 2, k * (k - 1) * t ** np.maximum(k - 2, 0), 0.0)
        xc = self.x_coef[i]
        qc = self.q_coef[i]
        x = np.einsum("mk,mkj->mj", p0, xc)
        q = np.einsum("mk,mkj->mj", p0, qc)
        q1 = np.einsum("mk,mkj->mj", p1, qc) / self.ds
        q2 = np.einsum("mk,mkj->mj", p2, qc) / (self.ds * self.ds)
        return x, q, q1, q2


def _describe_failure(path: GeometricPath, s: float, x: np.ndarray, p: RobotParams, elbow: int,
                      status: int) -> str:
    return (f"{path.describe(s)} at {s * 1e3:.1f} mm along the path: "
            f"{explain_ik(x, p, elbow, status)}")


def _fine_derivatives(path: GeometricPath, s: np.ndarray, x: np.ndarray, q: np.ndarray,
                      tcp: np.ndarray, p: RobotParams, elbow: int) -> tuple[np.ndarray, ...]:
    """First and second s-derivatives of X, theta and the TCP at the nodes.

    Differences over a step far below the grid's (central inside, one-sided at the ends), so
    that a jump of the third derivative between nodes does not leak into the node values.
    """
    n1 = s.size
    length = float(s[-1])
    h = min(2e-5, 0.02 * length / max(n1 - 1, 1))
    a_off = np.full(n1, -h)
    b_off = np.full(n1, h)
    a_off[0], b_off[0] = h, 2 * h
    a_off[-1], b_off[-1] = -h, -2 * h
    xa, ta = path.evaluate(s + a_off)
    xb, tb = path.evaluate(s + b_off)
    qa, sa = inverse_kinematics_codes(xa, p, elbow)
    qb, sb = inverse_kinematics_codes(xb, p, elbow)
    bad = (sa != 0) | (sb != 0)
    qa = np.where(bad[:, None], q, qa)
    qb = np.where(bad[:, None], q, qb)

    def diff(y: np.ndarray, ya: np.ndarray, yb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d1 = (yb - ya) / (2 * h)
        d2 = (yb - 2 * y + ya) / (h * h)
        # ends: points y, ya = y(+-h), yb = y(+-2h)
        for k, sign in ((0, 1.0), (n1 - 1, -1.0)):
            d1[k] = sign * (-3 * y[k] + 4 * ya[k] - yb[k]) / (2 * h)
            d2[k] = (y[k] - 2 * ya[k] + yb[k]) / (h * h)
        return d1, d2

    x1, x2 = diff(x, xa, xb)
    q1, q2 = diff(q, qa, qb)
    t1, t2 = diff(tcp, ta, tb)
    if np.any(bad):  # rare: a neighbour just outside the range; use the grid there
        g1, g2, _ = fd_derivatives(q, float(s[1] - s[0]))
        q1 = np.where(bad[:, None], g1, q1)
        q2 = np.where(bad[:, None], g2, q2)
    return x1, x2, q1, q2, t1, t2


def _radius(d2: np.ndarray) -> np.ndarray:
    """Turn radius ``1 / |tcp''(s)|`` [m] from second s-derivatives of the TCP (n, 3)."""
    return 1.0 / np.maximum(np.linalg.norm(d2, axis=1), 1e-12)


def turn_radii(s: np.ndarray, t1: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """Turn radius estimate [m] of the TCP path at the nodes ``s``: ``1 / |tcp''(s)|``.

    ``t1``, ``t2`` are the TCP's first and second s-derivatives at the nodes (over +-20 µm).
    For a path in TCP arc length this is the radius of curvature; where the parameter is not
    the arc length (a blend that reverses along its line, a turn of the wrist) it is the scale
    on which the TCP's direction and speed change, which the grid must resolve. The node's own
    value is lowered to ``ds / |t1(i + 1) - t1(i)|`` of either cell, an upper bound of the
    smallest radius within the cell: a near-cusp between nodes cannot hide (its tangent
    reverses).
    """
    ds = np.diff(s)
    cell = ds / np.maximum(np.linalg.norm(np.diff(t1, axis=0), axis=1), 1e-300)
    return np.minimum.reduce([_radius(t2), np.r_[cell, np.inf], np.r_[np.inf, cell]])


def _sharpest_turn(path: GeometricPath, s: float, ds: float) -> float:
    """Smallest turn radius [m] within ``ds`` of ``s`` (for messages).

    Second differences on grids 500 times finer, zoomed in on the sharpest place until the
    radius found spans 50 steps (or 1 nm).
    """
    lo, hi = max(s - ds, 0.0), min(s + ds, path.length)
    best = math.inf
    for _ in range(4):
        ss = np.linspace(lo, hi, 1001)
        _, tcp = path.evaluate(ss)
        step = float(ss[1] - ss[0])
        r = _radius((tcp[2:] - 2.0 * tcp[1:-1] + tcp[:-2]) / (step * step))
        k = int(np.argmin(r))
        best = min(best, float(r[k]))
        if r[k] >= 50 * step or step < 1e-9:
            break
        lo, hi = max(float(ss[k]) - step, 0.0), min(float(ss[k + 2]) + step, path.length)
    return best


def _turn_refused(path: GeometricPath, s: float, radius: float, allowed: float) -> PlanningError:
    found = f"{radius * 1e3:.3f} mm" if radius >= 1e-6 else "less than 0.001 mm"
    return PlanningError(
        f"{path.describe(s)} at {s * 1e3:.1f} mm along the path: the TCP path turns with a "
        f"radius of {found}, below the smallest turn radius the feed can follow, "
        f"{allowed * 1e3:.3f} mm: {path.turn_hint(s)}")


def _time_estimate(brake: np.ndarray, acc: np.ndarray, jerk: np.ndarray, ds: float,
                   v_start: float) -> float:
    """Duration [s] of the forward acceleration pass under the envelope, plus jerk ramps."""
    n1 = brake.size
    two_a_ds = (2.0 * acc * ds).tolist()
    bl = (brake**2).tolist()
    fl = [0.0] * n1
    cur = v_start * v_start
    for i in range(n1):
        if i:
            cur = cur + two_a_ds[i - 1]
        if cur > bl[i]:
            cur = bl[i]
        fl[i] = cur
    v = np.sqrt(np.asarray(fl))
    cell = np.minimum(2.0 * ds / np.maximum(v[1:] + v[:-1], 1e-12),
                      2.0 * np.sqrt(2.0 * ds / acc[:-1]))
    return float(np.sum(cell) + np.median(acc / jerk))


SPEED_LEVELS = 12
"""Number of speed levels with their own acceleration limits (see ``PathTable.level_acc``)."""


def _level_accelerations(u_lim: np.ndarray, acc: np.ndarray, jerk: np.ndarray, a1: np.ndarray,
                         a2: np.ndarray, a3: np.ndarray, am: np.ndarray, jm: np.ndarray,
                         ds: float) -> tuple[tuple[float, ...], tuple[list[float], ...]]:
    """Acceleration limits of the path at speed levels (for :attr:`PathTable.level_acc`).

    At a speed ``v <= w`` a path acceleration ``a`` keeps coordinate k within its limits if
    ``|y'| a + |y''| w^2 <= a_max`` and ``|y'''| w^3 + 3 |y''| w a + |y'| J <= j_max``: the
    speed-dependent terms need less room at low speed, so the path may speed up harder there.
    Each level's values are the lowest within 2 nodes behind and over the stretch a ramp of
    the acceleration to zero (with the lowest J) covers at that speed; never below A(s).
    """
    n1 = u_lim.size
    top = float(u_lim.max())

    def widen(y: np.ndarray) -> np.ndarray:
        return np.maximum.reduce([y, np.r_[y[1:], y[-1:]], np.r_[y[:1], y[:-1]],
                                  np.r_[y[2:], y[-2:]], np.r_[y[:2], y[:-2]]])

    b1, b2 = widen(a1), widen(a2)
    j_lo = float(jerk.min())
    idx = np.arange(n1)
    levels: list[float] = []
    out: list[list[float]] = []
    for k in range(1, SPEED_LEVELS + 1):
        w = top * k / SPEED_LEVELS
        room_j = jm[None, :] - b1 * jerk[:, None] - a3 * w**3
        lim_a = np.where(b1 > 1e-12, (am[None, :] - b2 * w * w) / np.maximum(b1, 1e-12), _BIG)
        lim_j = np.where(b2 * w > 1e-12, room_j / np.maximum(3.0 * b2 * w, 1e-12), _BIG)
        lim_j = np.where(room_j > 0.0, lim_j, 0.0)
        lim = np.clip(np.minimum(lim_a, lim_j).min(axis=1), 0.0, 50.0)
        lim = np.maximum(lim, acc)
        reach = 1.5 * w * float(lim.max()) / j_lo + 2 * ds
        width = int(min(n1 - 1, math.ceil(reach / ds) + 2))
        lim = RangeMin(lim).query(np.maximum(idx - 2, 0), np.minimum(idx + width, n1 - 1))
        levels.append(w)
        out.append(np.maximum(lim, acc).tolist())
    return tuple(levels), tuple(out)


def build_table(path: GeometricPath, p: RobotParams = DEFAULT_PARAMS, elbow: int = 1,
                margins: FeedMargins = DEFAULT_MARGINS, v_end: float = 0.0,
                ds_target: float = DS_TARGET, tcp_velocity_limit: float | None = None,
                v_start: float = 0.0) -> PathTable:
    """Sample a CP block and derive its feed limits (see the module docstring).

    Args:
        path: the block's geometry.
        p: robot parameters.
        elbow: elbow branch kept along the whole block.
        margins: safety fraction of the limits and the shares tried for the path.
        v_end: path speed at the end [m/s]; 0 stops there.
        ds_target: wanted grid step [m].
        tcp_velocity_limit: cap on the TCP speed [m/s] (e.g. manual mode); default the robot's.
        v_start: path speed at the start [m/s], for the duration estimate.

    Raises:
        PlanningError: a pose on the path is unreachable, singular or outside a joint limit,
            the joints jump between grid nodes (a singularity is crossed), or the TCP path turns
            tighter than :data:`MIN_TURN_RADIUS` (naming the segment, the place along the path,
            the radius found and the one allowed).
    """
    from agebot_core.planning.paths import ORIENTATION_RADIUS

    length = float(path.length)
    ds_want = ds_target
    ds_min = MIN_TURN_RADIUS / TURN_STEPS
    for _ in range(8):  # finer passes until the grid resolves the tightest turn
        n = int(min(max(16, math.ceil(length / ds_want)), MAX_NODES))
        ds = length / n
        s = np.arange(n + 1) * ds
        s[-1] = length
        x, tcp = path.evaluate(s)
        q, status = inverse_kinematics_codes(x, p, elbow)
        bad = np.flatnonzero(status)
        if bad.size:
            k = int(bad[0])
            raise PlanningError(_describe_failure(path, float(s[k]), x[k], p, elbow,
                                                  int(status[k])))
        jump = np.abs(np.diff(q, axis=0)).max(axis=1)
        if jump.max() > max(0.05, 200 * ds):
            k = int(np.argmax(jump))
            raise PlanningError(f"{path.describe(float(s[k]))} at {s[k] * 1e3:.1f} mm along "
                                "the path: the joints jump by "
                                f"{math.degrees(jump[k]):.1f} deg between two points "
                                f"{ds * 1e3:.2f} mm apart (the path crosses a singularity)")
        x1, x2, q1, q2, t1, t2 = _fine_derivatives(path, s, x, q, tcp, p, elbow)
        q3 = np.gradient(q2, ds, axis=0)
        # the grid must resolve the tightest turn of the TCP path (TURN_STEPS per radius); a
        # turn tighter than MIN_TURN_RADIUS (or than a grid of MAX_NODES resolves) is refused
        radius = turn_radii(s, t1, t2)
        k = int(np.argmin(radius))
        allowed = max(MIN_TURN_RADIUS, 0.7 * TURN_STEPS * length / MAX_NODES)
        if radius[k] < allowed:
            r_k = min(float(radius[k]), _sharpest_turn(path, float(s[k]), ds))
            raise _turn_refused(path, float(s[k]), r_k, allowed)
        finer = float(radius[k]) / TURN_STEPS
        if finer >= 0.7 * ds or n >= MAX_NODES:
            break
        # at least halve the step: the finest grid (ds_min) resolves MIN_TURN_RADIUS
        ds_want = max(min(finer, 0.5 * ds), ds_min)
    # third derivatives jump at knots and blend ends, and peak between nodes in tight turns:
    # a margin on top of the grid values
    q3 = q3 * 1.1

    m = margins
    v_tcp_cap = p.tcp_max_velocity if tcp_velocity_limit is None else min(
        tcp_velocity_limit, p.tcp_max_velocity)
    a_tcp = m.safety * p.tcp_max_acceleration
    j_tcp = m.safety * p.tcp_max_jerk
    tiny = 1e-12

    def safe_div(a: np.ndarray | float, b: np.ndarray) -> np.ndarray:
        return np.where(b > tiny, a / np.maximum(b, tiny), _BIG)

    # coordinates: the 7 joints and the TCP arc length sigma, whose derivatives are the
    # tangential TCP speed, acceleration and jerk
    tp1 = np.linalg.norm(t1, axis=1)
    tang = t1 / np.maximum(tp1, tiny)[:, None]
    p2t = np.sum(t2 * tang, axis=1)
    p2n = np.linalg.norm(t2 - p2t[:, None] * tang, axis=1)
    p3t = np.gradient(p2t, ds)
    a1 = np.abs(np.column_stack([q1, tp1]))
    a2 = np.abs(np.column_stack([q2, p2t]))
    a3 = np.abs(np.column_stack([q3, p3t]))
    a3 = np.maximum.reduce([a3, np.r_[a3[1:], a3[-1:]], np.r_[a3[:1], a3[:-1]],
                            np.r_[a3[2:], a3[-2:]], np.r_[a3[:2], a3[:-2]]])
    am = np.concatenate([m.safety * p.max_acceleration, [a_tcp]])
    jm = np.concatenate([m.safety * p.max_jerk, [j_tcp]])
    vj = m.safety * p.max_velocity

    speed = np.minimum(path.speed_at(s), v_tcp_cap) * m.safety
    ori_rate = np.maximum(np.abs(x1[:, 3]), np.linalg.norm(x1[:, 4:], axis=1))
    lever = np.maximum(tp1, ORIENTATION_RADIUS * ori_rate)
    u_base = np.minimum.reduce([
        safe_div(speed, lever),
        np.sqrt(safe_div(a_tcp, p2n)),
        safe_div(vj, a1[:, :7]).min(axis=1),
        np.full(n + 1, 10.0),
    ])
    idx = np.arange(n + 1)
    a_top = np.minimum(safe_div(am, a1).min(axis=1), 50.0)
    j_top = np.minimum(safe_div(jm, a1).min(axis=1), 2000.0)
    top_window = max(3, math.ceil(0.05 / ds))
    a_top = RangeMin(a_top).query(np.maximum(idx - top_window, 0),
                                  np.minimum(idx + top_window, n))
    j_top = RangeMin(j_top).query(np.maximum(idx - top_window, 0),
                                  np.minimum(idx + top_window, n))

    def speed_limit(acc: np.ndarray, jerk: np.ndarray) -> np.ndarray:
        room_a = np.maximum(am[None, :] - a1 * acc[:, None], 0.0)
        room_j = np.maximum(jm[None, :] - a1 * jerk[:, None], 0.0)
        u = np.minimum.reduce([
            u_base,
            np.sqrt(safe_div(room_a, a2)).min(axis=1),
            _cubic_speed(a3, 3.0 * a2 * acc[:, None], np.maximum(room_j, 1e-12)).min(axis=1),
        ])
        # hold between nodes and over a cycle's travel
        u = np.minimum.reduce([u, np.r_[u[1:], u[-1]], np.r_[u[0], u[:-1]],
                               np.r_[u[2:], u[-2:]], np.r_[u[:2], u[:-2]]])
        return np.maximum(u, 1e-4)

    def limits(alpha: float, eta: float) -> tuple[float, tuple[np.ndarray, ...]]:
        # where the speed-dependent terms need the room (tight curves), give the path less
        # acceleration and jerk: at most what keeps the speed limit near its best there
        acc = alpha * a_top
        jerk = eta * j_top
        u_best = speed_limit(0.05 * acc, 0.05 * jerk)
        cap = 0.05 * np.ones(n + 1)
        for frac in (0.08, 0.12, 0.18, 0.25, 0.35, 0.5, 0.7, 1.0):
            keep = speed_limit(frac * acc, frac * jerk) >= m.corner_speed * u_best
            cap = np.where(keep, frac, cap)
        cap = RangeMin(cap).query(np.maximum(idx - 2, 0), np.minimum(idx + 2, n))
        acc = acc * cap
        jerk = jerk * cap
        u = speed_limit(acc, jerk)
        # the acceleration must come down before a lower limit; it changes by at least
        # J ds / U per node, so walk backwards
        acc_l = acc.tolist()
        step = (jerk * ds / u).tolist()
        for i in range(n - 1, -1, -1):
            lim = acc_l[i + 1] + step[i]
            if lim < acc_l[i]:
                acc_l[i] = lim
        acc_f = np.asarray(acc_l)
        acc_f = np.minimum(acc_f, np.r_[acc_f[0], acc_f[:-1]])
        brake = brake_envelope(u, acc_f, jerk, ds, v_end)
        return _time_estimate(brake, acc_f, jerk, ds, v_start), (u, acc_f, jerk, brake)

    # the shares of the axis limits given to the path's own acceleration and jerk (the rest is
    # left to the speed-dependent terms): the pair with the shortest estimated time
    best: tuple[float, tuple[np.ndarray, ...]] | None = None
    best_share = m.shares[0]
    for share in m.shares:
        est, arrays = limits(share, share)
        if best is None or est < best[0]:
            best, best_share = (est, arrays), share
    assert best is not None
    for eta in (0.5 * best_share, min(0.97, 1.6 * best_share)):
        est, arrays = limits(best_share, eta)
        if est < best[0]:
            best = (est, arrays)
    nominal, (u_lim, acc_f, jerk_f, brake) = best
    levels, level_acc = _level_accelerations(u_lim, acc_f, jerk_f, a1, a2, a3, am, jm, ds)

    table = PathTable(
        length=length, ds=ds, elbow=elbow,
        x_coef=quintic_coefficients(x, x1, x2, ds),
        q_coef=quintic_coefficients(q, q1, q2, ds),
        x_nodes=x, q_nodes=q,
        vel_lim=u_lim, acc_lim=acc_f, jerk_lim=jerk_f, brake=brake,
        min_vel=RangeMin(u_lim), min_acc=RangeMin(acc_f), min_jerk=RangeMin(jerk_f),
        nominal_time=nominal, speed_levels=levels, level_acc=level_acc,
    )
    _ = table.lists
    return table


# ---------------------------------------------------------------------------------------------
# run time


def _lowest_velocity(traj: Trajectory) -> float:
    """Lowest velocity [m/s] of a 1-DoF ruckig trajectory (exact, over its constant-jerk
    phases and its brake pre-phases)."""
    prof = traj.profiles[0][0]
    phases = [(prof.brake.t[k], prof.brake.j[k], prof.brake.a[k], prof.brake.v[k])
              for k in range(2)]
    phases += [(prof.t[k], prof.j[k], prof.a[k], prof.v[k]) for k in range(7)]
    low = prof.v[7]
    for t, j, a, v in phases:
        if t <= 0.0:
            continue
        low = min(low, v, v + a * t + 0.5 * j * t * t)
        if j != 0.0 and 0.0 < -a / j < t:
            low = min(low, v - 0.5 * a * a / j)
    return low


class FeedStatus(IntEnum):
    """State of a :class:`FeedrateGenerator` after a cycle."""

    MOVING = 0
    HOLD = 1
    """Standing still before the end (override 0, pause or stop)."""
    DONE = 2
    """At the end of the path, at rest."""


class FeedrateGenerator:
    """Online time law of one :class:`PathTable`: call :meth:`step` once per cycle."""

    def __init__(self, table: PathTable, dt: float = 0.0005, s: float = 0.0, v: float = 0.0,
                 a: float = 0.0) -> None:
        """Start at path state ``s`` [m], ``v`` [m/s], ``a`` [m/s^2]."""
        self.table = table
        self.dt = dt
        self.s = float(s)
        self.v = float(v)
        self.a = float(a)
        self.override = 1.0
        """Feed override 0..1 applied to U(s)."""
        self.stopping = False
        """True: brake to standstill along the path and hold."""
        self.status = FeedStatus.MOVING
        self.jerk = 0.0
        """Path jerk of the last cycle [m/s^3]."""
        self._n = table.nodes
        self._inv_ds = 1.0 / table.ds
        self._u, self._b, self._acc, self._jerk = table.lists
        self._len = table.length
        self._otg = Ruckig(1, dt)
        self._inp = InputParameter(1)
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_acceleration = [0.0]
        self._out = OutputParameter(1)
        self._final: Trajectory | None = None
        self._final_t = 0.0
        self._final_wait = 0
        self._slow = 0
        self._stall_cycles = max(1, int(STALL_TIME / dt))
        self._min_vel = table.min_vel.query1
        self._min_jerk = table.min_jerk.query1
        self._min_acc = table.min_acc.query1
        self._levels = list(table.speed_levels)
        self._level_acc = table.level_acc

    # -- helpers -------------------------------------------------------------------------------

    def _node(self, s: float) -> int:
        i = int(s * self._inv_ds + 0.5)
        return 0 if i < 0 else (self._n if i > self._n else i)

    def _ramp_jerk(self, s: float, v: float, a: float, jerk: float) -> float:
        """Lowest jerk limit over the stretch a ramp of ``a`` to zero covers from ``s``."""
        n = self._n
        inv = self._inv_ds
        i = int(s * inv)
        i = 0 if i < 0 else (n if i > n else i)
        aa = a if a >= 0.0 else -a
        for _ in range(2):
            t = aa / jerk
            reach = (v + aa * t) * t if a >= 0.0 else v * t
            i0 = int((s + reach) * inv) + 2
            i0 = n if i0 > n else i0
            jerk = self._min_jerk(i, i0)
        return jerk

    def _safe(self, s: float, v: float, a: float, jerk: float) -> bool:
        """Can the state ``(s, v, a)`` still honour the envelope (B, U, no reversal)?

        With ``a >= 0`` the acceleration is ramped to zero first; the point reached must be
        under B and U must hold on the way. With ``a < 0`` the deceleration is ended at once:
        the speed then reached must be >= 0 and under B there. The ramps use the lowest jerk
        limit on their way (``jerk`` is the local one, a first guess of the way's length).
        """
        n = self._n
        aa = a if a >= 0.0 else -a
        jerk = self._ramp_jerk(s, v, a, jerk)
        t = aa / jerk
        if a >= 0.0:
            v0 = v + 0.5 * a * t
            s0 = s + v * t + 0.5 * a * t * t - jerk * t * t * t / 6.0
            top = v0
        else:
            v0 = v + 0.5 * a * t
            if v0 < -1e-12:
                return False
            s0 = s + v * t + 0.5 * a * t * t + jerk * t * t * t / 6.0
            top = v
        i = int(s * self._inv_ds)
        i0 = int(s0 * self._inv_ds) + 1
        i = 0 if i < 0 else (n if i > n else i)
        i0 = n if i0 > n else i0
        if top > self._min_vel(i, i0) * (1.0 + 1e-9):
            return False
        if aa > self._min_acc(i, i + 2 if i + 2 < n else n) * (1.0 + 1e-9):
            # above A(s): only while the speed stays under a level that allows it
            lv = bisect.bisect_left(self._levels, top)
            if lv >= len(self._levels) or aa > self._level_acc[lv][i] * (1.0 + 1e-9):
                return False
        if s0 >= self._len:
            return s0 <= self._len + 1e-9 and v0 <= self._b[n] + 1e-9
        j = int(s0 * self._inv_ds)
        b = self._b[j]
        if j < n and self._b[j + 1] < b:
            b = self._b[j + 1]
        return v0 <= b + 1e-9

    def _try_final(self, i: int) -> bool:
        """Plan the exact landing on the end; True when it stays under U."""
        table = self.table
        n = self._n
        inp = InputParameter(1)
        inp.current_position = [self.s]
        inp.current_velocity = [self.v]
        inp.current_acceleration = [self.a]
        inp.target_position = [self._len]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [max(min(table.min_vel.query1(i, n) * self.override,
                                    max(self.v, 0.01)), 1e-6)]
        inp.max_acceleration = [table.min_acc.query1(i, n)]
        inp.max_jerk = [table.min_jerk.query1(i, n)]
        inp.duration_discretization = DurationDiscretization.Discrete
        traj = Trajectory(1)
        try:
            res = Ruckig(1, self.dt).calculate(inp, traj)
        except RuckigError:
            return False
        if res not in (Result.Working, Result.Finished):
            return False
        # the path must never run backwards (a discrete duration can make ruckig overshoot)
        ext = traj.position_extrema[0]
        if (ext.min < self.s - 1e-10 or ext.max > self._len + 1e-10
                or _lowest_velocity(traj) < -1e-9):
            return False
        dur = traj.duration
        k = max(2, int(dur / (8 * self.dt)) + 1)
        for step in range(1, k + 1):
            pos, vel, _ = traj.at_time(dur * step / k)
            if pos[0] < self.s - 1e-9 or vel[0] < -1e-9:
                return False
            j = int(pos[0] * self._inv_ds)
            j = n if j > n else j
            lim = self._u[j]
            if j < n and self._u[j + 1] < lim:
                lim = self._u[j + 1]
            if vel[0] > lim * (1.0 + 1e-6):
                return False
        self._final = traj
        self._final_t = 0.0
        return True

    def _advance_final(self) -> FeedStatus:
        assert self._final is not None
        self._final_t += self.dt
        a_prev = self.a
        if self._final_t >= self._final.duration - 1e-9:
            self.s, self.v, self.a = self._len, 0.0, 0.0
            self.status = FeedStatus.DONE
        else:
            pos, vel, acc = self._final.at_time(self._final_t)
            self.s, self.v, self.a = pos[0], vel[0], acc[0]
            self.status = FeedStatus.MOVING
        self.jerk = (self.a - a_prev) / self.dt
        return self.status

    # -- the cycle ------------------------------------------------------------------------------

    def step(self) -> FeedStatus:
        """Advance one cycle; the new state is in ``s, v, a``.

        Raises:
            PlanningError: when the feed stalls (see :data:`STALL_TIME`); never expected.
        """
        if self.status == FeedStatus.DONE:
            return self.status
        dt = self.dt
        s, v, a = self.s, self.v, self.a
        if self._final is not None:  # the landing is itself a stop: a stop or hold lets it end
            return self._advance_final()
        n = self._n
        i = self._node(s)
        lo = int(s * self._inv_ds)
        lo = 0 if lo < 0 else (n if lo > n else lo)
        hi = lo + 2 if lo + 2 < n else n
        # the limits of the cells this cycle and the next ramp may touch
        acc = self.table.min_acc.query1(lo, hi)
        jerk = self._ramp_jerk(s, v, a, self._min_jerk(lo, hi))
        acc_run = acc
        if not self.stopping and self._levels:
            # speeding up at low speed may use more than A(s) (PathTable.level_acc): the most
            # a level allows from which the ramp to zero keeps the speed under that level
            ap = a if a > 0.0 else 0.0
            for lv in range(bisect.bisect_left(self._levels, v + 0.5 * ap * ap / jerk),
                            len(self._levels)):
                room = self._levels[lv] - v
                cand = self._level_acc[lv][lo]
                cap = math.sqrt(2.0 * jerk * room) if room > 0.0 else 0.0
                if cap < cand:
                    cand = cap
                if cand > acc_run:
                    acc_run = cand
        target = 0.0
        if not self.stopping:
            u = self._u[i]
            if i < n and self._u[i + 1] < u:
                u = self._u[i + 1]
            target = self.override * u
            if self.override > 1e-3:  # near the end: hand over to an exact landing
                ap = a if a > 0.0 else 0.0
                v0 = v + 0.5 * ap * ap / jerk
                remaining = self._len - s - v * ap / jerk
                a_e = self.table.min_acc.query1(i, n)
                j_e = self.table.min_jerk.query1(i, n)
                if remaining <= 0.002 or stop_distance(v0, a_e, j_e) >= 0.98 * remaining - 1e-7:
                    self._final_wait -= 1
                    if self._final_wait <= 0:
                        if self._try_final(i):
                            return self._advance_final()
                        self._final_wait = 20
        elif v <= 1e-9 and -1e-9 <= a <= 1e-9:
            self.v = self.a = self.jerk = 0.0
            self.status = FeedStatus.HOLD
            return self.status
        # a feed far below what it is asked for, for seconds, does not reach the end: report it
        # instead of creeping on forever (the loop then brakes and stops with an error)
        if target > 0.0 and v < STALL_RATIO * target:
            self._slow += 1
            if self._slow > self._stall_cycles:
                raise PlanningError(
                    f"the feed stalls at s = {s * 1e3:.3f} mm of {self._len * 1e3:.3f} mm: "
                    f"{v * 1e3:.3g} mm/s for {STALL_TIME:g} s, under "
                    f"{STALL_RATIO * target * 1e3:.3g} mm/s (a planner defect)")
        else:
            self._slow = 0
        inp = self._inp
        inp.current_position = [s]
        inp.current_velocity = [v]
        inp.current_acceleration = [a]
        inp.target_velocity = [target]
        inp.max_acceleration = [acc_run]
        inp.max_jerk = [jerk]
        try:
            res = self._otg.update(inp, self._out)
        except RuckigError:  # pragma: no cover - degenerate limits
            res = Result.Error
        if res in (Result.Working, Result.Finished):
            s1 = self._out.new_position[0]
            v1 = self._out.new_velocity[0]
            a1 = self._out.new_acceleration[0]
        else:  # pragma: no cover - ruckig refuses only invalid input
            s1, v1, a1 = s + v * dt, v, a
        if v1 < 0.0:
            v1 = 0.0
            s1 = max(s1, s)
        if not self._safe(s1, v1, a1, jerk):
            j_lo = min(max(-jerk, (-acc_run - a) / dt), jerk)
            s1, v1, a1 = self._largest_safe(s, v, a, j_lo, max(min((a1 - a) / dt, jerk), j_lo),
                                            jerk)
        if s1 > self._len:
            s1 = self._len
        self.jerk = (a1 - a) / dt
        self.s, self.v, self.a = s1, v1, a1
        if v1 <= 1e-9 and -1e-9 <= a1 <= 1e-9 and (self.stopping or self.override <= 0.0):
            self.v = self.a = 0.0
            self.status = FeedStatus.HOLD
        else:
            self.status = FeedStatus.MOVING
        if self.s >= self._len - 1e-12 and self.v <= 1e-9:
            self.s, self.v, self.a = self._len, 0.0, 0.0
            self.status = FeedStatus.DONE
        return self.status

    def _largest_safe(self, s: float, v: float, a: float, j_lo: float, j_hi: float,
                      jerk: float) -> tuple[float, float, float]:
        """Next state under the largest constant jerk in [j_lo, j_hi] that stays safe.

        When none is safe: keep braking (``j_lo``), but never so hard that the path would have
        to run backwards before the deceleration is ended.
        """
        dt = self.dt
        dt2 = 0.5 * dt * dt
        dt3 = dt * dt * dt / 6.0

        def state(j: float) -> tuple[float, float, float]:
            return s + v * dt + a * dt2 + j * dt3, v + a * dt + j * dt2, a + j * dt

        if self._safe(*state(j_lo), jerk):
            lo, hi = j_lo, j_hi
            for _ in range(10):
                mid = 0.5 * (lo + hi)
                if self._safe(*state(mid), jerk):
                    lo = mid
                else:
                    hi = mid
        else:
            lo = j_lo
            s1, v1, a1 = state(lo)
            if a1 < 0.0 and v1 - 0.5 * a1 * a1 / jerk < 0.0:
                lo, hi = j_lo, jerk
                for _ in range(12):
                    mid = 0.5 * (lo + hi)
                    s1, v1, a1 = state(mid)
                    if a1 < 0.0 and v1 - 0.5 * a1 * a1 / jerk < 0.0:
                        lo = mid
                    else:
                        hi = mid
                lo = hi
        s1, v1, a1 = state(lo)
        return s1, max(v1, 0.0), a1

    def remaining_time(self) -> float:
        """Rough time to the end at the current override [s]."""
        if self.status == FeedStatus.DONE:
            return 0.0
        frac = max(0.0, 1.0 - self.s / self._len)
        k = max(self.override, 1e-3)
        return self.table.nominal_time * frac / k


def simulate(table: PathTable, dt: float = 0.0005, s0: float = 0.0, v0: float = 0.0,
             max_time: float = 3600.0) -> np.ndarray:
    """Run a generator to the end at 100 %; returns the states ``(t, s, v, a)``, (n, 4)."""
    gen = FeedrateGenerator(table, dt, s0, v0)
    rows = [(0.0, gen.s, gen.v, gen.a)]
    k = 0
    limit = int(max_time / dt)
    while gen.status != FeedStatus.DONE and k < limit:
        gen.step()
        k += 1
        rows.append((k * dt, gen.s, gen.v, gen.a))
    if gen.status != FeedStatus.DONE:  # pragma: no cover - would be a planner bug
        raise PlanningError(f"the feed did not reach the end within {max_time} s")
    return np.asarray(rows)


__all__ = [
    "DEFAULT_MARGINS",
    "DS_TARGET",
    "MIN_TURN_RADIUS",
    "STALL_RATIO",
    "STALL_TIME",
    "TURN_STEPS",
    "FeedMargins",
    "FeedStatus",
    "FeedrateGenerator",
    "GeometricPath",
    "PathTable",
    "RangeMin",
    "brake_envelope",
    "build_table",
    "fd_derivatives",
    "quintic_coefficients",
    "simulate",
    "speed_for_distance",
    "stop_distance",
    "turn_radii",
]
