"""Parallel spherical wrist (PM): eq. (12)-(19) with docs/kinematics.md notes 4-7.

``x_p = [alpha, beta, gamma]`` [rad] are the XYZ Euler angles of the platform in the PM base
frame, ``R = Rx(alpha) Ry(beta) Rz(gamma)``. ``lengths = [l1, l2, l3]`` [m] are the actuator
extensions ``|B_i C_i|``. The assembled branch of eq. (16) is ``l_i = bd_iz - sqrt(...)`` (note 5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from agebot_core.errors import KinematicsError, KinStatus
from agebot_core.kinematics._xp import ARRAY, SCALAR, rot_xyz
from agebot_core.params import DEFAULT_PARAMS, RobotParams

_TINY = 1e-300


def pm_inverse_xp(a: Any, b: Any, g: Any, p: RobotParams, xp: Any,
                  jacobian: bool = False) -> Any:

    """Eq. (13)-(16) on components, with the inverse Jacobian rows if asked.

    Returns ``(lengths, margins, discs, jac)``: ``lengths`` the three ``l_i``; ``margins`` the
    three ``bd_iz - l_i = sqrt(l^2 - bd_ix^2 - bd_iy^2)`` (0 when unreachable); ``discs`` the
    three ``l^2 - bd_ix^2 - bd_iy^2`` (negative means unreachable); ``jac`` None or the 3x3
    inverse Jacobian ``d l / d x_p`` as a row-major 9-tuple.
    """
    r0, r1, _, r3, r4, _, r6, r7, _ = (rot := rot_xyz(a, b, g, xp))[0]
    sa, ca, sb, cb = rot[1]
    ll = p.l * p.l
    lengths: list[Any] = []
    margins: list[Any] = []
    discs: list[Any] = []
    jac: list[Any] = []
    for bx, by, dx, dy in p.pm_links:
        rx = r0 * dx + r1 * dy  # O_eP D_i in the base frame (platform vertex, z_eP = 0)
        ry = r3 * dx + r4 * dy
        rz = r6 * dx + r7 * dy
        bdx = rx - bx
        bdy = ry - by
        disc = ll - bdx * bdx - bdy * bdy
        h = xp.sqrt(xp.maximum(disc, 0.0))
        lengths.append(p.v + rz - h)
        margins.append(h)
        discs.append(disc)
        if jacobian:
            inv_h = 1.0 / xp.maximum(h, _TINY)
            # (O_eP D_i x C_i D_i) / (bd_iz - l_i), with C_i D_i = (bdx, bdy, h)
            m0 = ry - rz * bdy * inv_h
            m1 = rz * bdx * inv_h - rx
            m2 = (rx * bdy - ry * bdx) * inv_h
            jac.extend((m0, m1 * ca + m2 * sa, m0 * sb - m1 * sa * cb + m2 * ca * cb))
    return lengths, margins, discs, (tuple(jac) if jacobian else None)


def pm_status_xp(margins: Any, discs: Any, p: RobotParams, xp: Any) -> Any:

    """KinStatus of a PM pose from the outputs of :func:`pm_inverse_xp`."""
    margin = xp.minimum(xp.minimum(margins[0], margins[1]), margins[2])
    disc = xp.minimum(xp.minimum(discs[0], discs[1]), discs[2])
    singular = xp.where(margin < p.singular_margin * p.l, int(KinStatus.SINGULAR_PM), 0)
    return xp.where(disc < 0.0, int(KinStatus.UNREACHABLE_PM), singular)


def solve3_xp(j: Any, rhs: Any) -> Any:

    """Solve the 3x3 system ``J x = rhs`` (row-major 9-tuple ``j``) by the adjugate."""
    a0, a1, a2, b0, b1, b2, c0, c1, c2 = j
    # columns of adj(J): b x c, c x a, a x b
    u0, u1, u2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    v0, v1, v2 = c1 * a2 - c2 * a1, c2 * a0 - c0 * a2, c0 * a1 - c1 * a0
    w0, w1, w2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    det = a0 * u0 + a1 * u1 + a2 * u2
    r0, r1, r2 = rhs
    inv = 1.0 / det
    return ((u0 * r0 + v0 * r1 + w0 * r2) * inv,
            (u1 * r0 + v1 * r1 + w1 * r2) * inv,
            (u2 * r0 + v2 * r1 + w2 * r2) * inv)


def _check(values: np.ndarray | list[float] | tuple[float, ...], field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 3:
        raise KinematicsError(f"{field} has shape {arr.shape}, expected (..., 3)",
                              KinStatus.INVALID)
    if not np.all(np.isfinite(arr)):
        raise KinematicsError(f"{field} contains NaN or infinity: {arr.tolist()}",
                              KinStatus.INVALID)
    return arr


def explain_pm(x_p: tuple[float, float, float], p: RobotParams, status: int) -> str:
    """Human-readable reason why the wrist pose ``x_p`` [rad] has ``status``."""
    _, margins, discs, _ = pm_inverse_xp(*x_p, p, SCALAR)
    deg = ", ".join(f"{math.degrees(v):.3f}" for v in x_p)
    if status == KinStatus.UNREACHABLE_PM:
        i = min(range(3), key=lambda k: discs[k])
        return (f"wrist orientation (alpha, beta, gamma) = ({deg}) deg is unreachable: "
                f"link {i + 1} cannot close (l^2 - bd_x^2 - bd_y^2 = {discs[i] * 1e6:.1f} "
                "mm^2 < 0)")
    i = min(range(3), key=lambda k: margins[k])
    return (f"wrist orientation (alpha, beta, gamma) = ({deg}) deg is near-singular: link {i + 1} "
            f"is nearly horizontal (bd_z - l_{i + 1} = {margins[i] * 1e3:.2f} mm, limit "
            f"{p.singular_margin * p.l * 1e3:.2f} mm)")


def pm_inverse(x_p: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """Inverse kinematics of the PM, eq. (13)-(16).

    Args:
        x_p: ``[alpha, beta, gamma]`` [rad], shape (..., 3).
        p: robot parameters.

    Returns:
        ``[l1, l2, l3]`` [m], shape (..., 3).

    Raises:
        KinematicsError: ``UNREACHABLE_PM`` (a link cannot close) or ``SINGULAR_PM`` (a link
            nearly horizontal, ``bd_iz - l_i < singular_margin * l``).
    """
    xp_ = _check(x_p, "x_p")
    lengths, margins, discs, _ = pm_inverse_xp(xp_[..., 0], xp_[..., 1], xp_[..., 2], p, ARRAY)
    status = np.atleast_1d(pm_status_xp(margins, discs, p, ARRAY))
    if np.any(status):
        idx = tuple(np.argwhere(status)[0])
        flat = xp_.reshape(-1, 3)[np.ravel_multi_index(idx, status.shape)] if xp_.ndim > 1 else xp_
        where = f"x_p{list(idx)}: " if xp_.ndim > 1 else ""
        raise KinematicsError(where + explain_pm(tuple(flat.tolist()), p, int(status[idx])),
                              KinStatus(int(status[idx])))
    return np.stack(lengths, axis=-1)


def pm_inverse_jacobian(x_p: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS
                        ) -> np.ndarray:
    """Inverse Jacobian ``d l / d x_p`` of the PM (the matrix after eq. 18).

    Row i is ``(O_eP D_i x C_i D_i)^T / (bd_iz - l_i)`` times the map from XYZ-Euler rates to
    angular velocity. Shape (..., 3, 3) [m/rad]. Singular where ``bd_iz - l_i -> 0``.
    """
    xp_ = _check(x_p, "x_p")
    _, _, _, jac = pm_inverse_xp(xp_[..., 0], xp_[..., 1], xp_[..., 2], p, ARRAY, jacobian=True)
    return np.stack(np.broadcast_arrays(*jac), axis=-1).reshape((*xp_.shape[:-1], 3, 3))


@dataclass(frozen=True)
class PMForwardResult:
    """Outcome of the PM forward Newton iteration."""

    x_p: np.ndarray
    """``[alpha, beta, gamma]`` [rad], shape (..., 3); the last iterate where not converged."""
    iterations: int
    """Newton steps taken (the most over a batch)."""
    residual: np.ndarray
    """``max_i |l_i - G_P(x_p)_i|`` [m], shape (...)."""
    status: np.ndarray
    """KinStatus per pose, shape (...); 0 when converged."""


def _pm_forward_scalar(lengths: tuple[float, float, float], p: RobotParams,
                       x0: tuple[float, float, float], tol: float, max_iter: int
                       ) -> tuple[tuple[float, float, float], int, float, int]:
    a, b, g = x0
    l1, l2, l3 = lengths
    for it in range(max_iter + 1):
        (g1, g2, g3), margins, discs, jac = pm_inverse_xp(a, b, g, p, SCALAR, jacobian=True)
        e1, e2, e3 = l1 - g1, l2 - g2, l3 - g3
        res = max(abs(e1), abs(e2), abs(e3))
        status = pm_status_xp(margins, discs, p, SCALAR)
        if status:
            return (a, b, g), it, res, int(status)
        if res <= tol:
            return (a, b, g), it, res, 0
        if it == max_iter:
            break
        da, db, dg = solve3_xp(jac, (e1, e2, e3))
        a, b, g = a + da, b + db, g + dg
    return (a, b, g), max_iter, res, int(KinStatus.NOT_CONVERGED)


def pm_forward_codes(lengths: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
                     x0: np.ndarray | list[float] | None = None, tol: float = 1e-12,
                     max_iter: int = 30) -> PMForwardResult:
    """Forward kinematics of the PM by Newton on ``G_P(x_p) = lengths`` (eq. 18-19, ``hK = I``).

    Never raises on a pose: failures are reported in ``status``.

    Args:
        lengths: ``[l1, l2, l3]`` [m], shape (..., 3).
        p: robot parameters.
        x0: start ``[alpha, beta, gamma]`` [rad], broadcastable; home (zeros) if None.
        tol: residual tolerance on the lengths [m].
        max_iter: most Newton steps.
    """
    lens = _check(lengths, "lengths")
    start = np.zeros(lens.shape) if x0 is None else np.broadcast_to(_check(x0, "x0"), lens.shape)
    if lens.ndim == 1:
        x1, it1, res1, status1 = _pm_forward_scalar(
            (float(lens[0]), float(lens[1]), float(lens[2])), p,
            (float(start[0]), float(start[1]), float(start[2])), tol, max_iter)
        return PMForwardResult(np.array(x1), it1, np.array(res1), np.array(status1))
    a, b, g = (start[..., k].copy() for k in range(3))
    status = np.zeros(lens.shape[:-1], dtype=np.int64)
    done = np.zeros(lens.shape[:-1], dtype=bool)
    res = np.full(lens.shape[:-1], np.inf)
    it = 0
    for it in range(max_iter + 1):
        glen, margins, discs, jac = pm_inverse_xp(a, b, g, p, ARRAY, jacobian=True)
        e = [lens[..., k] - glen[k] for k in range(3)]
        res = np.maximum(np.maximum(np.abs(e[0]), np.abs(e[1])), np.abs(e[2]))
        st = pm_status_xp(margins, discs, p, ARRAY)
        status = np.where(done, status, st)
        done = done | (st != 0) | (res <= tol)
        if np.all(done) or it == max_iter:
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            d = solve3_xp(jac, e)
        live = ~done
        a = np.where(live, a + d[0], a)
        b = np.where(live, b + d[1], b)
        g = np.where(live, g + d[2], g)
    status = np.where(~done, int(KinStatus.NOT_CONVERGED), status)
    return PMForwardResult(np.stack([a, b, g], axis=-1), it, res, status)


def pm_forward(lengths: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
               x0: np.ndarray | list[float] | None = None, tol: float = 1e-12,
               max_iter: int = 30) -> np.ndarray:
    """Forward kinematics of the PM, ``[alpha, beta, gamma]`` [rad], shape (..., 3).

    See :func:`pm_forward_codes` for the arguments.

    Raises:
        KinematicsError: when a pose does not converge or passes an unreachable or singular
            orientation on the way.
    """
    result = pm_forward_codes(lengths, p, x0, tol, max_iter)
    status = np.atleast_1d(result.status)
    if np.any(status):
        idx = tuple(np.argwhere(status)[0])
        lens = np.asarray(lengths, dtype=float).reshape(-1, 3)[
            np.ravel_multi_index(idx, status.shape) if status.ndim and len(status) > 1 else 0]
        code = KinStatus(int(status[idx]))
        raise KinematicsError(
            f"lengths = ({', '.join(f'{v * 1e3:.4f}' for v in lens)}) mm: PM forward kinematics "
            f"failed ({code.name}, residual {float(np.atleast_1d(result.residual)[idx]) * 1e3:.3g}"
            f" mm after {result.iterations} Newton steps)", code)
    return result.x_p


class PMObserver:
    """Per-cycle observer of the wrist orientation, eq. (18) discretized with ``h K = I``.

    One Newton step per control cycle, warm-started from the previous cycle, fed with the
    measured lengths and their rates:
    ``x_{k+1} = x_k + J_P(x_k) [h dl_m + (l_m - G_P(x_k))]``. :meth:`update` returns the
    corrected estimate at the measurement time, ``x_k + J_P(x_k)(l_m - G_P(x_k))``; the term
    ``h J_P dl_m`` predicts the next cycle.
    """

    def __init__(self, p: RobotParams = DEFAULT_PARAMS,
                 x0: tuple[float, float, float] = (0.0, 0.0, 0.0), dt: float = 0.0005) -> None:
        """Args: p: robot parameters; x0: start orientation [rad]; dt: cycle time [s]."""
        self.p = p
        self.dt = dt
        self._pred = (float(x0[0]), float(x0[1]), float(x0[2]))
        self.x_p: tuple[float, float, float] = self._pred
        """Last corrected estimate ``[alpha, beta, gamma]`` [rad]."""
        self.status = 0
        """KinStatus of the last update (0 when fine)."""

    def reset(self, x0: tuple[float, float, float]) -> None:
        """Restart from ``x0`` [rad]."""
        self._pred = (float(x0[0]), float(x0[1]), float(x0[2]))
        self.x_p = self._pred

    def update(self, lengths: tuple[float, float, float],
               rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> tuple[float, float, float]:
        """One observer step.

        Args:
            lengths: measured ``l1, l2, l3`` [m].
            rates: measured ``dl1, dl2, dl3`` [m/s].

        Returns:
            The estimate ``(alpha, beta, gamma)`` [rad] at the time of ``lengths``. When the
            predicted pose is unreachable or singular the estimate is held and ``status`` is set.
        """
        a, b, g = self._pred
        glen, margins, discs, jac = pm_inverse_xp(a, b, g, self.p, SCALAR, jacobian=True)
        self.status = int(pm_status_xp(margins, discs, self.p, SCALAR))
        if self.status:
            return self.x_p
        e = (lengths[0] - glen[0], lengths[1] - glen[1], lengths[2] - glen[2])
        da, db, dg = solve3_xp(jac, e)
        h = self.dt
        pa, pb, pg = solve3_xp(jac, (h * rates[0], h * rates[1], h * rates[2]))
        self.x_p = (a + da, b + db, g + dg)
        self._pred = (a + da + pa, b + db + pb, g + dg + pg)
        return self.x_p
