"""Feedrate control: the time law ``s(t)`` of a CP path under path and axis limits.

Planning (once per block of blended CP segments, :func:`build_table`) samples the path on a
fine grid (1 mm; finer for turns tighter than 20 grid steps), solves the IK of every grid pose
in one batch (keeping the start's elbow branch) and takes the derivatives of X, theta and the
TCP position at the nodes by differences over 20 µm. Every joint and the TCP arc length sigma
are "coordinates" y(s) with y', y'', y''' known per node; their rates are
``y' v``, ``y'' v^2 + y' a`` and ``y''' v^3 + 3 y'' v a + y' j`` for the path speed v,
acceleration a and jerk j. The room the axes leave the path's own a and j shrinks with v, so
the plan gives the path speed-dependent limits:

- ``vel_lim`` U(s): the highest speed at which every coordinate keeps its velocity limit and
  still leaves the path a ``reserve`` share of its acceleration and jerk at rest (to speed up,
  brake and follow the curvature there), plus the programmed TCP speed, the TCP normal
  acceleration and the turning rate. In closed form per node (each coordinate's limits are a
  square root and two cubics in v: :func:`cubic_root`), checked against the limits it stands
  for, by bisection where that check fails;
- speed levels ``level_speed`` w_l (fractions of the highest U): per level, A_l(s) and
  J_l(s), the path acceleration and jerk every coordinate allows at every speed up to
  ``min(w_l, U(s))`` (``|y''| w^2 + |y'| A <= a_max``, ``|y'''| w^3 + 3 |y''| w A + |y'| J <=
  j_max``, A no longer than ``ramp_time`` ramps of J). A_l is walked backwards so that the
  acceleration can always come down in time at the lowest J a ramp meets. The top level's
  limits (valid at every speed up to U) are ``acc_lim`` A(s) and ``jerk_lim`` J(s);
- ``brake`` B(s): the look-ahead envelope. From ``(s, v <= B(s), a = 0)`` a jerk-limited
  brake reaches every U ahead in time and stops at the end. The fastest brake into each node
  is integrated backwards with the limits of every node it passes, at the speed level of its
  speed there (compiled: ``_feed_cycle.brake_curves``), so a slow stretch with low limits (a
  tight corner) costs its low A and J only in the part of a brake that is in it; with the
  same limits everywhere B is within 3 % under the closed-form brake;
- the reserve is the one of ``FeedMargins.reserves`` whose feed is fastest (simulated on a
  2 ms cycle).

Run time (:class:`FeedrateGenerator`, once per 0.5 ms cycle): a 1-DoF ruckig velocity step
towards ``override * U(s)`` (0 for a stop) is taken if the state it leads to is *safe*: it keeps
the acceleration limit of the lowest speed level that holds up to the top speed of its ramp to
zero acceleration (at that level's jerk limit), and that ramp lands under B and U and never
needs the path to run backwards; a braking state is also safe when it lies on a brake from an
``a = 0`` state under B. Otherwise the largest constant jerk that keeps the state safe is found
by bisection, and when none is, the feed brakes with the limits of its speed. Near the end a
1-DoF ruckig position move lands exactly on ``(length, 0, 0)``. Override, pause and stop
therefore act at any cycle, jerk-limited, and never push an axis past a limit. A feed that
stays far below its wanted speed for seconds (a stall, never expected) raises a
:class:`PlanningError` instead of creeping on without end.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, replace
from enum import IntEnum
from functools import cached_property
from typing import Any

import numpy as np
from ruckig import (
    DurationDiscretization,
    InputParameter,
    Result,
    Ruckig,
    RuckigError,
    Trajectory,
)

from agebot_core.errors import PlanningError
from agebot_core.kinematics import explain_ik, inverse_kinematics_codes
from agebot_core.params import DEFAULT_PARAMS, RobotParams
from agebot_core.planning import _feed_cycle as fc
from agebot_core.planning._feed_cycle import HOLD_OVERRIDE, STALL_RATIO, stop_distance

DS_TARGET = 1e-3
"""Grid step of the path tables [m of parameter]."""
MAX_NODES = 200_000
"""Most grid nodes of one block (a 200 m path at 1 mm)."""
STALL_TIME = 2.0
"""A feed that runs below ``STALL_RATIO`` of its wanted speed this long [s] is a stall."""
MIN_TURN_RADIUS = 1e-3
"""Smallest turn radius [m] of a CP path: a tighter turn (a near-cusp of a NURBS whose control
polygon doubles back, a tiny blend zone at a sharp corner) is refused before any motion, as the
feed could not be planned within the axis limits there. It is ``TURN_STEPS`` of the finest grid
step ``MIN_TURN_RADIUS / TURN_STEPS``."""
JOIN_CELLS = 3
"""Grid cells on either side of a join (:meth:`GeometricPath.joins`) where the joints' third
derivatives get :data:`JOIN_MARGIN` [-]."""
JOIN_MARGIN = 1.1
"""Extra margin on the joints' third derivatives near a join [-], on top of the 10 % they
always get: they jump there, and the feed's 2 kHz jerk overshot the axis limit by up to 1.9 %
in the degreasing example's blends without it."""
TURN_STEPS = 20
"""Grid steps per turn radius the tables are refined to [-] (a turn counts as resolved from 14
steps on: 0.7 of it)."""


@dataclass(frozen=True)
class FeedMargins:
    """How the limits are shared out when the path is time-parametrized."""

    safety: float = 0.99
    """Fraction of every limit the plan may use [-]."""
    levels: tuple[float, ...] = (0.15, 0.3, 0.45, 0.58, 0.7, 0.8, 0.88, 0.94, 1.0)
    """Speed levels as rising fractions of the highest U, the last 1: each has its own path
    acceleration and jerk limits, valid at every speed up to it (the axes' speed-dependent
    terms y'' v^2 and y''' v^3 leave the path more room at lower speed) [-]."""
    ramp_time: float = 1.6
    """Longest ramp of the path acceleration from zero to its limit, in units of the axes'
    own (a_max / j_max along the path): a higher acceleration limit is not worth a lower
    jerk limit beyond it [-]."""
    reserves: tuple[float, ...] = (0.12, 0.2, 0.3)
    """Shares of the path's acceleration and jerk at rest still free at U(s) (to speed up,
    brake and follow the curvature there); the one whose feed is fastest is kept [-]."""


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
    """Minimum queries over index ranges of a fixed array, in O(1) and about 7 n floats.

    A sparse table over windows of up to ``BLOCK`` values answers ranges of up to
    ``2 BLOCK`` with two reads; a longer range is its first and last ``BLOCK`` values and the
    whole blocks of ``BLOCK`` between them, from a sparse table of the block minima; a range
    to the end reads the suffix minima. (A plain sparse table is ``n log2 n`` floats: 148 MB
    for the 21 tables of a 55k-node feed table, where this one is about 60 MB.)
    """

    BLOCK_BITS = fc.BLOCK_BITS
    BLOCK = fc.BLOCK
    """Block length [values]."""

    def __init__(self, values: np.ndarray) -> None:
        v = np.ascontiguousarray(values, dtype=float)
        self.size = v.size
        fine = [v]
        k = 1
        while k < self.BLOCK and 2 * k <= v.size:
            prev = fine[-1]
            fine.append(np.minimum(prev[:-k], prev[k:]))
            k *= 2
        nb = v.size // self.BLOCK
        coarse = [fine[-1][::self.BLOCK][:nb].copy()] if len(fine) > self.BLOCK_BITS else []
        k = 1
        while coarse and 2 * k <= nb:
            prev = coarse[-1]
            coarse.append(np.minimum(prev[:-k], prev[k:]))
            k *= 2
        # the levels as rows of one array each (padded with inf, never read), so that the
        # compiled feed cycle reads them as they are
        fine_rows = np.full((self.BLOCK_BITS + 1, max(v.size, 1)), np.inf)
        for lev, arr in enumerate(fine):
            fine_rows[lev, :arr.size] = arr
        coarse_rows = np.full((max(len(coarse), 1), max(nb, 1)), np.inf)
        for lev, arr in enumerate(coarse):
            coarse_rows[lev, :arr.size] = arr
        self._levels = (len(fine), [arr.size for arr in coarse])
        self._use(fine_rows, coarse_rows, np.minimum.accumulate(v[::-1])[::-1].copy())

    def _use(self, fine_rows: np.ndarray, coarse_rows: np.ndarray, suffix: np.ndarray) -> None:
        """Read the tables from these arrays (:meth:`__init__`'s, or views of a stack)."""
        n_fine, coarse_sizes = self._levels
        self.fine_rows, self.coarse_rows, self.suffix = fine_rows, coarse_rows, suffix
        self.fine = [fine_rows[lev, :self.size - (1 << lev) + 1] for lev in range(n_fine)]
        self.coarse = [coarse_rows[lev, :size] for lev, size in enumerate(coarse_sizes)]

    @staticmethod
    def stack(tables: list[RangeMin]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tables of one size packed into one array each, a table per first index (for the
        compiled feed cycle); the tables then read their values from these, so that no
        second copy is kept."""
        fine = np.stack([t.fine_rows for t in tables])
        coarse = np.stack([t.coarse_rows for t in tables])
        suffix = np.stack([t.suffix for t in tables])
        for k, t in enumerate(tables):
            t._use(fine[k], coarse[k], suffix[k])
        return fine, coarse, suffix

    def __getstate__(self) -> np.ndarray:
        """Pickled as its values (the tables are rebuilt)."""
        return self.fine[0]

    def __setstate__(self, values: np.ndarray) -> None:
        self.__init__(values)  # type: ignore[misc]

    def query(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """min(values[i..j]) elementwise, inclusive, for index arrays with i <= j."""
        i, j = np.broadcast_arrays(np.asarray(i, dtype=int), np.asarray(j, dtype=int))
        out = np.empty(i.shape)
        k = np.floor(np.log2(np.maximum(j - i + 1, 1))).astype(int)
        short = k <= self.BLOCK_BITS
        for lev in np.unique(k[short]):
            m = short & (k == lev)
            arr = self.fine[lev]
            out[m] = np.minimum(arr[i[m]], arr[j[m] - (1 << lev) + 1])
        if np.any(~short):
            li, lj = i[~short], j[~short]
            top = self.fine[self.BLOCK_BITS]
            res = np.minimum(top[li], top[lj - self.BLOCK + 1])
            bi = (li + self.BLOCK - 1) >> self.BLOCK_BITS
            bj = ((lj + 1) >> self.BLOCK_BITS) - 1
            kb = np.floor(np.log2(bj - bi + 1)).astype(int)
            for lev in np.unique(kb):
                m = kb == lev
                arr = self.coarse[lev]
                res[m] = np.minimum(res[m], np.minimum(arr[bi[m]], arr[bj[m] - (1 << lev) + 1]))
            out[~short] = res
        return out

    def query1(self, i: int, j: int) -> float:
        """min(values[i..j]) for scalar indices, i <= j (the compiled cycle's own query)."""
        return fc.range_min(self.fine_rows, self.coarse_rows, self.suffix, i, j)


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

    def where(self, s: float) -> str:
        """The segment and the distance along the path at parameter ``s`` (for messages)."""
        return f"{self.describe(s)} at {s * 1e3:.1f} mm along the path"

    def joins(self) -> list[float]:
        """Parameters [m] where two pieces of geometry meet (a blend's ends)."""
        return []

    def turn_hint(self, s: float) -> str:
        """What to change where the path turns too tightly at ``s`` (for messages)."""
        return ("move the control points apart (a control polygon that doubles back makes a "
                "near-cusp), use a larger blend zone or an exact stop (blend 0) there")


_BIG = 1e9


def cubic_root(p3: np.ndarray | float, q: np.ndarray | float) -> np.ndarray:
    """The real root of ``x^3 + 3 p3 x = q`` for ``p3, q >= 0``, elementwise: Cardano's,
    written as ``q / (u^2 + p3 + p3^2 / u^2)`` (free of cancellation)."""
    u2 = np.cbrt(0.5 * q + np.sqrt(0.25 * q * q + p3 * p3 * p3)) ** 2
    return q / np.maximum(u2 + p3 + p3 * p3 / np.maximum(u2, 1e-300), 1e-300)


def speed_for_distance(d: np.ndarray | float, w: np.ndarray | float,
                       a_max: np.ndarray | float, j_max: np.ndarray | float) -> np.ndarray:
    """Highest speed [m/s] from which a jerk-limited brake reaches ``w`` within ``d`` [m].

    Both ends have zero acceleration; the brake is the time-optimal one with ``a_max`` and
    ``j_max`` (its distance is ``(v + w)/2 * (dv/A + A/J)``, or ``(2w + dv) sqrt(dv/J)`` when
    ``A`` is not reached). Elementwise on broadcastable arrays.
    """
    d = np.maximum(np.asarray(d, dtype=float), 0.0)
    w = np.maximum(np.asarray(w, dtype=float), 0.0)
    # short brake: x^3 + 2 w x = d sqrt(J) with x = sqrt(dv)
    x = cubic_root((2.0 / 3.0) * w, d * np.sqrt(j_max))
    dv_short = x * x
    a2 = 0.5 / a_max
    b2 = w / a_max + 0.5 * a_max / j_max
    c2 = w * a_max / j_max - d
    dv_long = (-b2 + np.sqrt(np.maximum(b2 * b2 - 4.0 * a2 * c2, 0.0))) / (2.0 * a2)
    dv = np.where(dv_short < a_max * a_max / j_max, dv_short, dv_long)
    return w + np.maximum(dv, 0.0) * (1.0 - 1e-9)


Level = tuple[np.ndarray, np.ndarray, np.ndarray]
"""A speed level of the feed: ``(U_l, A_l, J_l)`` per node, the speed band and the path
acceleration and jerk limits valid at every speed up to ``U_l``."""


def level_brake_envelope(levels: list[Level], acc_tables: list[RangeMin],
                         jerk_tables: list[RangeMin], speeds: tuple[float, ...], ds: float,
                         v_end: float = 0.0) -> np.ndarray:
    """B(s): highest speed at zero acceleration that can still honour U ahead and the end.

    ``levels`` are the speed levels (the last one's band is U), ``acc_tables`` and
    ``jerk_tables`` the range minima of their A and J (the table's own: they are stacked here
    for the compiled kernel), ``speeds`` their top speeds (rising; the last is taken as
    unbounded). A brake uses, at each node it passes, the limits of that node and of the level
    of its speed there, so a tight corner's low limits cost only the part of a brake that is in
    it (``_feed_cycle.brake_curves``, backwards from every node). At the end the closed-form
    brake with the lowest limits of each level to the end is a floor.
    """
    u = np.ascontiguousarray(levels[-1][0], dtype=float)
    n1 = u.size
    tops = np.array([*speeds[:-1], math.inf], dtype=float)
    dist = (n1 - 1 - np.arange(n1)) * ds
    end_brake = np.zeros(n1)
    for (u_l, _, _), a_rm, j_rm, w in zip(levels, acc_tables, jerk_tables, tops, strict=True):
        end_brake = np.maximum(end_brake, np.minimum(
            speed_for_distance(dist, min(v_end, float(u_l[-1])), a_rm.suffix, j_rm.suffix), w))
    acc = np.ascontiguousarray(np.stack([lv[1] for lv in levels]), dtype=float)
    jerk = np.ascontiguousarray(np.stack([lv[2] for lv in levels]), dtype=float)
    out = np.empty(n1)
    fc.brake_curves(u, tops, acc, jerk, *RangeMin.stack(acc_tables),
                    *RangeMin.stack(jerk_tables), float(ds), float(v_end), end_brake, out)
    return out * (1.0 - 1e-9)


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
    level_speed: tuple[float, ...] = (_BIG,)
    """Speed levels of the feed [m/s], rising, the last one unbounded. Level l holds at speeds
    up to ``level_speed[l]`` (and U(s)); the top level's limits are A(s) and J(s)."""
    level_acc: tuple[RangeMin, ...] = ()
    """Path acceleration limit [m/s^2] of each level below the top one (at lower speed the
    axes leave the path more acceleration)."""
    level_jerk: tuple[RangeMin, ...] = ()
    """Path jerk limit [m/s^3] of each level below the top one."""
    reserve: float = 0.0
    """The reserve at U the table was planned with (one of ``FeedMargins.reserves``) [-]."""
    speed_top: float = _BIG
    """The speed levels' scale [m/s]: level l holds up to ``levels[l] * speed_top``."""

    @property
    def nodes(self) -> int:
        """Number of grid cells."""
        return int(self.x_coef.shape[0])

    def __post_init__(self) -> None:
        self.cycle_arrays  # noqa: B018  (built here, in the planning thread)

    def __getstate__(self) -> dict[str, object]:
        """Pickled without :attr:`cycle_arrays` (a second copy of the range minima)."""
        return {k: v for k, v in self.__dict__.items() if k != "cycle_arrays"}

    def __setstate__(self, state: dict[str, object]) -> None:
        """Unpickled with :attr:`cycle_arrays` rebuilt, in the thread that unpickles."""
        self.__dict__.update(state)
        self.cycle_arrays  # noqa: B018

    @cached_property
    def cycle_arrays(self) -> tuple[np.ndarray, ...]:
        """The table as the compiled feed cycle reads it (``_feed_cycle.feed_cycles``'s
        arguments after ``st, par``): U, B, the speed levels, the range minima of A and J
        stacked per level (the top level last) and those of U.

        Built with the table and when it is unpickled, never when a feed starts: stacking a
        long block's tables takes tens of milliseconds (270 ms once in a loaded cell), which
        the 2 kHz loop that starts the block cannot spare.
        """
        mv = self.min_vel
        return (np.ascontiguousarray(self.vel_lim, dtype=float),
                np.ascontiguousarray(self.brake, dtype=float),
                np.asarray(self.level_speed, dtype=float),
                *RangeMin.stack([*self.level_acc, self.min_acc]),
                *RangeMin.stack([*self.level_jerk, self.min_jerk]),
                mv.fine_rows, mv.coarse_rows, mv.suffix)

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
    return f"{path.where(s)}: {explain_ik(x, p, elbow, status)}"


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
        f"{path.where(s)}: the TCP path turns with a "
        f"radius of {found}, below the smallest turn radius the feed can follow, "
        f"{allowed * 1e3:.3f} mm: {path.turn_hint(s)}")


def _time_estimate(brake: np.ndarray, speeds: tuple[float, ...], accs: list[np.ndarray],
                   ds: float, v_start: float) -> float:
    """Duration [s] of the forward acceleration pass under the envelope, each node's
    acceleration that of the level of its speed (no jerk ramps)."""
    two_a_ds = np.ascontiguousarray(np.stack([2.0 * a * ds for a in accs]), dtype=float)
    return float(fc.forward_time(np.ascontiguousarray(brake, dtype=float),
                                 np.asarray(speeds, dtype=float), two_a_ds, float(v_start),
                                 float(ds)))


def build_table(path: GeometricPath, p: RobotParams = DEFAULT_PARAMS, elbow: int = 1,
                margins: FeedMargins = DEFAULT_MARGINS, v_end: float = 0.0,
                ds_target: float = DS_TARGET, tcp_velocity_limit: float | None = None,
                v_start: float = 0.0, speed_top: float | None = None) -> PathTable:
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
        speed_top: the speed levels' scale [m/s] (the levels are its ``margins.levels``
            fractions below the top level, which holds at every speed up to U); the table's
            highest U when None. The windows of a block share one (see ``lookahead``).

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
    joins = np.asarray(path.joins(), dtype=float)
    if joins.size:  # the third derivatives jump there: the interpolation overshoots them
        near = np.abs(s[:, None] - joins[None, :]).min(axis=1) <= JOIN_CELLS * ds
        a3[near] *= JOIN_MARGIN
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

    def bound(num: np.ndarray, den: np.ndarray) -> np.ndarray:
        # the largest x with den * x <= num per coordinate (den >= 0), the lowest of them
        free = np.where(num >= 0.0, _BIG, -_BIG)
        return np.where(den > tiny, num / np.maximum(den, tiny), free).min(axis=1)

    ramp_time = m.ramp_time * a_top / j_top

    def acc_at(w: np.ndarray, j_keep: np.ndarray) -> np.ndarray:
        # the path acceleration every coordinate allows at every speed up to w (|y''| w^2 +
        # |y'| A <= a_max), leaving at least j_keep and A / ramp_time of path jerk
        # (|y'''| w^3 + 3 |y''| w A + |y'| j <= j_max); at most a_top
        w2 = w[:, None]
        room_a = bound(am[None, :] - a2 * w2 * w2, a1)
        room_j = bound(jm[None, :] - a3 * w2**3 - a1 * j_keep[:, None], 3.0 * a2 * w2)
        room_r = bound(jm[None, :] - a3 * w2**3,
                       3.0 * a2 * w2 + a1 / ramp_time[:, None])
        return np.minimum.reduce([room_a, room_j, room_r, a_top])

    def jerk_at(w: np.ndarray, acc: np.ndarray) -> np.ndarray:
        # the path jerk every coordinate allows at speeds up to w and |a| <= acc
        w2 = w[:, None]
        return np.minimum(bound(jm[None, :] - a3 * w2**3 - 3.0 * a2 * w2 * acc[:, None], a1),
                          j_top)

    def hold(y: np.ndarray) -> np.ndarray:
        # between nodes and over a cycle's travel: the lowest within 2 nodes
        return np.minimum.reduce([y, np.r_[y[1:], y[-1]], np.r_[y[0], y[:-1]],
                                  np.r_[y[2:], y[-2:]], np.r_[y[:2], y[:-2]]])

    def highest_speed(need: np.ndarray, j_keep: np.ndarray) -> np.ndarray:
        # the w at which acc_at(w, j_keep) falls to ``need`` (< a_top), in closed form: per
        # coordinate |y2| w^2 <= a_max - need |y1|, and |y3| w^3 + 3 need |y2| w <= j_max -
        # |y1| j_keep and <= j_max - need |y1| / ramp_time (the cubics' real roots); a hair
        # under the lowest, not above u_base
        need_a = np.where(a1 > tiny, need[:, None], 0.0) * a1
        w_a = np.sqrt(np.maximum(am[None, :] - need_a, 0.0) / np.maximum(a2, 1e-300))
        cubic = np.maximum(a3, 1e-30)
        p3 = need[:, None] * a2 / cubic
        w_j = cubic_root(p3, np.maximum(jm[None, :] - a1 * j_keep[:, None], 0.0) / cubic)
        w_r = cubic_root(p3, np.maximum(jm[None, :] - need[:, None] * a1
                                        / ramp_time[:, None], 0.0) / cubic)
        w = np.minimum.reduce([w_a, w_j, w_r]).min(axis=1)
        return np.minimum(w * (1.0 - 1e-9), u_base)

    # U, the speed levels, B and the range minima of the levels' A and J
    Planned = tuple[np.ndarray, list[Level], np.ndarray, list[RangeMin], list[RangeMin], float]

    def limits(reserve: float) -> tuple[float, Planned]:
        # U: the highest speed at which the path keeps ``reserve`` of its acceleration and jerk
        # at rest (a_top, j_top) to speed up, brake and follow the curvature (the room only
        # shrinks with the speed): in closed form and checked; by bisection where the check
        # fails (never seen)
        j_keep = reserve * j_top
        need = reserve * a_top
        lo = highest_speed(need, j_keep)
        failed = acc_at(lo, j_keep) < need
        if failed.any():
            lo[failed] = 0.0
            hi = u_base.copy()
            ok = failed & (acc_at(hi, j_keep) >= need)
            lo[ok] = hi[ok]
            for _ in range(36):
                mid = np.where(failed, 0.5 * (lo + hi), lo)
                good = acc_at(mid, j_keep) >= need
                lo = np.where(good, mid, lo)
                hi = np.where(good, hi, mid)
        u = np.maximum(hold(lo), 1e-4)
        u_top = float(u.max()) if speed_top is None else speed_top
        levels: list[Level] = []
        for frac in m.levels:
            w = u if frac >= 1.0 else np.minimum(frac * u_top, u)
            acc = np.maximum(hold(acc_at(w, j_keep)), 1e-6)
            jerk = np.maximum(hold(jerk_at(w, acc)), 1e-4)
            # the acceleration must come down before a lower limit; it changes by at least
            # J ds / w per node, so walk backwards (J: the lowest a ramp from the node may
            # meet, as the feed ramps with the lowest jerk limit on the ramp's way)
            reach = np.ceil(np.minimum(w * acc / jerk / ds, n)).astype(int) + 2
            j_ramp = RangeMin(jerk).query(idx, np.minimum(idx + reach, n))
            acc_f = np.array(acc, dtype=float)
            fc.ramp_down_walk(acc_f, np.ascontiguousarray(j_ramp * ds / w, dtype=float))
            acc_f = np.minimum(acc_f, np.r_[acc_f[0], acc_f[:-1]])
            levels.append((w, acc_f, jerk))
        speeds = tuple(frac * u_top for frac in m.levels)
        acc_tables = [RangeMin(lv[1]) for lv in levels]
        jerk_tables = [RangeMin(lv[2]) for lv in levels]
        brake = level_brake_envelope(levels, acc_tables, jerk_tables, speeds, ds, v_end)
        est = _time_estimate(brake, speeds, [lv[1] for lv in levels], ds, v_start)
        return (est + float(np.median(levels[0][1] / levels[0][2])),
                (u, levels, brake, acc_tables, jerk_tables, u_top))

    # the reserve at U: the one whose feed (simulated on a coarse cycle) is fastest
    x_coef = quintic_coefficients(x, x1, x2, ds)
    q_coef = quintic_coefficients(q, q1, q2, ds)

    def table_of(reserve: float, nominal: float, u_lim: np.ndarray, levels: list[Level],
                 brake: np.ndarray, acc_tables: list[RangeMin], jerk_tables: list[RangeMin],
                 u_top: float) -> PathTable:
        _, acc_f, jerk_f = levels[-1]
        return PathTable(
            length=length, ds=ds, elbow=elbow, x_coef=x_coef, q_coef=q_coef,
            x_nodes=x, q_nodes=q,
            vel_lim=u_lim, acc_lim=acc_f, jerk_lim=jerk_f, brake=brake,
            min_vel=RangeMin(u_lim), min_acc=acc_tables[-1], min_jerk=jerk_tables[-1],
            nominal_time=nominal,
            level_speed=(*(frac * u_top for frac in m.levels[:-1]), _BIG),
            level_acc=tuple(acc_tables[:-1]), level_jerk=tuple(jerk_tables[:-1]),
            reserve=reserve, speed_top=u_top,
        )

    best: tuple[float, PathTable] | None = None
    guess: tuple[float, PathTable] | None = None  # by the estimate, if every feed stalls
    for reserve in m.reserves:
        est, planned = limits(reserve)
        table = table_of(reserve, est, *planned)
        if guess is None or est < guess[0]:
            guess = (est, table)
        if len(m.reserves) > 1:
            try:
                est = _feed_time(table, SELECT_DT, v_start, 10.0 * est + 10.0)
            except PlanningError:  # a stall (never expected): the cycle will report it
                continue
        if best is None or est < best[0]:
            best = (est, table)
    assert guess is not None
    nominal, table = best if best is not None else guess
    table = replace(table, nominal_time=nominal)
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

    MOVING = fc.MOVING
    HOLD = fc.HOLD
    """Standing still before the end (override 0, pause or stop)."""
    DONE = fc.DONE
    """At the end of the path, at rest."""


_FEED_STATUS = tuple(FeedStatus)
"""The statuses by value (the compiled cycle keeps them as numbers)."""


class FeedrateGenerator:
    """Online time law of one :class:`PathTable`: call :meth:`step` once per cycle, or
    :meth:`run` for many cycles at once (the cycle itself is compiled:
    :mod:`agebot_core.planning._feed_cycle`)."""

    def __init__(self, table: PathTable, dt: float = 0.0005, s: float = 0.0, v: float = 0.0,
                 a: float = 0.0) -> None:
        """Start at path state ``s`` [m], ``v`` [m/s], ``a`` [m/s^2]."""
        self.table = table
        self.dt = dt
        self._st = np.zeros(fc.STATE_SIZE)
        self._st[fc.S], self._st[fc.V], self._st[fc.A] = float(s), float(v), float(a)
        self._st[fc.OVERRIDE] = 1.0
        self._st[fc.STATUS] = FeedStatus.MOVING
        self._par = np.zeros(fc.PARAM_SIZE)
        self._par[fc.P_N] = table.nodes
        self._par[fc.P_INV_DS] = 1.0 / table.ds
        self._par[fc.P_LEN] = table.length
        self._par[fc.P_DT] = dt
        self._par[fc.P_STALL_CYCLES] = max(1, int(STALL_TIME / dt))
        self._arrays: Any = table.cycle_arrays
        self._n = table.nodes
        self._inv_ds = 1.0 / table.ds
        self._len = table.length
        self._final: Trajectory | None = None
        self._final_t = 0.0
        self._min_vel = table.min_vel.query1
        self._speeds = list(table.level_speed)
        self._top = len(self._speeds) - 1
        self._acc_q = [rm.query1 for rm in table.level_acc] + [table.min_acc.query1]
        self._jerk_q = [rm.query1 for rm in table.level_jerk] + [table.min_jerk.query1]
        self._one = (np.empty(1), np.empty(1), np.empty(1))

    # -- the state -------------------------------------------------------------------------------

    @property
    def s(self) -> float:
        """Path position [m]."""
        return float(self._st[fc.S])

    @s.setter
    def s(self, value: float) -> None:
        self._st[fc.S] = float(value)

    @property
    def v(self) -> float:
        """Path speed [m/s]."""
        return float(self._st[fc.V])

    @v.setter
    def v(self, value: float) -> None:
        self._st[fc.V] = float(value)

    @property
    def a(self) -> float:
        """Path acceleration [m/s^2]."""
        return float(self._st[fc.A])

    @a.setter
    def a(self, value: float) -> None:
        self._st[fc.A] = float(value)

    @property
    def jerk(self) -> float:
        """Path jerk of the last cycle [m/s^3]."""
        return float(self._st[fc.JERK])

    @property
    def status(self) -> FeedStatus:
        """State after the last cycle."""
        return _FEED_STATUS[int(self._st[fc.STATUS])]

    @property
    def override(self) -> float:
        """Feed override 0..1 applied to U(s)."""
        return float(self._st[fc.OVERRIDE])

    @override.setter
    def override(self, value: float) -> None:
        self._st[fc.OVERRIDE] = float(value)

    @property
    def stopping(self) -> bool:
        """True: brake to standstill along the path and hold."""
        return bool(self._st[fc.STOPPING])

    @stopping.setter
    def stopping(self, value: bool) -> None:
        self._st[fc.STOPPING] = 1.0 if value else 0.0

    def _set(self, s: float, v: float, a: float, status: FeedStatus) -> None:
        st = self._st
        st[fc.S], st[fc.V], st[fc.A], st[fc.STATUS] = s, v, a, status

    # -- the exact landing on the end (planned with ruckig, here) ---------------------------

    def _node(self, s: float) -> int:
        i = int(s * self._inv_ds + 0.5)
        return 0 if i < 0 else (self._n if i > self._n else i)

    def _end_level(self, v: float) -> int:
        """Speed level of ``v``."""
        lv = bisect.bisect_left(self._speeds, v * (1.0 - 1e-9))
        return lv if lv < self._top else self._top

    def _try_final(self, i: int) -> bool:
        """Plan the exact landing on the end; True when it stays under U.

        A stop's or hold's landing is time-optimal under U (it is the brake itself, moved onto
        the end); otherwise the landing keeps to the override and does not speed up much.
        """
        n = self._n
        s, v, a = self.s, self.v, self.a
        u_rest = self._min_vel(i, n)
        if self.stopping or self.override <= HOLD_OVERRIDE:
            v_max = max(u_rest, 1e-6)
        else:
            v_max = max(min(u_rest * self.override, max(v, 0.01)), 1e-6)
        lv = self._end_level(max(v, v_max))
        inp = InputParameter(1)
        inp.current_position = [s]
        inp.current_velocity = [v]
        inp.current_acceleration = [a]
        inp.target_position = [self._len]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        inp.max_velocity = [v_max]
        inp.max_acceleration = [self._acc_q[lv](i, n)]
        inp.max_jerk = [self._jerk_q[lv](i, n)]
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
        if (ext.min < s - 1e-10 or ext.max > self._len + 1e-10
                or _lowest_velocity(traj) < -1e-9):
            return False
        u = self.table.vel_lim
        dur = traj.duration
        k = max(2, int(dur / (8 * self.dt)) + 1)
        for step in range(1, k + 1):
            pos, vel, _ = traj.at_time(dur * step / k)
            if pos[0] < s - 1e-9 or vel[0] < -1e-9:
                return False
            j = int(pos[0] * self._inv_ds)
            j = n if j > n else j
            lim = float(u[j] if j == n else min(u[j], u[j + 1]))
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
            self._set(self._len, 0.0, 0.0, FeedStatus.DONE)
        else:
            pos, vel, acc = self._final.at_time(self._final_t)
            self._set(pos[0], vel[0], acc[0], FeedStatus.MOVING)
        self._st[fc.JERK] = (self.a - a_prev) / self.dt
        return self.status

    # -- the cycles -----------------------------------------------------------------------------

    def step(self) -> FeedStatus:
        """Advance one cycle; the new state is in ``s, v, a``.

        Raises:
            PlanningError: when the feed stalls (see :data:`STALL_TIME`); never expected.
        """
        if self._st[fc.STATUS] != fc.DONE:
            self.run(*self._one)
        return self.status

    def run(self, out_s: np.ndarray, out_v: np.ndarray, out_a: np.ndarray,
            s_mark: float = math.inf) -> int:
        """Run cycles, one per row of the arrays at most, writing the state after each.

        Stops after a cycle that leaves the feed held or done, or that passes ``s_mark``
        [m] (an event mark).

        Returns:
            The cycles run (0 when the feed is done already).

        Raises:
            PlanningError: when the first cycle finds the feed stalled (see
                :data:`STALL_TIME`; a stall after other cycles ends the call, and the next
                one raises); never expected.
        """
        total = out_s.shape[0]
        k = 0
        skip_land = False
        st = self._st
        while k < total and st[fc.STATUS] != fc.DONE:
            if self._final is not None:  # the landing is itself a stop: a stop or hold lets
                s_before = st[fc.S]  # it end
                status = self._advance_final()
                out_s[k], out_v[k], out_a[k] = st[fc.S], st[fc.V], st[fc.A]
                k += 1
                if status != FeedStatus.MOVING or s_before < s_mark <= st[fc.S]:
                    break
                continue
            rows = (out_s[k:], out_v[k:], out_a[k:]) if k else (out_s, out_v, out_a)
            args: Any = (st, self._par, *self._arrays, *rows, total - k, s_mark, skip_land)
            ran, end, target = fc.feed_cycles(*args)
            k += ran
            skip_land = False
            if end == fc.END_LAND:
                if not self._try_final(self._node(self.s)):
                    st[fc.FINAL_WAIT] = 20.0  # tried again 20 cycles on at the earliest
                    skip_land = True
            elif end == fc.END_STALL:
                if k:  # the cycles before it are the caller's; the next call raises
                    break
                s, v = self.s, self.v
                raise PlanningError(
                    f"the feed stalls at s = {s * 1e3:.3f} mm of {self._len * 1e3:.3f} mm: "
                    f"{v * 1e3:.3g} mm/s for {STALL_TIME:g} s, under "
                    f"{STALL_RATIO * target * 1e3:.3g} mm/s (a planner defect)")
            elif end != fc.END_LIMIT:
                break
        return k


SELECT_DT = 0.002
"""Cycle [s] of the feed simulations that pick the reserve at U in :func:`build_table`."""
SELECT_CHUNK = 256
"""Cycles per compiled call of those simulations: the compiled cycle holds the GIL, and a
window planned beside the controller's 2 kHz loop lets it in after each call (< 1 ms)."""


def _feed_time(table: PathTable, dt: float, v0: float, max_time: float) -> float:
    """Duration [s] of the feed at 100 % from ``(0, v0)`` (``max_time`` when longer)."""
    gen = FeedrateGenerator(table, dt, 0.0, v0)
    limit = int(max_time / dt)
    chunk = min(limit, SELECT_CHUNK)
    out = (np.empty(chunk), np.empty(chunk), np.empty(chunk))
    k = 0
    while gen.status != FeedStatus.DONE and k < limit:
        k += gen.run(out[0][:limit - k], out[1][:limit - k], out[2][:limit - k])
    return k * dt


FEED_CHUNK = 4096
"""Cycles per :meth:`FeedrateGenerator.run` call of the feed simulations."""


def simulate(table: PathTable, dt: float = 0.0005, s0: float = 0.0, v0: float = 0.0,
             max_time: float = 3600.0) -> np.ndarray:
    """Run a generator to the end at 100 %; returns the states ``(t, s, v, a)``, (n, 4)."""
    gen = FeedrateGenerator(table, dt, s0, v0)
    limit = int(max_time / dt)
    rows = [np.array([[gen.s, gen.v, gen.a]])]
    k = 0
    while gen.status != FeedStatus.DONE and k < limit:
        chunk = np.empty((3, min(FEED_CHUNK, limit - k)))
        m = gen.run(chunk[0], chunk[1], chunk[2])
        rows.append(chunk[:, :m].T)
        k += m
    if gen.status != FeedStatus.DONE:  # pragma: no cover - would be a planner bug
        raise PlanningError(f"the feed did not reach the end within {max_time} s")
    states = np.concatenate(rows)
    return np.column_stack((np.arange(states.shape[0]) * dt, states))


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
    "build_table",
    "fd_derivatives",
    "quintic_coefficients",
    "simulate",
    "speed_for_distance",
    "stop_distance",
    "turn_radii",
]
