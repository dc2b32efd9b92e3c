"""Serial manipulator (SM): belt axis d1 and the planar arm th1..th3, eq. (4)-(11).

``theta_s = [d1, th1, th2, th3]`` (m, rad) and ``x_s = [x, y, z, phi]`` (m, rad), where
``(x, y, z)`` is ``O_eS`` in MCS (frame 0S) and ``phi = th1 + th2 + th3``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agebot_core.errors import KinematicsError, KinStatus
from agebot_core.kinematics._xp import ARRAY, wrap_angle
from agebot_core.params import DEFAULT_PARAMS, RobotParams


def sm_forward_xp(d1: Any, t1: Any, t2: Any, t3: Any, p: RobotParams, xp: Any) -> Any:

    """Eq. (5) on components: returns ``(x, y, z, phi)``."""
    t12 = t1 + t2
    phi = t12 + t3
    s1, c1, s12, c12, s123, c123 = xp.sin(t1), xp.cos(t1), xp.sin(t12), xp.cos(t12), \
        xp.sin(phi), xp.cos(phi)
    x = -p.L5 * c123 - p.L4 * s123 - p.L3 * s12 - p.L2 * s1
    y = -p.L5 * s123 + p.L4 * c123 + p.L3 * c12 + p.L2 * c1 + p.L1
    return x, y, d1, phi


def sm_inverse_xp(x: Any, y: Any, z: Any, phi: Any, p: RobotParams, elbow: int,
                  xp: Any) -> Any:

    """Eq. (6)-(11) with the eq. (8) fix (kinematics note 2), on components.

    Returns ``(d1, th1, th2, th3, cos_th2)``; the pose is reachable iff ``|cos_th2| <= 1``.
    ``th3`` is wrapped to (-pi, pi].
    """
    sphi, cphi = xp.sin(phi), xp.cos(phi)
    wx = p.L5 * sphi + y - p.L1 - p.L4 * cphi  # eq. (7)-(8): O3 in F1
    wy = -p.L5 * cphi - x - p.L4 * sphi
    c2 = (wx * wx + wy * wy - p.L2 * p.L2 - p.L3 * p.L3) / (2.0 * p.L2 * p.L3)
    s2 = elbow * xp.sqrt(xp.maximum(1.0 - c2 * c2, 0.0))
    th2 = xp.atan2(s2, c2)
    k1 = p.L2 + p.L3 * c2
    k2 = p.L3 * s2
    th1 = xp.atan2(-k2 * wx + k1 * wy, k1 * wx + k2 * wy)  # eq. (10); 1/r^2 cancels in atan2
    th3 = wrap_angle(phi - th1 - th2, xp)
    return z, th1, th2, th3, c2


def sm_end_rotation_xp(phi: Any, xp: Any) -> Any:

    """Rotation of the SM end frame eS in MCS, row-major 9-tuple: R1 Rz(phi) R_eS^4 (eq. 4)."""
    s, c = xp.sin(phi), xp.cos(phi)
    zero = 0.0 * s
    return (-s, zero, -c, c, zero, -s, zero, zero - 1.0, zero)


def _as_batch(values: np.ndarray | list[float], n: int, field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise KinematicsError(f"{field} has shape {arr.shape}, expected (..., {n})",
                              KinStatus.INVALID)
    if not np.all(np.isfinite(arr)):
        raise KinematicsError(f"{field} contains NaN or infinity: {arr.tolist()}",
                              KinStatus.INVALID)
    return arr


def sm_forward(theta_s: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS
               ) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of the SM, eq. (4)-(5).

    Args:
        theta_s: ``[d1, th1, th2, th3]`` [m, rad], shape (..., 4).
        p: robot parameters.

    Returns:
        ``x_s = [x, y, z, phi]`` [m, rad], shape (..., 4), and ``T_eS^0S``, shape (..., 4, 4).
    """
    th = _as_batch(theta_s, 4, "theta_s")
    x, y, z, phi = sm_forward_xp(th[..., 0], th[..., 1], th[..., 2], th[..., 3], p, ARRAY)
    x_s = np.stack([x, y, z, phi], axis=-1)
    rot = np.stack(sm_end_rotation_xp(phi, ARRAY), axis=-1).reshape((*th.shape[:-1], 3, 3))
    t = np.zeros((*th.shape[:-1], 4, 4))
    t[..., :3, :3] = rot
    t[..., :3, 3] = x_s[..., :3]
    t[..., 3, 3] = 1.0
    return x_s, t


def sm_inverse(x_s: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
               elbow: int = 1) -> np.ndarray:
    """Inverse kinematics of the SM, eq. (6)-(11).

    Args:
        x_s: ``[x, y, z, phi]`` [m, rad], shape (..., 4).
        p: robot parameters.
        elbow: ``+1`` for ``sin(th2) >= 0``, ``-1`` for ``sin(th2) <= 0``.

    Returns:
        ``[d1, th1, th2, th3]`` [m, rad], shape (..., 4); ``th3`` wrapped to (-pi, pi].

    Raises:
        KinematicsError: ``UNREACHABLE_SM`` when the wrist centre is out of the arm's reach.
    """
    if elbow not in (1, -1):
        raise KinematicsError(f"elbow = {elbow!r} must be +1 or -1", KinStatus.INVALID)
    xs = _as_batch(x_s, 4, "x_s")
    d1, t1, t2, t3, c2 = sm_inverse_xp(xs[..., 0], xs[..., 1], xs[..., 2], xs[..., 3], p, elbow,
                                       ARRAY)
    bad = np.abs(c2) > 1.0
    if np.any(bad):
        idx = np.argwhere(np.atleast_1d(bad))[0]
        raise KinematicsError(
            f"x_s{list(idx) if xs.ndim > 1 else ''} is unreachable: cos th2 = "
            f"{float(np.atleast_1d(c2)[tuple(idx)]):.6g} is outside -1..1",
            KinStatus.UNREACHABLE_SM)
    return np.stack([d1, t1, t2, t3], axis=-1)


def sm_jacobian(theta_s: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """Jacobian d x_s / d theta_s of eq. (5), shape (..., 4, 4) [m/m, m/rad, rad/rad]."""
    th = _as_batch(theta_s, 4, "theta_s")
    t1 = th[..., 1]
    t12 = t1 + th[..., 2]
    t123 = t12 + th[..., 3]
    s1, c1, s12, c12 = np.sin(t1), np.cos(t1), np.sin(t12), np.cos(t12)
    s123, c123 = np.sin(t123), np.cos(t123)
    j = np.zeros((*th.shape[:-1], 4, 4))
    dx3 = p.L5 * s123 - p.L4 * c123
    dx2 = dx3 - p.L3 * c12
    dy3 = -p.L5 * c123 - p.L4 * s123
    dy2 = dy3 - p.L3 * s12
    j[..., 0, 1], j[..., 0, 2], j[..., 0, 3] = dx2 - p.L2 * c1, dx2, dx3
    j[..., 1, 1], j[..., 1, 2], j[..., 1, 3] = dy2 - p.L2 * s1, dy2, dy3
    j[..., 2, 0] = 1.0
    j[..., 3, 1:] = 1.0
    return j

