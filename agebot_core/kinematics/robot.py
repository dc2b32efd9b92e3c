"""Whole-robot kinematics: Theta (ACS) <-> X (MCS), the TCP pose, joint limits.

``theta = [d1, th1, th2, th3, l1, l2, l3]`` [m, rad, rad, rad, m, m, m] and
``X = [x, y, z, phi, alpha, beta, gamma]`` [m, rad]: ``X[0:3]`` is the wrist centre ``O_eS``,
``phi = th1 + th2 + th3`` and ``alpha, beta, gamma`` the wrist's XYZ Euler angles in the SM end
frame. Every function takes a single pose, shape (7,), or a batch, shape (..., 7).

Redundancy rule for 6-D TCP targets (:func:`x_from_tcp_pose`): ``phi`` is given by the caller
(the SM's end-link angle, e.g. kept from the current pose or from the taught point); the wrist
takes the rest of the orientation.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.errors import KinematicsError, KinStatus
from agebot_core.kinematics._xp import ARRAY, SCALAR
from agebot_core.kinematics.pm import (
    _pm_forward_scalar,
    explain_pm,
    pm_forward_codes,
    pm_inverse_xp,
    pm_status_xp,
)
from agebot_core.kinematics.sm import sm_end_rotation_xp, sm_forward_xp, sm_inverse_xp
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS, RobotParams
from agebot_core.units import format_joint, joint_unit, joints_to_display, x_to_display

_LIMIT_EPS = 1e-12


def _validated(values: np.ndarray | list[float] | tuple[float, ...], field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 7:
        raise KinematicsError(f"{field} has shape {arr.shape}, expected (..., 7)",
                              KinStatus.INVALID)
    if not np.isfinite(arr).all():
        bad = [int(i) for i in np.argwhere(~np.isfinite(arr))[0]]
        raise KinematicsError(f"{field}{bad} = {arr[tuple(bad)]} is not a finite number",
                              KinStatus.INVALID)
    return arr


def _all_finite(values: list[float]) -> bool:
    """True when no value is NaN or infinite (one sum on the usual, finite, path)."""
    return math.isfinite(sum(values)) or all(math.isfinite(v) for v in values)


def elbow_of(theta: np.ndarray | list[float]) -> int:
    """Elbow branch of a joint vector: +1 when ``sin(th2) >= 0``, else -1."""
    return 1 if math.sin(float(np.asarray(theta, dtype=float).reshape(-1, 7)[0, 2])) >= 0 else -1


_UNREACHABLE_SM = int(KinStatus.UNREACHABLE_SM)
_UNREACHABLE_PM = int(KinStatus.UNREACHABLE_PM)
_SINGULAR_PM = int(KinStatus.SINGULAR_PM)
_JOINT_LIMIT = int(KinStatus.JOINT_LIMIT)
_IK_CONSTANTS: dict[int, tuple[Any, ...]] = {}


def _ik_constants(p: RobotParams) -> tuple[Any, ...]:
    """Per-parameter constants of :func:`_ik_scalar`, computed once per ``RobotParams``."""
    c = _IK_CONSTANTS.get(id(p))
    if c is None or c[0] is not p:  # the entry keeps p alive, so an id is never reused
        if len(_IK_CONSTANTS) >= 64:
            _IK_CONSTANTS.clear()
        lim = tuple(v for lo, hi in p.position_limits
                    for v in (lo - _LIMIT_EPS, hi + _LIMIT_EPS))
        c = (p, p.L1, p.L2 * p.L2, p.L3 * p.L3, p.L2, p.L3, p.L4, p.L5, 2.0 * p.L2 * p.L3,
             p.l * p.l, p.v, p.singular_margin * p.l, *p.pm_links, lim)
        _IK_CONSTANTS[id(p)] = c
    return c


def _ik_scalar(x: list[float], p: RobotParams, elbow: int) -> tuple[list[float], int]:
    """Single-pose IK on Python floats: ``(theta, status)``; ``x`` must be finite.

    The formulas of :func:`sm_inverse_xp`, :func:`pm_inverse_xp` and :func:`pm_status_xp`,
    inlined with the same operations in the same order (so the results are identical, a test
    checks it): the 2 kHz loop and the PTP planner call this every time.
    """
    (_, l1, l22, l33, l2, l3, l4, l5, den, ll, v, thr, (b1x, b1y, d1x, d1y),
     (b2x, b2y, d2x, d2y), (b3x, b3y, d3x, d3y), lim) = _ik_constants(p)
    px, py, pz, phi, a, b, g = x
    sin, cos, atan2, sqrt = math.sin, math.cos, math.atan2, math.sqrt
    sphi, cphi = sin(phi), cos(phi)
    wx = l5 * sphi + py - l1 - l4 * cphi
    wy = -l5 * cphi - px - l4 * sphi
    c2 = (wx * wx + wy * wy - l22 - l33) / den
    if c2 > 1.0 or c2 < -1.0:
        return [0.0] * 7, _UNREACHABLE_SM
    r = 1.0 - c2 * c2
    s2 = elbow * sqrt(r if r > 0.0 else 0.0)
    t2 = atan2(s2, c2)
    k1 = l2 + l3 * c2
    k2 = l3 * s2
    t1 = atan2(-k2 * wx + k1 * wy, k1 * wx + k2 * wy)
    u = phi - t1 - t2
    t3 = atan2(sin(u), cos(u))
    sa, ca, sb, cb, sg, cg = sin(a), cos(a), sin(b), cos(b), sin(g), cos(g)
    r0, r1 = cb * cg, -cb * sg
    r3, r4 = ca * sg + sa * sb * cg, ca * cg - sa * sb * sg
    r6, r7 = sa * sg - ca * sb * cg, sa * cg + ca * sb * sg
    bdx = r0 * d1x + r1 * d1y - b1x
    bdy = r3 * d1x + r4 * d1y - b1y
    e1 = ll - bdx * bdx - bdy * bdy
    bdx = r0 * d2x + r1 * d2y - b2x
    bdy = r3 * d2x + r4 * d2y - b2y
    e2 = ll - bdx * bdx - bdy * bdy
    bdx = r0 * d3x + r1 * d3y - b3x
    bdy = r3 * d3x + r4 * d3y - b3y
    e3 = ll - bdx * bdx - bdy * bdy
    if e1 < 0.0 or e2 < 0.0 or e3 < 0.0:
        return [0.0] * 7, _UNREACHABLE_PM
    h1, h2, h3 = sqrt(e1), sqrt(e2), sqrt(e3)
    if h1 < thr or h2 < thr or h3 < thr:
        return [0.0] * 7, _SINGULAR_PM
    theta = [pz, t1, t2, t3, v + (r6 * d1x + r7 * d1y) - h1, v + (r6 * d2x + r7 * d2y) - h2,
             v + (r6 * d3x + r7 * d3y) - h3]
    q0, q1, q2, q3, q4, q5, q6 = theta
    if (q0 < lim[0] or q0 > lim[1] or q1 < lim[2] or q1 > lim[3] or q2 < lim[4]
            or q2 > lim[5] or q3 < lim[6] or q3 > lim[7] or q4 < lim[8] or q4 > lim[9]
            or q5 < lim[10] or q5 > lim[11] or q6 < lim[12] or q6 > lim[13]):
        return theta, _JOINT_LIMIT
    return theta, 0


def _ik_array(x: np.ndarray, p: RobotParams, elbow: int) -> tuple[np.ndarray, np.ndarray]:
    d1, t1, t2, t3, c2 = sm_inverse_xp(x[..., 0], x[..., 1], x[..., 2], x[..., 3], p, elbow, ARRAY)
    lengths, margins, discs, _ = pm_inverse_xp(x[..., 4], x[..., 5], x[..., 6], p, ARRAY)
    theta = np.stack([d1, t1, t2, t3, *lengths], axis=-1)
    out_of_range = np.any((theta < p.min_position - _LIMIT_EPS)
                          | (theta > p.max_position + _LIMIT_EPS), axis=-1)
    status = np.where(out_of_range, int(KinStatus.JOINT_LIMIT), 0)
    pm_status = pm_status_xp(margins, discs, p, ARRAY)
    status = np.where(pm_status != 0, pm_status, status)
    status = np.where(np.abs(c2) > 1.0, int(KinStatus.UNREACHABLE_SM), status)
    failed = (status != 0) & (status != KinStatus.JOINT_LIMIT)
    theta = np.where(failed[..., None], 0.0, theta)
    return theta, status


def inverse_kinematics_codes(x: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
                             elbow: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Inverse kinematics that never raises, for the control loop and batch checks.

    Args:
        x: X [m, rad], shape (7,) or (..., 7).
        p: robot parameters.
        elbow: ``+1`` (``sin th2 >= 0``) or ``-1``.

    Returns:
        ``(theta, status)``: theta [m, rad] of the same shape (zeros where the pose failed;
        the out-of-range values where only a joint limit is violated) and the KinStatus per
        pose, shape ``x.shape[:-1]`` (0 = OK). NaN or infinite inputs give ``INVALID``.
    """
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 7:
        raise KinematicsError(f"X has shape {arr.shape}, expected (..., 7)", KinStatus.INVALID)
    if arr.ndim == 1:
        vals = arr.tolist()
        if not _all_finite(vals):
            return np.zeros(7), np.array(int(KinStatus.INVALID))
        theta_list, code = _ik_scalar(vals, p, elbow)
        return np.array(theta_list), np.array(code)
    finite = np.all(np.isfinite(arr), axis=-1)
    theta, status = _ik_array(np.where(finite[..., None], arr, 0.0), p, elbow)
    status = np.where(finite, status, int(KinStatus.INVALID))
    return np.where(finite[..., None], theta, 0.0), status


def limit_message(theta: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS) -> str | None:
    """``th2 = 171.0 deg is outside -150..150 deg`` for the first joint out of range, else None."""
    values = np.asarray(theta, dtype=float).reshape(7)
    for i, (lo, hi) in enumerate(p.position_limits):
        v = float(values[i])
        if v < lo - _LIMIT_EPS or v > hi + _LIMIT_EPS:
            scale = float(joints_to_display(np.eye(7)[i])[i])
            return (f"{format_joint(i, v)} is outside {lo * scale:.4g}..{hi * scale:.4g} "
                    f"{joint_unit(i)}")
    return None


def check_joint_limits(theta: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS) -> None:
    """Raise ``KinematicsError(JOINT_LIMIT)`` naming the first joint out of range.

    Args:
        theta: joints [m, rad], shape (7,) or (..., 7).
    """
    arr = _validated(theta, "theta")
    flat = arr.reshape(-1, 7)
    bad = np.any((flat < p.min_position - _LIMIT_EPS) | (flat > p.max_position + _LIMIT_EPS),
                 axis=-1)
    if np.any(bad):
        k = int(np.argmax(bad))
        where = f"pose {k}: " if arr.ndim > 1 else ""
        raise KinematicsError(where + str(limit_message(flat[k], p)), KinStatus.JOINT_LIMIT)


def explain_ik(x: np.ndarray | list[float], p: RobotParams, elbow: int, status: int) -> str:
    """Readable reason for an IK ``status`` of the single pose ``x`` [m, rad]."""
    vals = np.asarray(x, dtype=float).reshape(7)
    shown = ", ".join(f"{v:.4g}" for v in x_to_display(vals))
    if status == KinStatus.INVALID:
        return f"X = [{shown}] (mm, deg) contains NaN or infinity"
    if status == KinStatus.UNREACHABLE_SM:
        *_, c2 = sm_inverse_xp(float(vals[0]), float(vals[1]), float(vals[2]), float(vals[3]),
                               p, elbow, SCALAR)
        return (f"X = [{shown}] (mm, deg) is unreachable: the wrist centre is out of the arm's "
                f"reach (cos th2 = {c2:.4g}, outside -1..1)")
    if status in (KinStatus.UNREACHABLE_PM, KinStatus.SINGULAR_PM):
        return f"X = [{shown}] (mm, deg): " + explain_pm(tuple(vals[4:].tolist()), p, status)
    theta, _ = _ik_scalar(vals.tolist(), p, elbow)
    return f"X = [{shown}] (mm, deg) needs {limit_message(theta, p)}"


def inverse_kinematics(x: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
                       elbow: int = 1, check_limits: bool = True) -> np.ndarray:
    """Inverse kinematics of the whole robot, eq. (6)-(11) and (13)-(16).

    Args:
        x: X = ``[x, y, z, phi, alpha, beta, gamma]`` [m, rad], shape (7,) or (..., 7).
        p: robot parameters.
        elbow: ``+1`` (``sin th2 >= 0``) or ``-1``; the branch is never switched.
        check_limits: refuse joints outside their position ranges.

    Returns:
        theta [m, rad], same shape as ``x``.

    Raises:
        KinematicsError: on NaN/shape (``INVALID``), a pose out of reach (``UNREACHABLE_SM`` or
            ``UNREACHABLE_PM``, the message says "unreachable"), a near-singular wrist
            (``SINGULAR_PM``) or a joint limit (``JOINT_LIMIT``); the message names the value.
    """
    if elbow not in (1, -1):
        raise KinematicsError(f"elbow = {elbow!r} must be +1 or -1", KinStatus.INVALID)
    arr = _validated(x, "X")
    if arr.ndim == 1:
        vals = arr.tolist()
        theta_list, code = _ik_scalar(vals, p, elbow)
        if code and (check_limits or code != KinStatus.JOINT_LIMIT):
            raise KinematicsError(explain_ik(arr, p, elbow, code), KinStatus(code))
        return np.array(theta_list)
    theta, status = _ik_array(arr, p, elbow)
    if not check_limits:
        status = np.where(status == KinStatus.JOINT_LIMIT, 0, status)
    if np.any(status):
        flat = status.reshape(-1)
        k = int(np.argmax(flat != 0))
        code = int(flat[k])
        raise KinematicsError(f"pose {k}: " + explain_ik(arr.reshape(-1, 7)[k], p, elbow, code),
                              KinStatus(code))
    return theta


def forward_kinematics(theta: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS,
                       x0: np.ndarray | list[float] | None = None) -> np.ndarray:
    """Forward kinematics of the whole robot: eq. (5) and the PM Newton of eq. (18)-(19).

    Args:
        theta: joints [m, rad], shape (7,) or (..., 7).
        p: robot parameters.
        x0: start of the wrist Newton iteration ``[alpha, beta, gamma]`` [rad]; home if None.

    Returns:
        X [m, rad], same shape as ``theta``.

    Raises:
        KinematicsError: on NaN/shape or when the wrist lengths have no assembled pose.
    """
    arr = _validated(theta, "theta")
    if arr.ndim == 1:
        t = arr.tolist()
        x, y, z, phi = sm_forward_xp(t[0], t[1], t[2], t[3], p, SCALAR)
        start = (0.0, 0.0, 0.0) if x0 is None else tuple(float(v) for v in np.ravel(x0)[:3])
        wrist, it, res, status = _pm_forward_scalar((t[4], t[5], t[6]), p, start, 1e-12, 30)  # type: ignore[arg-type]
        if status:
            raise KinematicsError(
                f"lengths = ({t[4] * 1e3:.4f}, {t[5] * 1e3:.4f}, {t[6] * 1e3:.4f}) mm have no "
                f"assembled wrist pose ({KinStatus(status).name} after {it} Newton steps, "
                f"residual {res * 1e3:.3g} mm)", KinStatus(status))
        return np.array([x, y, z, phi, *wrist])
    x, y, z, phi = sm_forward_xp(arr[..., 0], arr[..., 1], arr[..., 2], arr[..., 3], p, ARRAY)
    result = pm_forward_codes(arr[..., 4:], p, x0)
    if np.any(result.status):
        k = int(np.argmax(result.status.reshape(-1) != 0))
        code = KinStatus(int(result.status.reshape(-1)[k]))
        lens = arr.reshape(-1, 7)[k, 4:] * 1e3
        raise KinematicsError(
            f"pose {k}: lengths = ({', '.join(f'{v:.4f}' for v in lens)}) mm have no assembled "
            f"wrist pose ({code.name})", code)
    return np.concatenate([np.stack([x, y, z, phi], axis=-1), result.x_p], axis=-1)


def _tool(p: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    return _tool_frame(tuple(p.tool))


@functools.lru_cache(maxsize=64)
def _tool_frame(tool: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Offset [m] and rotation matrix of the tool frame (read-only arrays, made once per tool:
    scipy's ``from_euler`` alone takes 40 us, and the state snapshot needs it at 50 Hz)."""
    offset = np.array(tool[:3])
    rotation = Rotation.from_euler("XYZ", tool[3:]).as_matrix()
    offset.flags.writeable = False
    rotation.flags.writeable = False
    return offset, rotation


def tcp_pose(x: np.ndarray | list[float], p: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """TCP pose in MCS, shape (..., 4, 4) [m].

    ``R = R_eS(phi) Rx(alpha) Ry(beta) Rz(gamma) R_tool``, origin
    ``O_eS + R_eS(phi) R_wrist t_tool``.
    """
    arr = _validated(x, "X")
    r_es = np.stack(sm_end_rotation_xp(arr[..., 3], ARRAY), axis=-1).reshape(
        (*arr.shape[:-1], 3, 3))
    r_w = Rotation.from_euler("XYZ", arr.reshape(-1, 7)[:, 4:]).as_matrix().reshape(
        (*arr.shape[:-1], 3, 3))
    t_tool, r_tool = _tool(p)
    r_platform = r_es @ r_w
    out = np.zeros((*arr.shape[:-1], 4, 4))
    out[..., :3, :3] = r_platform @ r_tool
    out[..., :3, 3] = arr[..., :3] + r_platform @ t_tool
    out[..., 3, 3] = 1.0
    return out


def x_from_tcp_pose(pose: np.ndarray, phi: np.ndarray | float,
                    p: RobotParams = DEFAULT_PARAMS) -> np.ndarray:
    """X for a 6-D TCP target with the redundant ``phi`` given (inverse of :func:`tcp_pose`).

    Args:
        pose: TCP pose in MCS, shape (..., 4, 4) [m].
        phi: SM end-link angle [rad], broadcastable to ``pose.shape[:-2]``.
        p: robot parameters (its ``tool``).

    Returns:
        X [m, rad], shape (..., 7).
    """
    t = np.asarray(pose, dtype=float)
    if t.shape[-2:] != (4, 4) or not np.all(np.isfinite(t)):
        raise KinematicsError(f"pose has shape {t.shape} or non-finite entries, expected finite "
                              "(..., 4, 4)", KinStatus.INVALID)
    phi_arr = np.broadcast_to(np.asarray(phi, dtype=float), t.shape[:-2])
    t_tool, r_tool = _tool(p)
    r_platform = t[..., :3, :3] @ r_tool.T
    centre = t[..., :3, 3] - r_platform @ t_tool
    r_es = np.stack(sm_end_rotation_xp(phi_arr, ARRAY), axis=-1).reshape((*t.shape[:-2], 3, 3))
    r_w = np.swapaxes(r_es, -1, -2) @ r_platform
    euler = Rotation.from_matrix(r_w.reshape(-1, 3, 3)).as_euler("XYZ").reshape(
        (*t.shape[:-2], 3))
    return np.concatenate([centre, phi_arr[..., None], euler], axis=-1)


__all__ = [
    "AXIS_NAMES",
    "check_joint_limits",
    "elbow_of",
    "explain_ik",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_codes",
    "limit_message",
    "tcp_pose",
    "x_from_tcp_pose",
]
