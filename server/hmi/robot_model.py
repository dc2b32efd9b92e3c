"""Poses of the robot's visible parts, for drawing (SI: m, rad; frames in MCS).

The SM moves in the vertical plane ``z = d1`` across the belt. Its link joints come from the
partial sums of eq. (5); the parallel wrist (PM) is mounted on the SM end frame ``eS`` so that
its platform centre is the wrist centre ``O_eS`` (docs/architecture.md). Nothing here talks to
the cell: it turns a joint vector (and, when known, the measured X) into transforms.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.kinematics import forward_kinematics, sm_forward, tcp_pose
from agebot_core.params import RobotParams


@dataclass(frozen=True)
class RobotPose:
    """Where every drawn part of the robot is, in MCS [m]."""

    carriage: np.ndarray
    """Carriage reference point on the belt ``(0, 0, d1)``, shape (3,)."""
    joints: np.ndarray
    """Arm base ``O_1``, ``O_2``, ``O_3``, ``O_4`` and ``O_eS``, shape (5, 3)."""
    link_angles: np.ndarray
    """Angle ``a`` of each planar link about MCS z; a link runs along ``(-sin a, cos a, 0)``,
    shape (4,) [rad]: ``th1``, ``th1 + th2``, ``phi`` and ``phi + pi/2`` (the L5 offset)."""
    pm_base: np.ndarray
    """PM base frame (rotation of ``T_eS``, origin ``O_eS - v z_eS``), shape (4, 4)."""
    base_vertices: np.ndarray
    """``B_i`` in MCS, shape (3, 3)."""
    actuator_tips: np.ndarray
    """``C_i = B_i + l_i z_eS`` in MCS, shape (3, 3)."""
    platform: np.ndarray
    """Platform frame at the wrist centre, shape (4, 4)."""
    platform_vertices: np.ndarray
    """``D_i`` in MCS, shape (3, 3)."""
    tcp: np.ndarray
    """TCP pose, shape (4, 4)."""
    x: np.ndarray
    """Generalized coordinates X used for the wrist [m, rad], shape (7,)."""


def along_belt(pose: RobotPose, dz: float) -> RobotPose:
    """``pose`` with the whole robot moved by ``dz`` [m] along the belt (MCS z): the pose of
    the same joints with ``d1`` larger by ``dz``, without their kinematics."""
    shift = np.array([0.0, 0.0, dz])

    def moved(frame: np.ndarray) -> np.ndarray:
        out = frame.copy()
        out[:3, 3] += shift
        return out

    x = pose.x.copy()
    x[2] += dz
    return RobotPose(carriage=pose.carriage + shift, joints=pose.joints + shift,
                     link_angles=pose.link_angles, pm_base=moved(pose.pm_base),
                     base_vertices=pose.base_vertices + shift,
                     actuator_tips=pose.actuator_tips + shift, platform=moved(pose.platform),
                     platform_vertices=pose.platform_vertices + shift, tcp=moved(pose.tcp), x=x)


def link_rotation(angle: float) -> np.ndarray:
    """``Rz(angle)``: maps a link drawn along local +y onto ``(-sin a, cos a, 0)``."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def robot_pose(theta: np.ndarray | list[float], p: RobotParams,
               x: np.ndarray | list[float] | None = None) -> RobotPose:
    """Poses of all drawn parts for the joint vector ``theta``.

    Args:
        theta: joints ``[d1, th1, th2, th3, l1, l2, l3]`` [m, rad], shape (7,).
        p: robot parameters.
        x: X [m, rad] if already known (the state publication carries the measured X); else
            the wrist angles come from the PM forward kinematics of ``theta``.

    Returns:
        The :class:`RobotPose`.

    Raises:
        agebot_core.errors.KinematicsError: when ``x`` is None and the wrist cannot close.
    """
    th = np.asarray(theta, dtype=float).reshape(7)
    d1, t1, t2, t3 = (float(v) for v in th[:4])
    xs, t_es = sm_forward(th[:4], p)
    phi = t1 + t2 + t3
    base = np.array([0.0, p.L1, d1])

    def step(length: float, angle: float) -> np.ndarray:
        return np.array([-length * math.sin(angle), length * math.cos(angle), 0.0])

    o2 = base + step(p.L2, t1)
    o3 = o2 + step(p.L3, t1 + t2)
    o4 = o3 + step(p.L4, phi)
    oes = o4 + np.array([-p.L5 * math.cos(phi), -p.L5 * math.sin(phi), 0.0])
    assert np.allclose(oes, xs[:3], atol=1e-9), "link chain disagrees with eq. (5)"
    x_full = (forward_kinematics(th, p) if x is None else np.asarray(x, dtype=float).reshape(7))

    r_es = t_es[:3, :3]
    z_es = r_es[:, 2]
    pm_base = np.eye(4)
    pm_base[:3, :3] = r_es
    pm_base[:3, 3] = oes - p.v * z_es
    b_local, d_local = (np.array(v) for v in p.pm_vertices)
    b_world = pm_base[:3, 3] + np.column_stack([b_local, np.zeros(3)]) @ r_es.T
    tips = b_world + th[4:7, None] * z_es
    r_wrist = Rotation.from_euler("XYZ", x_full[4:7]).as_matrix()
    platform = np.eye(4)
    platform[:3, :3] = r_es @ r_wrist
    platform[:3, 3] = oes
    d_world = oes + np.column_stack([d_local, np.zeros(3)]) @ platform[:3, :3].T
    x_draw = np.concatenate([oes, [phi], x_full[4:7]])
    return RobotPose(
        carriage=np.array([0.0, 0.0, d1]),
        joints=np.stack([base, o2, o3, o4, oes]),
        link_angles=np.array([t1, t1 + t2, phi, phi + math.pi / 2.0]),
        pm_base=pm_base,
        base_vertices=b_world,
        actuator_tips=tips,
        platform=platform,
        platform_vertices=d_world,
        tcp=tcp_pose(x_draw, p),
        x=x_draw,
    )


def wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)``, ``w >= 0``, of a rotation matrix (viser's convention).

    Closed form (the largest of the four squared components first, for accuracy): the scene
    converts ten rotations per state publication, and scipy's ``Rotation`` costs some 100 us
    each against a few us here.
    """
    r = np.asarray(rotation, dtype=float)[:3, :3]
    m00, m01, m02 = float(r[0, 0]), float(r[0, 1]), float(r[0, 2])
    m10, m11, m12 = float(r[1, 0]), float(r[1, 1]), float(r[1, 2])
    m20, m21, m22 = float(r[2, 0]), float(r[2, 1]), float(r[2, 2])
    trace = m00 + m11 + m22
    if trace > max(m00, m11, m22):
        s = 2.0 * math.sqrt(max(1.0 + trace, 0.0))
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    out = np.array(q)
    out /= np.linalg.norm(out)
    return -out if out[0] < 0.0 else out


def rotation_from_wxyz(q: np.ndarray | tuple[float, float, float, float]) -> np.ndarray:
    """Rotation matrix of a unit quaternion ``(w, x, y, z)``."""
    w, x, y, z = (float(v) for v in q)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def segment_pose(start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Pose of a rod drawn along local +z from ``start`` to ``end``.

    Returns:
        ``(position, wxyz, length)``: the rod's origin (``start``), the rotation taking +z onto
        the rod direction, and its length [m].
    """
    d = np.asarray(end, dtype=float) - np.asarray(start, dtype=float)
    length = float(np.linalg.norm(d))
    if length < 1e-12:
        return np.asarray(start, dtype=float), np.array([1.0, 0.0, 0.0, 0.0]), 0.0
    u = d / length
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, u)
    s = float(np.linalg.norm(axis))
    c = float(np.dot(z, u))
    if s < 1e-12:
        q = np.array([1.0, 0.0, 0.0, 0.0]) if c > 0 else np.array([0.0, 1.0, 0.0, 0.0])
    else:
        angle = math.atan2(s, c)
        axis = axis / s
        q = np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])
    return np.asarray(start, dtype=float), q, length
