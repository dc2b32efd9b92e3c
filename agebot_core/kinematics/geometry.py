"""Where the robot's bodies are: joint centres and wrist points in MCS, for drawing and checks.

:func:`link_points` returns, for joints of shape (..., 7), the points [m] of the kinematic
chain (eq. 4-5 and 13-16): the carriage on the belt, the arm base, the planar joints
``O2, O3, O4``, the SM end ``O_eS`` (the wrist centre), the PM base centre, the base vertices
``B_i``, the actuator tips ``C_i = B_i + l_i z`` and the platform vertices ``D_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.pm import pm_forward_codes
from agebot_core.kinematics.sm import sm_end_rotation_xp
from agebot_core.params import DEFAULT_PARAMS, RobotParams


@dataclass(frozen=True)
class LinkPoints:
    """Points of the chain in MCS [m]; each array has shape (..., 3) or (..., 3, 3)."""

    carriage: np.ndarray
    base: np.ndarray
    o2: np.ndarray
    o3: np.ndarray
    o4: np.ndarray
    wrist: np.ndarray
    """``O_eS``: wrist and platform centre."""
    pm_base: np.ndarray
    """Centre of the PM base triangle, ``O_eS - v z_eS``."""
    b: np.ndarray
    """Base vertices ``B_i``, shape (..., 3, 3) (vertex, xyz)."""
    c: np.ndarray
    """Actuator tips ``C_i``, shape (..., 3, 3)."""
    d: np.ndarray
    """Platform vertices ``D_i``, shape (..., 3, 3)."""
    wrist_rotation: np.ndarray
    """Rotation of the PM base frame in MCS (= SM end frame), shape (..., 3, 3)."""
    platform_rotation: np.ndarray
    """Rotation of the platform in MCS, shape (..., 3, 3)."""


def link_points(theta: np.ndarray, p: RobotParams = DEFAULT_PARAMS,
                wrist: np.ndarray | None = None) -> LinkPoints:
    """Chain points for joints ``theta`` [m, rad], shape (..., 7).

    Args:
        theta: joints.
        p: robot parameters.
        wrist: ``[alpha, beta, gamma]`` [rad] if known (skips the PM forward Newton).
    """
    th = np.asarray(theta, dtype=float)
    d1, t1, t2, t3 = th[..., 0], th[..., 1], th[..., 2], th[..., 3]
    t12 = t1 + t2
    phi = t12 + t3
    zero = np.zeros_like(d1)

    def planar(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.stack([x, y, d1], axis=-1)

    carriage = planar(zero, zero)
    base = planar(zero, zero + p.L1)
    o2 = base + p.L2 * planar(-np.sin(t1), np.cos(t1)) * [1, 1, 0]
    o3 = o2 + p.L3 * planar(-np.sin(t12), np.cos(t12)) * [1, 1, 0]
    o4 = o3 + p.L4 * planar(-np.sin(phi), np.cos(phi)) * [1, 1, 0]
    centre = o4 + p.L5 * planar(-np.cos(phi), -np.sin(phi)) * [1, 1, 0]
    r_es = np.stack(sm_end_rotation_xp(phi, ARRAY), axis=-1).reshape((*phi.shape, 3, 3))
    if wrist is None:
        wrist = pm_forward_codes(th[..., 4:], p).x_p
    r_w = Rotation.from_euler("XYZ", np.reshape(wrist, (-1, 3))).as_matrix().reshape(
        (*phi.shape, 3, 3))
    z_es = r_es[..., :, 2]
    pm_base = centre - p.v * z_es
    base_xy, plat_xy = p.pm_vertices
    b_local = np.array([[bx, by, 0.0] for bx, by in base_xy])
    d_local = np.array([[dx, dy, 0.0] for dx, dy in plat_xy])
    b = pm_base[..., None, :] + np.einsum("...ij,kj->...ki", r_es, b_local)
    c = b + th[..., 4:, None] * z_es[..., None, :]
    r_platform = r_es @ r_w
    d = centre[..., None, :] + np.einsum("...ij,kj->...ki", r_platform, d_local)
    return LinkPoints(carriage, base, o2, o3, o4, centre, pm_base, b, c, d, r_es, r_platform)
