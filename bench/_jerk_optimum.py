"""A jerk-limited near-time-optimal time law of a CP block: the reference ``cp_duration``
measures how far our feed is from what the limits allow (benchmark only).

TOPP-RA, the ``cp_duration`` peer, has no jerk limit. This reference has the same velocity
and acceleration limits as that peer (axes, programmed TCP speed and turning rate, TCP normal
and tangential acceleration) and, on top, every axis jerk limit and the TCP (tangential) jerk
limit, the ones our feed keeps. It is found by sequential linear programming over
``b = v^2`` on the nodes of a grid along the path (as in Debrouwere et al., "Time-optimal path
following for robots with convex-concave constraints using sequential convex programming",
IEEE TRO 2013):

- on cell c, the path acceleration is ``a_c = (b_{c+1} - b_c) / (2 h)``; every coordinate y
  (the 7 joints and the TCP arc length) keeps ``|y'' b + y' a_c| <= a_max`` at both nodes of
  the cell, and ``b <= U^2`` its velocity limits: linear in ``b``;
- at an inner node the coordinate's jerk is ``sqrt(b) L`` with ``L = y''' b + 3 y'' a + y' da/ds``
  (``a`` and ``da/ds`` from the two cells next to the node), so ``|L| <= j_max / sqrt(b)``.
  The right side is convex in ``b``: its tangent at the last iterate lies under it, so each
  linear program keeps the true constraint (every iterate is feasible) and the tangent is
  exact at convergence;
- the first and last cell, where ``v`` leaves or reaches 0, keep ``b^1.5 <= 2 j_max h^2 / |y'|``
  (the jerk of a cell that starts its acceleration from zero);
- the objective, the duration ``sum 2 h / (sqrt(b_c) + sqrt(b_{c+1}))``, is linearized at the
  last iterate within a trust region that grows on success and shrinks otherwise.

scipy's HiGHS solves each linear program. The result is a reference, not a plan (10-20 s of
CPU per block): the grid (``h``) and the node derivatives make its law at 2 kHz exceed a jerk
limit here and there, so the programs keep :data:`JERK_SHARE` of the limits and
:func:`jerk_optimum` reports how well the 2 kHz law keeps the full ones.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sparse
from scipy.integrate import cumulative_trapezoid
from scipy.optimize import linprog

from agebot_core.params import RobotParams
from agebot_core.planning.feedrate import PathTable, fd_derivatives
from agebot_core.planning.interpolator import _CpBlock
from agebot_core.planning.paths import ORIENTATION_RADIUS

DT = 0.0005
JERK_SHARE = 0.8
"""Share of the jerk limits the linear programs keep [-]: the node model's jerk (differences of
the cells' accelerations, node derivatives on a 2 mm grid) is not exactly the 2 kHz law's. On
the reference set, at 0.8 the 2 kHz law keeps every jerk limit within 1 % on 99.9 % of the
samples (peak 1.03 of a limit); at 0.9 on 98.9 % (peak 1.16); at 1.0 on 68 % (peak 1.28)."""


def _coordinates(block: _CpBlock, table: PathTable, p: RobotParams, h: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Grid ``s`` [m] of step about ``h``, the derivatives y', y'', y''' of the 8 coordinates
    there, (m, 8) each, and the speed limit U [m/s] (the lowest of each grid window)."""
    n = table.nodes
    s_fine = np.linspace(0.0, table.length, n + 1)
    x, tcp = block.path.evaluate(s_fine)
    sigma = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))])
    y1, y2, y3 = fd_derivatives(np.column_stack([table.q_nodes, sigma]), table.ds)
    t1, t2, _ = fd_derivatives(tcp, table.ds)
    speed = np.linalg.norm(t1, axis=1)
    tangent = t1 / np.maximum(speed, 1e-12)[:, None]
    normal = np.linalg.norm(t2 - np.sum(t2 * tangent, axis=1)[:, None] * tangent, axis=1)
    turning = np.gradient(x, table.ds, axis=0)
    turning = np.maximum(np.abs(turning[:, 3]), np.linalg.norm(turning[:, 4:], axis=1))
    programmed = np.minimum(block.path.speed_at(s_fine), p.tcp_max_velocity)
    u = np.minimum.reduce([
        programmed / np.maximum(np.maximum(speed, ORIENTATION_RADIUS * turning), 1e-12),
        np.sqrt(p.tcp_max_acceleration / np.maximum(normal, 1e-12)),
        (p.max_velocity / np.maximum(np.abs(y1[:, :7]), 1e-12)).min(axis=1)])
    m = max(1, round(h / table.ds))
    keep = np.arange(0, n + 1, m)
    if keep[-1] != n:
        keep = np.r_[keep, n]
    u_grid = np.array([u[max(0, i - m // 2): i + m // 2 + 1].min() for i in keep])
    # y''' jumps at knots and blend joins: each kept node takes the one of largest magnitude
    # within its window (with its sign), so that a jump between kept nodes is not lost
    y3_grid = np.empty((keep.size, y3.shape[1]))
    for row, i in enumerate(keep):
        window = y3[max(0, i - m): i + m + 1]
        y3_grid[row] = window[np.argmax(np.abs(window), axis=0), np.arange(y3.shape[1])]
    return s_fine[keep], y1[keep], y2[keep], y3_grid, u_grid


def _duration(s: np.ndarray, b: np.ndarray) -> float:
    r = np.sqrt(np.maximum(b, 0.0))
    return float(np.sum(2.0 * np.diff(s) / np.maximum(r[:-1] + r[1:], 1e-12)))


def _optimise(s: np.ndarray, y1: np.ndarray, y2: np.ndarray, y3: np.ndarray, u: np.ndarray,
              b_start: np.ndarray, a_max: np.ndarray, j_max: np.ndarray,
              iterations: int) -> np.ndarray:
    """The SLP of the module docstring from the feasible ``b_start``; returns ``b`` [m^2/s^2]."""
    n = s.size - 1
    h = np.diff(s)
    cells = np.arange(n)
    acc = sparse.csr_matrix((np.r_[-0.5 / h, 0.5 / h], (np.r_[cells, cells],
                                                          np.r_[cells, cells + 1])),
                            shape=(n, n + 1))
    eye = sparse.identity(n + 1, format="csr")
    acc_rows, acc_rhs = [], []
    for end in (0, 1):
        node = cells + end
        for k in range(8):
            acc_rows.append(sparse.diags(y2[node, k]) @ eye[node]
                            + sparse.diags(y1[node, k]) @ acc)
            acc_rhs.append(np.full(n, a_max[k]))
    acc_block = sparse.vstack(acc_rows).tocsr()
    acc_lim = np.concatenate(acc_rhs)
    inner = np.arange(1, n)
    h_mid = 0.5 * (h[inner] + h[inner - 1])
    a_in, a_out = acc[inner - 1], acc[inner]
    jerk_rows = [sparse.diags(y3[inner, k]) @ eye[inner]
                 + sparse.diags(1.5 * y2[inner, k]) @ (a_in + a_out)
                 + sparse.diags(y1[inner, k] / h_mid) @ (a_out - a_in) for k in range(8)]
    b_hi = np.r_[0.0, u[1:-1] ** 2, 0.0]
    for cell, node in ((0, 1), (n - 1, n - 1)):  # the cells that leave and reach v = 0
        lever = np.maximum(np.abs(y1[node]), 1e-12)
        b_hi[node] = min(b_hi[node], float(np.min(2.0 * j_max * h[cell] ** 2 / lever)) ** (2 / 3))
    b = np.minimum(b_start, b_hi)
    rho = 0.5
    best = _duration(s, b)
    for _ in range(iterations):
        bi = np.maximum(b[inner], 1e-12)
        tangent = [sparse.diags(0.5 * j_max[k] * bi ** -1.5) @ eye[inner] for k in range(8)]
        a_ub = sparse.vstack([acc_block, -acc_block,
                              *[jr + tg for jr, tg in zip(jerk_rows, tangent, strict=True)],
                              *[-jr + tg for jr, tg in zip(jerk_rows, tangent, strict=True)]])
        b_ub = np.concatenate([acc_lim, acc_lim, *[1.5 * j_max[k] * bi ** -0.5 for k in range(8)],
                               *[1.5 * j_max[k] * bi ** -0.5 for k in range(8)]])
        r = np.sqrt(np.maximum(b, 1e-12))
        per_cell = 2.0 * h / np.maximum(r[:-1] + r[1:], 1e-9) ** 2
        gain = (np.r_[per_cell, 0.0] + np.r_[0.0, per_cell]) / (2.0 * r)
        lo = np.maximum(b * (1.0 - rho), 0.0)
        hi = np.maximum(np.minimum(b * (1.0 + rho) + 1e-6 * rho, b_hi), lo)
        res = linprog(-gain, A_ub=a_ub, b_ub=b_ub, bounds=np.column_stack([lo, hi]),
                      method="highs")
        if res.status == 0 and _duration(s, res.x) < best - 1e-6:
            b, best = res.x, _duration(s, res.x)
            rho = min(1.5 * rho, 1.0)
        else:
            rho *= 0.5
            if rho < 2e-3:
                break
    return b


def _jerk_check(s: np.ndarray, b: np.ndarray, block: _CpBlock, table: PathTable,
                p: RobotParams) -> tuple[float, float]:
    """Of the law at 2 kHz, the axes and the TCP: the largest jerk over its limit [-] and the
    share of samples with a jerk more than 1 % over [-] (finite differences, as
    ``limit_violations``).

    The law at 2 kHz: the path acceleration runs linearly between the cells' ``a_c`` (at the
    cells' middle times, 0 at both ends), so its path jerk is the node model's; it is
    integrated twice, cut where it reaches its farthest point and scaled onto the path's
    length (the two integrations end within 1 % of it).
    """
    r = np.sqrt(np.maximum(b, 0.0))
    dt = 2.0 * np.diff(s) / np.maximum(r[:-1] + r[1:], 1e-12)
    t = np.r_[0.0, np.cumsum(dt)]
    knots_t = np.r_[0.0, t[:-1] + 0.5 * dt, t[-1]]
    knots_a = np.r_[0.0, np.diff(b) / (2.0 * np.diff(s)), 0.0]
    tk = np.arange(0.0, t[-1] + DT, DT)
    vk = cumulative_trapezoid(np.interp(tk, knots_t, knots_a), tk, initial=0.0)
    sk = cumulative_trapezoid(vk, tk, initial=0.0)
    end = int(np.argmax(sk)) + 1  # where it stands (its speed at the end is ~1e-7 m/s off)
    sk = sk[:end] * (table.length / sk[end - 1])
    _, q, _, _ = table.evaluate_many(sk)
    _, tcp = block.path.evaluate(sk)
    sigma = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))]
    jerk = np.diff(np.column_stack([q, sigma]), 3, axis=0) / DT**3
    ratio = (np.abs(jerk) / np.r_[p.max_jerk, p.tcp_max_jerk]).max(axis=1)
    return float(ratio.max()), float(np.mean(ratio > 1.01))


def jerk_optimum(block: _CpBlock, table: PathTable, feed_law: np.ndarray, p: RobotParams,
                 jerk_share: float = JERK_SHARE, h: float = 0.002, iterations: int = 60
                 ) -> tuple[float, float, float]:
    """Jerk-limited near-optimal duration [s] of a CP block, and of its 2 kHz resampling the
    peak jerk ratio [-] and the share of samples over a jerk limit [-] (:func:`_jerk_check`).

    Args:
        block: the CP block (its geometry gives the TCP path).
        table: its feed table (the joints on the grid).
        feed_law: our feed's states ``(t, s, v, a)`` on the block (the start: 0.6 of its
            speed, which keeps every limit with room).
        p: robot parameters (the limits).
        jerk_share: share of every jerk limit the linear programs use [-].
        h: grid step [m].
        iterations: most linear programs.
    """
    s, y1, y2, y3, u = _coordinates(block, table, p, h)
    b_start = (0.6 * np.interp(s, feed_law[:, 1], feed_law[:, 2])) ** 2
    a_max = np.r_[p.max_acceleration, p.tcp_max_acceleration]
    j_max = jerk_share * np.r_[p.max_jerk, p.tcp_max_jerk]
    b = _optimise(s, y1, y2, y3, u, b_start, a_max, j_max, iterations)
    return (_duration(s, b), *_jerk_check(s, b, block, table, p))
