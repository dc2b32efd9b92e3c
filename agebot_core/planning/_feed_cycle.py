"""The cycle of :class:`~agebot_core.planning.feedrate.FeedrateGenerator`, compiled (numba).

The feed's cycle is scalar code with many branches (the ramp and safety tests against the
speed levels, the brake envelope B and the speed limit U, the jerk-limited velocity step), run
once per 0.5 ms cycle of every CP block: in Python it cost ~12 µs a cycle, the largest single
cost of a simulated recipe run. Here it is the same arithmetic, in the same order, compiled by
numba (no ``fastmath``: IEEE operations as Python's, so the tests below are the ones the
Python code made), and a whole run of cycles is one call.

The velocity step is the time-optimal jerk-limited change of the path speed to a target
speed with zero acceleration at the end (what ruckig's velocity interface computes for one
degree of freedom, ``tests/test_planning_feed_cycle.py`` checks it against ruckig), in closed
form: an optional brake of an acceleration above the limit, a jerk ramp to the peak
acceleration, a plateau at the limit when needed, and the ramp back to zero.

The look-ahead envelope B that the cycle keeps to is made here too, at planning time
(:func:`brake_curves`: a brake into every node of the table, integrated backwards node by node).

Compiled on first use and cached on disk next to this file (numba's ``cache=True``, as
Python's own ``__pycache__``); ``make`` warms the cache when it installs the project.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

_F = TypeVar("_F", bound=Callable[..., Any])


def _compiled(fn: _F) -> _F:
    """``numba.njit(cache=True)``, typed as the Python function it compiles."""
    return cast(_F, numba.njit(cache=True)(fn))


def _compiled_nogil(fn: _F) -> _F:
    """:func:`_compiled`, releasing the GIL while it runs: for planning work that may take
    tens of ms in a process whose 2 kHz loop needs the GIL (a controller planning a move)."""
    return cast(_F, numba.njit(cache=True, nogil=True)(fn))

# slots of the generator's state vector
S, V, A, OVERRIDE, STOPPING, JERK, SLOW, FINAL_WAIT, STATUS = range(9)
STATE_SIZE = 9
# slots of the scalar parameters of a table and cycle
P_N, P_INV_DS, P_LEN, P_DT, P_STALL_CYCLES = range(5)
PARAM_SIZE = 5

# FeedStatus values
MOVING, HOLD, DONE = 0, 1, 2

# why a run of cycles ended
END_LIMIT = 0
"""All the cycles asked for ran."""
END_STATUS = 1
"""The last cycle run left the feed not moving (held or done)."""
END_MARK = 2
"""The last cycle run passed the event mark."""
END_LAND = 3
"""The next cycle wants the exact landing on the end planned (by the caller); nothing of that
cycle is run but the landing's countdown."""
END_STALL = 4
"""The next cycle finds the feed stalled (the caller raises); its stall count is raised."""

HOLD_OVERRIDE = 1e-3
"""An override at or under this [-] brakes to a hold, like a stop (a feed hold)."""
STALL_RATIO = 1e-3
"""Share of the wanted speed ``override * U(s)`` under which the feed counts as stalled [-]."""
SAFE_JERK_HALVINGS = 1
"""Halvings of the jerk window in :func:`_largest_safe` (run when the velocity step is not
safe: a fifth of the cycles on the reference paths). Measured on the reference paths of
``bench/planning.py`` with 0, 1, 2 and 6 halvings (in Python): the total duration stays
within 0.05 s of 17.3 s; the cycle p99 rises with each; the mean change of the path jerk
from one cycle to the next is 8.6, 7.2, 6.8 and 5.5 % of its peak. Finer halving makes the
jerk smoother but no faster, so one halving is kept."""
BLOCK_BITS = 4
"""log2 of :class:`~agebot_core.planning.feedrate.RangeMin`'s block length."""
BLOCK = 1 << BLOCK_BITS


@_compiled
def _floor_log2(x: int) -> int:
    k = 0
    while (x >> (k + 1)) > 0:
        k += 1
    return k


@_compiled
def range_min(fine: np.ndarray, coarse: np.ndarray, suffix: np.ndarray, i: int, j: int
              ) -> float:
    """min(values[i..j]) of a packed RangeMin (i <= j): its sparse tables ``fine``
    (levels x n) and ``coarse`` (levels x blocks) and its ``suffix`` minima."""
    if j == suffix.shape[0] - 1:
        return suffix[i]
    k = _floor_log2(j - i + 1)
    if k <= BLOCK_BITS:
        a = fine[k, i]
        b = fine[k, j - (1 << k) + 1]
        return a if a < b else b
    a = fine[BLOCK_BITS, i]
    b = fine[BLOCK_BITS, j - BLOCK + 1]
    if b < a:
        a = b
    bi = (i + BLOCK - 1) >> BLOCK_BITS
    bj = ((j + 1) >> BLOCK_BITS) - 1
    k = _floor_log2(bj - bi + 1)
    b = coarse[k, bi]
    if b < a:
        a = b
    b = coarse[k, bj - (1 << k) + 1]
    return a if a < b else b


@_compiled
def stop_distance(v: float, a_max: float, j_max: float) -> float:
    """Distance [m] to stop from ``(v, a = 0)`` with jerk-limited braking."""
    if v <= 0.0:
        return 0.0
    if v >= a_max * a_max / j_max:
        return 0.5 * v * (v / a_max + a_max / j_max)
    return v * math.sqrt(v / j_max)


@_compiled
def _integrate(t: float, p: float, v: float, a: float, j: float
               ) -> tuple[float, float, float]:
    return (p + t * (v + t * (0.5 * a + t * j / 6.0)), v + t * (a + 0.5 * t * j), a + t * j)


@_compiled
def velocity_step(p0: float, v0: float, a0: float, vf: float, a_max: float, j_max: float,
                  dt: float) -> tuple[float, float, float, float, bool]:
    """One cycle of the time-optimal jerk-limited change to speed ``vf`` (end acceleration 0)
    under ``|a| <= a_max``, ``|j| <= j_max``; past its end the speed stays ``vf``.

    Returns:
        ``(p, v, a)`` after ``dt``, the position where the change ends, and False when the
        limits are not positive and finite (then nothing is computed).
    """
    if not (a_max > 0.0 and j_max > 0.0 and a_max < math.inf and j_max < math.inf
            and math.isfinite(p0 + v0 + a0 + vf)):
        return p0, v0, a0, p0, False
    # phases (duration, jerk): a brake of an acceleration beyond the limit, the ramp to the
    # peak, the plateau, the ramp to zero
    tb = 0.0
    jb = 0.0
    if a0 > a_max:
        tb, jb = (a0 - a_max) / j_max, -j_max
    elif a0 < -a_max:
        tb, jb = (-a_max - a0) / j_max, j_max
    _, vb, ab = _integrate(tb, p0, v0, a0, jb)
    if tb > 0.0:
        ab = a_max if jb < 0.0 else -a_max
    vd = vf - vb
    # up when the target is above the speed reached if the acceleration ends at once
    js = j_max if vd > ab * abs(ab) / (2.0 * j_max) else -j_max
    peak2 = js * vd + 0.5 * ab * ab
    ap = math.sqrt(peak2) if peak2 > 0.0 else 0.0
    if js < 0.0:
        ap = -ap
    t2 = 0.0
    if abs(ap) > a_max:
        ap = a_max if js > 0.0 else -a_max
        t2 = (vd - (2.0 * ap * ap - ab * ab) / (2.0 * js)) / ap
        if t2 < 0.0:
            t2 = 0.0
    t1 = (ap - ab) / js
    if t1 < 0.0:
        t1 = 0.0
    t3 = ap / js
    if t3 < 0.0:
        t3 = 0.0
    durations = (tb, t1, t2, t3)
    jerks = (jb, js, 0.0, -js)
    p, v, a = p0, v0, a0
    left = dt
    out_p, out_v, out_a = 0.0, 0.0, 0.0
    done = False
    for m in range(4):
        d = durations[m]
        if not done and d >= left:
            out_p, out_v, out_a = _integrate(left, p, v, a, jerks[m])
            done = True
        elif not done:
            left -= d
        p, v, a = _integrate(d, p, v, a, jerks[m])
    if not done:  # the change is over within the cycle: on at vf
        out_p, out_v, out_a = p + vf * left, vf, 0.0
    return out_p, out_v, out_a, p, True


@_compiled
def _level(speeds: np.ndarray, v: float) -> int:
    """``bisect_left(speeds, v)``."""
    return int(np.searchsorted(speeds, v))


@_compiled
def _level_of(speeds: np.ndarray, v: float, top: int) -> int:
    """Lowest speed level that holds ``v`` (the top one, ``top``, above them all)."""
    lv = _level(speeds, v * (1.0 - 1e-9))
    return lv if lv < top else top


@_compiled
def _ramp_of(s: float, v: float, a: float, par: np.ndarray, speeds: np.ndarray,
             jerk_f, jerk_c, jerk_s, mv_f: np.ndarray, mv_c: np.ndarray, mv_s: np.ndarray
             ) -> tuple[bool, int, float, float, float, int]:
    """The lowest speed level whose limits hold for ``(s, v, a)`` and for the ramp of the
    acceleration to zero from it (at that level's jerk limit, the lowest on its way).

    With ``a >= 0`` the speed rises to the ramp's end, with ``a < 0`` it only falls. Returns
    ``(found, level, jerk, s0, v0, i)``: the ramp ends at ``(s0, v0, 0)``, i is the node of s;
    not found when the speed is above U on the ramp's way.
    """
    n = int(par[P_N])
    inv = par[P_INV_DS]
    i = int(s * inv)
    i = 0 if i < 0 else (n if i > n else i)
    # the cells this cycle's travel touches (the tables already hold over 2 nodes); not
    # more, so that the stretch of a ramp the feed follows never grows ahead of its end
    i1 = int((s + v * par[P_DT]) * inv) + 1
    i1 = n if i1 > n else (i + 1 if i1 <= i else i1)
    lv = _level(speeds, v * (1.0 - 1e-9))
    aa = a if a >= 0.0 else -a
    for _ in range(4):
        jerk = range_min(jerk_f[lv], jerk_c[lv], jerk_s[lv], i, i1)
        t = aa / jerk
        if a >= 0.0:
            v0 = v + 0.5 * a * t
            s0 = s + v * t + 0.5 * a * t * t - jerk * t * t * t / 6.0
            top = v0
        else:
            v0 = v + 0.5 * a * t
            s0 = s + v * t + 0.5 * a * t * t + jerk * t * t * t / 6.0
            top = v
        i0 = int(s0 * inv) + 1
        i0 = n if i0 > n else (i1 if i0 < i1 else i0)
        lv0 = _level(speeds, top * (1.0 - 1e-9))
        if lv0 <= lv and i0 <= i1:
            if top > range_min(mv_f, mv_c, mv_s, i, i0) * (1.0 + 1e-9):
                return False, 0, 0.0, 0.0, 0.0, 0
            return True, lv, jerk, s0, v0, i
        lv = lv0 if lv0 > lv else lv
        i1 = i0 if i0 > i1 else i1
    return False, 0, 0.0, 0.0, 0.0, 0


@_compiled
def _below_b(b: np.ndarray, n: int, inv: float, s: float, v: float) -> bool:
    """``v`` under the brake envelope B in the cell of ``s`` (its lower node value)."""
    j = int(s * inv)
    lim = b[j]
    if j < n and b[j + 1] < lim:
        lim = b[j + 1]
    return v <= lim + 1e-9


@_compiled
def _safe(s: float, v: float, a: float, par: np.ndarray, b: np.ndarray, speeds: np.ndarray,
          acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s, mv_f: np.ndarray, mv_c: np.ndarray,
          mv_s: np.ndarray) -> bool:
    """Can the state ``(s, v, a)`` still honour the envelope (B, U, no reversal)?

    With ``a >= 0`` the acceleration is ramped to zero first; the point reached must be
    under B and U must hold on the way. With ``a < 0`` the deceleration is ended at once:
    the speed then reached must be >= 0 and under B there. The acceleration and the ramps
    keep to the limits of the lowest speed level that holds on the ramp's way.
    """
    found, lv, jerk, s0, v0, i = _ramp_of(s, v, a, par, speeds, jerk_f, jerk_c, jerk_s,
                                          mv_f, mv_c, mv_s)
    if not found:
        return False
    n = int(par[P_N])
    inv = par[P_INV_DS]
    length = par[P_LEN]
    if v0 < -1e-12:
        return False
    aa = a if a >= 0.0 else -a
    if aa > range_min(acc_f[lv], acc_c[lv], acc_s[lv], i,
                      i + 2 if i + 2 < n else n) * (1.0 + 1e-9):
        return False
    if s0 >= length:
        if s0 <= length + 1e-9 and v0 <= b[n] + 1e-9:
            return True
    elif _below_b(b, n, inv, s0, v0):
        return True
    if a >= 0.0:
        return False
    # braking: on the brake from an a = 0 state under B whose first jerk ramp led here
    # (the brake that B promises from there goes on from this state)
    t = -a / jerk
    vv = v + 0.5 * a * a / jerk
    ss = s - vv * t + jerk * t * t * t / 6.0
    if ss < 0.0:
        return False
    if _level(speeds, vv * (1.0 - 1e-9)) > lv:
        return False
    return _below_b(b, n, inv, ss, vv)


@_compiled
def _largest_safe(s: float, v: float, a: float, j_lo: float, j_hi: float, jerk: float,
                  par: np.ndarray, b: np.ndarray, speeds: np.ndarray, acc_f, acc_c, acc_s,
                  jerk_f, jerk_c, jerk_s, mv_f: np.ndarray, mv_c: np.ndarray,
                  mv_s: np.ndarray) -> tuple[float, float, float]:
    """Next state under the largest constant jerk in [j_lo, j_hi] that stays safe.

    When none is safe: keep braking (``j_lo``), but never so hard that the path would have
    to run backwards before the deceleration is ended.
    """
    dt = par[P_DT]
    dt2 = 0.5 * dt * dt
    dt3 = dt * dt * dt / 6.0
    # bisection of [j_lo, j_hi] for the largest safe jerk; j_lo (braking at the
    # acceleration limit, the common case on a brake along B) is taken when no jerk above
    # it was safe, and only tested when braking there would end below zero speed
    lo, hi = j_lo, j_hi
    for _ in range(SAFE_JERK_HALVINGS if hi - lo > 1e-6 * jerk else 0):
        mid = 0.5 * (lo + hi)
        if _safe(s + v * dt + a * dt2 + mid * dt3, v + a * dt + mid * dt2, a + mid * dt, par,
                 b, speeds, acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s, mv_f, mv_c, mv_s):
            lo = mid
        else:
            hi = mid
    if lo == j_lo:
        # (with a little less than the jerk limit: the next cycles' may be lower)
        jg = 0.97 * jerk
        s1, v1, a1 = s + v * dt + a * dt2 + lo * dt3, v + a * dt + lo * dt2, a + lo * dt
        if a1 < 0.0 and v1 - 0.5 * a1 * a1 / jg < 0.0 and not _safe(
                s1, v1, a1, par, b, speeds, acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s,
                mv_f, mv_c, mv_s):
            lo, hi = j_lo, jerk
            for _ in range(12):
                mid = 0.5 * (lo + hi)
                v1 = v + a * dt + mid * dt2
                a1 = a + mid * dt
                if a1 < 0.0 and v1 - 0.5 * a1 * a1 / jg < 0.0:
                    lo = mid
                else:
                    hi = mid
            lo = hi
    s1, v1, a1 = s + v * dt + a * dt2 + lo * dt3, v + a * dt + lo * dt2, a + lo * dt
    return s1, (v1 if v1 > 0.0 else 0.0), a1


@_compiled
def feed_cycles(st: np.ndarray, par: np.ndarray, u: np.ndarray, b: np.ndarray,
                speeds: np.ndarray, acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s,
                mv_f: np.ndarray, mv_c: np.ndarray, mv_s: np.ndarray,
                out_s: np.ndarray, out_v: np.ndarray, out_a: np.ndarray, limit: int,
                s_mark: float, skip_land: bool) -> tuple[int, int, float]:
    """Run up to ``limit`` cycles of the feed from the state ``st`` (updated in place).

    Each cycle run writes the feed's ``s, v, a`` after it into ``out_*``. Stops after a cycle
    that leaves the feed not moving or passes ``s_mark`` [m], and before a cycle that needs
    the caller (the exact landing, a stall). ``skip_land``: the first cycle's landing was
    tried and failed; it goes on without it.

    Returns:
        ``(cycles run, why it ended (END_*), the feed's wanted speed in the last cycle)``.
    """
    n = int(par[P_N])
    inv = par[P_INV_DS]
    length = par[P_LEN]
    dt = par[P_DT]
    stall_cycles = par[P_STALL_CYCLES]
    top = speeds.shape[0] - 1
    target = 0.0
    k = 0
    while k < limit:
        if st[STATUS] == DONE:
            return k, END_STATUS, target
        s, v, a = st[S], st[V], st[A]
        override = st[OVERRIDE]
        stopping = st[STOPPING] != 0.0
        braking_to_hold = stopping or override <= HOLD_OVERRIDE
        may_land = not (skip_land and k == 0)
        i = int(s * inv + 0.5)
        i = 0 if i < 0 else (n if i > n else i)
        lo = int(s * inv)
        lo = 0 if lo < 0 else (n if lo > n else lo)
        hi = lo + 2 if lo + 2 < n else n
        # the limits of the cells this cycle and the next ramp may touch, of the lowest
        # speed level that holds for this state and its ramp
        found, lv, jerk, _, _, _ = _ramp_of(s, v, a, par, speeds, jerk_f, jerk_c, jerk_s,
                                            mv_f, mv_c, mv_s)
        if not found:  # above U or B: brake with the limits of the speed now
            lv = _level(speeds, v * (1.0 + 1e-6))
            lv = lv if lv < top else top
            jerk = range_min(jerk_f[lv], jerk_c[lv], jerk_s[lv], lo, hi)
        acc_run = range_min(acc_f[lv], acc_c[lv], acc_s[lv], lo, hi)
        target = 0.0
        if not stopping:
            lim = u[i]
            if i < n and u[i + 1] < lim:
                lim = u[i + 1]
            target = override * lim
            if override > HOLD_OVERRIDE:  # near the end: hand over to an exact landing
                ap = a if a > 0.0 else 0.0
                v0 = v + 0.5 * ap * ap / jerk
                remaining = length - s - v * ap / jerk
                lv_e = _level_of(speeds, v0, top)
                a_e = range_min(acc_f[lv_e], acc_c[lv_e], acc_s[lv_e], i, n)
                j_e = range_min(jerk_f[lv_e], jerk_c[lv_e], jerk_s[lv_e], i, n)
                # (not in a level much weaker than the lowest: the landing would brake far
                # too early with its limits; the feed brakes along B down to a better level)
                strong = lv_e == 0 or a_e >= 0.8 * range_min(acc_f[0], acc_c[0], acc_s[0], i, n)
                if may_land and (remaining <= 0.002 or (
                        strong and stop_distance(v0, a_e, j_e) >= 0.98 * remaining - 1e-7)):
                    st[FINAL_WAIT] -= 1.0
                    if st[FINAL_WAIT] <= 0.0:
                        return k, END_LAND, target
        elif v <= 1e-9 and -1e-9 <= a <= 1e-9:
            st[V] = 0.0
            st[A] = 0.0
            st[JERK] = 0.0
            st[STATUS] = HOLD
            out_s[k] = s
            out_v[k] = 0.0
            out_a[k] = 0.0
            return k + 1, END_STATUS, target
        # a feed far below what it is asked for, for seconds, does not reach the end: report
        # it instead of creeping on forever (the loop then brakes and stops with an error)
        slow_before = st[SLOW]
        if target > 0.0 and v < STALL_RATIO * target:
            st[SLOW] += 1.0
            if st[SLOW] > stall_cycles:
                return k, END_STALL, target
        else:
            st[SLOW] = 0.0
        if a == 0.0 and v == target and override > HOLD_OVERRIDE:
            # at the target speed: the velocity step would keep it
            s1, v1, a1 = s + v * dt, v, 0.0
            good = True
            p_end = math.inf
        else:
            s1, v1, a1, p_end, good = velocity_step(s, v, a, target, acc_run, jerk, dt)
        if good:
            # a stop's or hold's brake that ends within 1 µm of the end or past it lands on
            # the end instead (B holds on its grid only)
            if braking_to_hold and may_land and p_end >= length - 1e-6:
                st[FINAL_WAIT] -= 1.0
                if st[FINAL_WAIT] <= 0.0:
                    st[SLOW] = slow_before
                    return k, END_LAND, target
        else:  # degenerate limits
            s1, v1, a1 = s + v * dt, v, a
        if v1 < 0.0:
            v1 = 0.0
            s1 = s1 if s1 > s else s
        if not _safe(s1, v1, a1, par, b, speeds, acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s,
                     mv_f, mv_c, mv_s):
            j_lo = min(max(-jerk, (-acc_run - a) / dt), jerk)
            s1, v1, a1 = _largest_safe(s, v, a, j_lo, max(min((a1 - a) / dt, jerk), j_lo),
                                       jerk, par, b, speeds, acc_f, acc_c, acc_s, jerk_f,
                                       jerk_c, jerk_s, mv_f, mv_c, mv_s)
        if s1 > length:
            s1 = length
        st[JERK] = (a1 - a) / dt
        st[S], st[V], st[A] = s1, v1, a1
        status = MOVING
        if v1 <= 1e-9 and -1e-9 <= a1 <= 1e-9 and (stopping or override <= 0.0):
            st[V] = 0.0
            st[A] = 0.0
            status = HOLD
        if st[S] >= length - 1e-12 and st[V] <= 1e-9:
            st[S], st[V], st[A] = length, 0.0, 0.0
            status = DONE
        st[STATUS] = status
        out_s[k] = st[S]
        out_v[k] = st[V]
        out_a[k] = st[A]
        k += 1
        if status != MOVING:
            return k, END_STATUS, target
        if s < s_mark <= st[S]:
            return k, END_MARK, target
    return k, END_LIMIT, target


# ---------------------------------------------------------------------------------------------
# the look-ahead envelope B (planning: feedrate.level_brake_envelope)


@_compiled
def _brake_entry(speeds: np.ndarray, top: int, jerk: np.ndarray, jerk_f, jerk_c, jerk_s,
                 acc_f, acc_c, acc_s, ds: float, y: int, v: float, a: float
                 ) -> tuple[bool, float, float]:
    """The ``a = 0`` state ``(x_e [m], v_e [m/s])`` whose jerk ramp (at the lowest jerk limit
    on its way, of the level of ``v_e``) ends at node y in ``(v, a < 0)``; False when the ramp
    would start before the path or break the acceleration limit on its way."""
    je = jerk[_level_of(speeds, v, top), y]
    for _ in range(6):
        ve = v + 0.5 * a * a / je
        lve = _level_of(speeds, ve, top)
        tau = -a / je
        xe = y * ds - (ve * tau - je * tau * tau * tau / 6.0)
        if xe < 0.0:
            return False, 0.0, 0.0
        i0 = int(xe / ds)
        jm = range_min(jerk_f[lve], jerk_c[lve], jerk_s[lve], i0, y)
        if jm >= je * (1.0 - 1e-12):
            if -a > range_min(acc_f[lve], acc_c[lve], acc_s[lve], i0, y):
                return False, 0.0, 0.0
            return True, xe, ve
        je = jm
    return False, 0.0, 0.0


@_compiled
def _fill(out: np.ndarray, end_brake: np.ndarray, at_end: bool, v_entry: float, xp: int,
          x_from: float, ds: float) -> int:
    """Lower ``out`` to ``v_entry`` (at the end: not under ``end_brake``) at the nodes from xp
    down to the first at or behind ``x_from`` [m]; returns the next node to fill."""
    while xp >= 0 and xp * ds > x_from:
        lim = end_brake[xp] if at_end and end_brake[xp] > v_entry else v_entry
        if lim < out[xp]:
            out[xp] = lim
        xp -= 1
    return xp


@_compiled_nogil
def ramp_down_walk(acc: np.ndarray, step: np.ndarray) -> None:
    """In place, backwards: ``acc[i] = min(acc[i], acc[i + 1] + step[i])`` (the acceleration
    limit comes down before a lower one at no more than ``step`` a node)."""
    for i in range(acc.size - 2, -1, -1):
        lim = acc[i + 1] + step[i]
        if lim < acc[i]:
            acc[i] = lim


@_compiled_nogil
def forward_time(brake: np.ndarray, speeds: np.ndarray, two_a_ds: np.ndarray,
                 v_start: float, ds: float) -> float:
    """Duration [s] of the forward acceleration pass under the envelope ``brake`` (each
    node's acceleration ``two_a_ds / (2 ds)`` that of the level of its speed, levels x
    nodes; no jerk ramps), from ``v_start`` [m/s]."""
    n1 = brake.size
    k_top = speeds.size - 1
    cur = v_start * v_start
    total = 0.0
    v_prev = 0.0
    for i in range(n1):
        if i:
            v = math.sqrt(cur)
            lv = 0
            while lv < k_top and v > speeds[lv]:
                lv += 1
            cur = cur + two_a_ds[lv, i - 1]
        b2 = brake[i] * brake[i]
        if cur > b2:
            cur = b2
        v_i = math.sqrt(cur)
        if i:
            total += 2.0 * ds / max(v_i + v_prev, 1e-12)
        v_prev = v_i
    return total


@_compiled
def _rests_before_end(speeds: np.ndarray, top: int, acc: np.ndarray, jerk: np.ndarray,
                      ds: float, x: int, v: float) -> bool:
    """True if a brake from node ``x`` at ``v`` [m/s] and zero acceleration, with the limits of
    each cell it passes and of its speed's level there (the lower of the cell's two nodes),
    comes to rest before the last node. Each cell is passed at the deceleration it has at its
    start: the brake modelled is slower than the real one."""
    n1 = acc.shape[1]
    a = 0.0
    y = x
    while y < n1 - 1:
        if v <= 1e-6:
            return True
        lv = _level_of(speeds, v, top)
        jc = jerk[lv, y] if jerk[lv, y] < jerk[lv, y + 1] else jerk[lv, y + 1]
        ac = acc[lv, y] if acc[lv, y] < acc[lv, y + 1] else acc[lv, y + 1]
        v2 = v * v + 2.0 * a * ds
        v_new = math.sqrt(v2) if v2 > 0.0 else 0.0
        a = a - jc * ds / v
        if a < -ac:
            a = -ac
        v = v_new
        y += 1
    return v <= 1e-6


@_compiled_nogil
def brake_curves(u: np.ndarray, speeds: np.ndarray, acc: np.ndarray, jerk: np.ndarray,
                 acc_f, acc_c, acc_s, jerk_f, jerk_c, jerk_s, ds: float, v_end: float,
                 end_brake: np.ndarray, out: np.ndarray) -> None:
    """B(s) into ``out``: the highest speed at each node from which, at zero acceleration, a
    jerk-limited brake keeps every U ahead and reaches ``v_end`` at the end.

    Per node c (its U, or ``v_end`` at the end) the fastest brake that ends there at zero
    acceleration is integrated backwards node by node with the limits of the node it passes
    and of the speed level of its speed there (``acc``, ``jerk``: levels x nodes; the range
    minima of the same for the entry ramps): the deceleration grows at the jerk limit over
    each cell's time (taken at the cell's higher speed) up to the acceleration limit (of the
    level its entry would start at), the speed with the cell's lower deceleration, so that
    the curve lies under the exact one. A node x ahead of it at zero acceleration is safe up
    to the speed of an entry ramp that starts at or after x and joins the curve
    (:func:`_brake_entry`); B is the lowest over all c, each brake taken on its own (as the
    closed-form envelope before it: the feed checks the U on the way of every ramp it takes).
    A curve ends where it rises above every U before it (it binds nowhere there) or above the
    U of the node it reaches: no brake passes there that fast, and that node's curve, from
    its U at zero acceleration, rises slower from there on (its deceleration starts at 0).
    At the end, ``end_brake`` (the closed-form brake with the lowest limits to the end) is
    taken where it is higher: the curve starts from rest there, where a first entry needs a
    few nodes.
    """
    n1 = u.shape[0]
    top = speeds.shape[0] - 1
    u_before = np.empty(n1)  # the highest U up to each node
    m = 0.0
    for i in range(n1):
        m = u[i] if u[i] > m else m
        u_before[i] = m
        out[i] = u[i]
    lowered = np.zeros(n1, dtype=np.bool_)  # a node the end's curve left, lowered below U
    for c in range(n1 - 1, 0, -1):
        # a node lowered below its U by the end's own check starts its curve from there, so
        # that the nodes before it can brake down to it
        w = out[c] if lowered[c] else u[c]
        if c == n1 - 1 and v_end < w:
            w = v_end
        if w < out[c]:
            out[c] = w
        v, a = w, 0.0
        v_entry = w  # the last valid entry's speed; it holds for the nodes up to xp
        xp = c - 1
        y = c
        while y > 0:
            if v <= 1e-9:  # from rest (the end): the exact jerk ramp over the cell
                jc = jerk[0, y] if jerk[0, y] < jerk[0, y - 1] else jerk[0, y - 1]
                ac = acc[0, y] if acc[0, y] < acc[0, y - 1] else acc[0, y - 1]
                t = (6.0 * ds / jc) ** (1.0 / 3.0)
                if jc * t <= ac:
                    v_new, a_new = 0.5 * jc * t * t, -jc * t
                else:
                    ta = ac / jc
                    va = 0.5 * jc * ta * ta
                    v_new = math.sqrt(va * va + 2.0 * ac * (ds - jc * ta ** 3 / 6.0))
                    a_new = -ac
            else:
                v_new = math.sqrt(v * v - 2.0 * a * ds)
                v_hi = v_new
                a_new = a
                for _ in range(3):
                    lv = _level_of(speeds, v_hi, top)
                    jc = jerk[lv, y] if jerk[lv, y] < jerk[lv, y - 1] else jerk[lv, y - 1]
                    a_new = a - jc * ds / v_hi
                    lve = _level_of(speeds, v_new + 0.5 * a_new * a_new / jc, top)
                    ac = acc[lve, y] if acc[lve, y] < acc[lve, y - 1] else acc[lve, y - 1]
                    if a_new < -ac:
                        a_new = -ac
                    v_hi = math.sqrt(v * v - 2.0 * a_new * ds)
            y -= 1
            v, a = v_new, a_new
            if v > u_before[y] or v > u[y] * (1.0 + 1e-12):
                break
            if a >= 0.0:
                continue
            ok, xe, ve = _brake_entry(speeds, top, jerk, jerk_f, jerk_c, jerk_s, acc_f, acc_c,
                                      acc_s, ds, y, v, a)
            if not ok:
                continue
            xp = _fill(out, end_brake, c == n1 - 1, v_entry, xp, xe, ds)
            v_entry = ve
        # the nodes between the last valid entry and where the curve ended (down to node y):
        # they coast to that entry
        xp = _fill(out, end_brake, c == n1 - 1, v_entry, xp, (y - 0.5) * ds, ds)
        if c == n1 - 1:
            # before that no entry of the end's curve was valid (each started above U), so
            # no curve says these nodes can stop by the end: one whose brake to rest does not
            # end before the end gets the closed-form brake to the end, down to where that
            # rises above every U before it
            while xp >= 0 and end_brake[xp] < u_before[xp]:
                if end_brake[xp] < out[xp] and not _rests_before_end(
                        speeds, top, acc, jerk, ds, xp, out[xp]):
                    out[xp] = end_brake[xp]
                    lowered[xp] = True
                xp -= 1


def warm_up() -> None:
    """Load the compiled cycle now (from numba's cache, or compile it: ~20 s once), not in
    the first cycle of the first CP block (a process pays ~0.2 s for the load)."""
    n = 4
    st = np.zeros(STATE_SIZE)
    st[OVERRIDE] = 1.0
    par = np.array([n, 1000.0, 0.004, 0.0005, 4000.0])
    u = np.full(n + 1, 0.1)
    speeds = np.array([np.inf])
    fine = np.ones((1, BLOCK_BITS + 1, n + 1))
    coarse = np.ones((1, 1, 1))
    suffix = np.ones((1, n + 1))
    out = np.empty((3, 8))
    feed_cycles(st, par, u, u.copy(), speeds, fine, coarse, suffix, fine, coarse, suffix,
                fine[0], coarse[0], suffix[0], out[0], out[1], out[2], 8, math.inf, False)
    stop_distance(0.1, 1.0, 10.0)
    b = np.empty(n + 1)
    brake_curves(u, np.array([np.inf]), fine[:, 0], fine[:, 0], fine, coarse, suffix, fine,
                 coarse, suffix, 0.001, 0.0, np.zeros(n + 1), b)
    ramp_down_walk(b, u)
    forward_time(b, speeds, fine[:, 0], 0.0, 0.001)
