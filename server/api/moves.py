"""From a ``move`` (or stepped ``jog``) request to a motion program for the interpolator.

Units at this boundary: mm and degrees in, SI out. ``speed`` is a fraction 0..1 of the axis
maxima for ``ptp`` and mm/s for CP moves (``lin``, ``circ``, ``nurbs``). A target is 7
values in ``frame`` (ACS joints, or X in MCS or in the PCS ``pcs``) or the name of a taught
point. The segment checks its own fields; the interpolator resolves the targets (PCS -> MCS ->
IK, reach, limits) when the program is loaded, before anything moves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from agebot_core.frames import Frame, x_from_mcs
from agebot_core.kinematics import forward_kinematics
from agebot_core.params import AXIS_NAMES, X_NAMES, RobotParams
from agebot_core.planning.program import Circ, Lin, MotionProgram, Nurbs, Ptp
from agebot_core.units import joints_from_display, x_from_display
from server.api.validate import ApiError, frame_and_names, number, show, text, vector

MOVE_TYPES = ("ptp", "lin", "circ", "nurbs")
PcsResolver = Callable[[str | None], Frame | None]
PointResolver = Callable[[str], dict[str, Any]]


def resolve_target(payload: dict[str, Any], field: str, resolve_pcs: PcsResolver,
                   resolve_point: PointResolver
                   ) -> tuple[str, Frame | None, np.ndarray, int | None]:
    """``(frame, pcs, values, elbow)`` of a target: 7 values (SI) in ``frame``, or a point."""
    target = payload.get(field)
    if isinstance(target, str):
        point = resolve_point(target)
        frame = str(point["frame"])
        pcs = resolve_pcs(point.get("pcs"))
        return frame, pcs, _to_si(frame, list(point["values"])), int(point.get("elbow", 1))
    frame, pcs_name = frame_and_names(payload, "ACS")
    names = AXIS_NAMES if frame == "ACS" else X_NAMES
    return frame, resolve_pcs(pcs_name), _to_si(frame, vector(payload, field, 7, names)), None


def _to_si(frame: str, values: list[float]) -> np.ndarray:
    return joints_from_display(values) if frame == "ACS" else x_from_display(values)


def jog_step_request(payload: dict[str, Any], frame: str, index: int, pcs: str | None,
                     p: RobotParams) -> dict[str, Any]:
    """An incremental jog as a move request relative to the current position."""
    step = number(payload, "step", low=-1000.0, high=1000.0, unit="mm or deg")
    return {"type": "ptp" if frame == "ACS" else "lin",
            "relative": {"frame": frame, "index": index, "step": step, "pcs": pcs},
            "speed": 0.1 if frame == "ACS" else 50.0, "wait": payload.get("wait", False)}


def build_program(payload: dict[str, Any], p: RobotParams, current: np.ndarray, elbow: int,
                  resolve_pcs: PcsResolver, resolve_point: PointResolver
                  ) -> tuple[MotionProgram, str]:
    """Check a ``move`` request and build its one-segment program.

    Returns:
        ``(program, label)``.

    Raises:
        ApiError or an AgebotError subclass naming the field and the value.
    """
    move_type = text(payload, "type", choices=MOVE_TYPES)
    relative = payload.get("relative")
    if relative is not None:
        frame, pcs, values = _relative_target(relative, p, current, resolve_pcs)
        target_elbow: int | None = None
    elif move_type == "nurbs":
        frame, pcs_name = frame_and_names(payload, "MCS")
        pcs, values, target_elbow = resolve_pcs(pcs_name), np.zeros(7), None
    else:
        frame, pcs, values, target_elbow = resolve_target(payload, "target", resolve_pcs,
                                                          resolve_point)
    if move_type == "ptp":
        speed = number(payload, "speed", default=0.5, low=0.0, high=1.0,
                       unit="of the axis maxima", exclusive_low=True)
        seg: Any = Ptp(tuple(values), frame=frame, pcs=pcs, speed=speed,
                       elbow=None if frame == "ACS" else target_elbow)
        return MotionProgram((seg,)), f"ptp {frame}"
    if target_elbow is not None and target_elbow != elbow:
        raise ApiError(f"target elbow = {target_elbow:+d} differs from the current elbow "
                       f"{elbow:+d}: only a ptp move may change the elbow branch")
    speed = number(payload, "speed", default=100.0, low=0.0, high=p.tcp_max_velocity * 1e3,
                   unit="mm/s", exclusive_low=True) / 1e3
    blend = number(payload, "blend", default=0.0, low=0.0, high=500.0, unit="mm") / 1e3
    if frame == "ACS" and move_type != "nurbs":
        values = forward_kinematics(values, p)
        frame, pcs = "MCS", None
    if move_type == "lin":
        seg = Lin(tuple(values), frame=frame, pcs=pcs, speed=speed, blend=blend)
    elif move_type == "circ":
        via = np.array(vector(payload, "via", 3, ("x", "y", "z"))) / 1e3
        seg = Circ(target=tuple(values), via=tuple(via), frame=frame, pcs=pcs, speed=speed,
                   blend=blend)
    else:
        pts = payload.get("control_points")
        if not isinstance(pts, list) or len(pts) < 2:
            raise ApiError(f"control_points = {show(pts)} must be a list of at least 2 [x, y, z] "
                           "points in mm")
        cps: tuple[tuple[float, float, float], ...] = tuple(
            _point3(vector({f"control_points[{i}]": c}, f"control_points[{i}]", 3))
            for i, c in enumerate(pts))
        weights, knots = _numbers(payload, "weights"), _numbers(payload, "knots")
        seg = Nurbs(cps, weights=weights, knots=knots,
                    degree=int(number(payload, "degree", default=3, low=1, high=7)),
                    frame=frame, pcs=pcs, speed=speed, blend=blend)
    return MotionProgram((seg,)), move_type


def _numbers(payload: dict[str, Any], field: str) -> tuple[float, ...] | None:
    """An optional list of finite numbers of any length (NURBS ``weights``, ``knots``)."""
    value = payload.get(field)
    if value is None:
        return None
    if not isinstance(value, list):
        raise ApiError(f"{field} = {show(value)} must be a list of numbers")
    return tuple(vector(payload, field, len(value)))


def _point3(values: list[float]) -> tuple[float, float, float]:
    """mm -> m."""
    return (values[0] / 1e3, values[1] / 1e3, values[2] / 1e3)


def _relative_target(relative: dict[str, Any], p: RobotParams, current: np.ndarray,
                     resolve_pcs: PcsResolver) -> tuple[str, Frame | None, np.ndarray]:
    frame, index, step = relative["frame"], relative["index"], relative["step"]
    if frame == "ACS":
        target = current.copy()
        target[index] += float(joints_from_display(np.eye(7)[index] * step)[index])
        return "ACS", None, target
    pcs = resolve_pcs(relative.get("pcs"))
    x = forward_kinematics(current, p)
    if pcs is not None:
        x = x_from_mcs(x, pcs)
    x[index] += float(x_from_display(np.eye(7)[index] * step)[index])
    return ("PCS" if pcs is not None else "MCS"), pcs, x
