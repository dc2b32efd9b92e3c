"""Point-to-point (PTP), jog and brake moves in ACS with ruckig.

All seven axes move on one time-optimal, jerk-limited ruckig trajectory, synchronized in time
(all arrive together) or in phase. The start may be any state (non-zero velocity and
acceleration, so a new PTP can replace a running motion); the target may carry a velocity and
an acceleration (a fly-by into a CP segment). ``speed`` scales the move in time: velocity limits
by ``speed``, acceleration by ``speed^2`` and jerk by ``speed^3``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from ruckig import (
    ControlInterface,
    DurationDiscretization,
    InputParameter,
    Result,
    Ruckig,
    Synchronization,
    Trajectory,
)

from agebot_core.errors import PlanningError
from agebot_core.frames import Frame, x_to_mcs
from agebot_core.kinematics import explain_ik, limit_message
from agebot_core.kinematics.robot import _ik_scalar
from agebot_core.params import DEFAULT_PARAMS, RobotParams

_SYNC = {"time": Synchronization.Time, "phase": Synchronization.Phase,
         "none": Synchronization.No}
_OTG = Ruckig(7)
_WORKING, _FINISHED = Result.Working, Result.Finished
_OTG_DT: dict[float, Ruckig] = {}


def _otg(dt: float | None) -> Ruckig:
    if dt is None:
        return _OTG
    otg = _OTG_DT.get(dt)
    if otg is None:
        otg = _OTG_DT[dt] = Ruckig(7, dt)
    return otg


@dataclass(frozen=True, eq=False)
class PtpTrajectory:
    """A planned 7-axis ruckig trajectory; sample it with :meth:`at_time`."""

    trajectory: Trajectory
    duration: float
    """[s]."""
    target_position: np.ndarray
    """Where it ends [m, rad] (for a velocity move: where it comes to its target velocity)."""
    target_velocity: np.ndarray
    """[m/s, rad/s] at the end."""

    @classmethod
    def _of(cls, trajectory: Trajectory, duration: float, target_position: np.ndarray,
            target_velocity: np.ndarray) -> PtpTrajectory:
        """The same as the constructor without its per-field ``object.__setattr__``."""
        out = object.__new__(cls)
        d = out.__dict__
        d["trajectory"] = trajectory
        d["duration"] = duration
        d["target_position"] = target_position
        d["target_velocity"] = target_velocity
        return out

    def at_time(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(position, velocity, acceleration)`` at ``t`` [s], clamped to [0, duration]."""
        pos, vel, acc = self.trajectory.at_time(min(max(t, 0.0), self.duration))
        return np.array(pos), np.array(vel), np.array(acc)

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and accelerations at ``times`` [s], each (n, 7), clamped
        to [0, duration]: :meth:`at_time` at each, evaluated on arrays (ruckig's own
        piecewise-cubic evaluation, in the same order of operations)."""
        t = np.minimum(np.maximum(np.asarray(times, dtype=float), 0.0), self.duration)
        pieces = self.__dict__.get("_pieces")
        if pieces is None:
            pieces = self.__dict__["_pieces"] = _profile_pieces(self.trajectory)
        if not pieces:  # waypoints or a final acceleration phase: ruckig, time by time
            rows = [self.trajectory.at_time(float(ti)) for ti in t]
            return (np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                    np.array([r[2] for r in rows]))
        ruckig_end = self.trajectory.duration
        pos = np.empty((t.size, len(pieces)))
        vel = np.empty_like(pos)
        acc = np.empty_like(pos)
        for k, (bd, bt0, brake, t_sum, states) in enumerate(pieces):
            td = t - bd
            idx = np.searchsorted(t_sum, td, side="right")
            past = idx >= 7  # (this axis's profile is over: it holds its end state)
            off = np.where(idx > 0, td - t_sum[np.minimum(np.maximum(idx - 1, 0), 6)], td)
            off = np.where(past, td - t_sum[-1], off)
            end = t >= ruckig_end  # (ruckig: from the end state, whatever the phases say)
            off = np.where(end, t - (bd + t_sum[-1]), off)
            idx = np.where(end, 7, np.minimum(idx, 7))
            p0, v0, a0, j = (states[m][idx] for m in range(4))
            if bd > 0.0:  # the brake before the profile
                first = t < bt0
                in_brake = t < bd
                tb = np.where(first, t, t - bt0)
                b = (brake[m][np.where(first, 0, 1)] for m in range(4))
                off = np.where(in_brake, tb, off)
                p0, v0, a0, j = (np.where(in_brake, bm, m_) for bm, m_ in zip(b, (p0, v0, a0, j),
                                                                              strict=True))
            pos[:, k] = p0 + off * (v0 + off * (a0 / 2 + off * j / 6))
            vel[:, k] = v0 + off * (a0 + off * j / 2)
            acc[:, k] = a0 + off * j
        return pos, vel, acc


def _profile_pieces(trajectory: Trajectory) -> list[tuple] | None:
    """Per axis of a one-section ruckig trajectory: its brake's duration and first phase,
    the brake's and the profile's phase start states ``(p, v, a, j)`` (the jerk of the
    state after the profile 0) and the profile's phase end times; [] when it has waypoints
    or a final acceleration phase."""
    sections = trajectory.profiles
    if len(sections) != 1:
        return []
    out = []
    for prof in sections[0]:
        if prof.accel.duration > 0.0:
            return []
        b = prof.brake
        brake = (np.array(b.p), np.array(b.v), np.array(b.a), np.array(b.j))
        states = (np.array(prof.p), np.array(prof.v), np.array(prof.a),
                  np.array([*prof.j, 0.0]))
        out.append((b.duration, b.t[0], brake, np.cumsum(prof.t), states))
    return out


_UNNAMED_RESULTS = {-101: "ErrorTrajectoryDuration: longer than ruckig plans",
                     -104: "ErrorZeroLimits"}
"""ruckig results that its Python binding raises as ValueError instead of returning."""
_F64 = np.dtype(float)
_LIMIT_EPS = 1e-12  # as the kinematics' joint-limit check
_LIMITS: dict[int, tuple] = {}


def _vec(name: str, value: np.ndarray | list[float] | None) -> list[float]:
    """Seven finite floats as a list (zeros when None); Python floats feed ruckig fastest."""
    if value is None:
        return [0.0] * 7
    if type(value) is np.ndarray and value.dtype is _F64 and value.ndim == 1:
        vals = value.tolist()
    else:
        vals = np.asarray(value, dtype=float).reshape(-1).tolist()
    if len(vals) != 7:
        raise PlanningError(f"{name} has {len(vals)} values, expected 7")
    if not math.isfinite(sum(vals)):  # NaN and inf propagate; an overflow is checked below
        for k, v in enumerate(vals):
            if not math.isfinite(v):
                raise PlanningError(f"{name}[{k}] = {v!r} is not a finite number")
    return vals


def _limits(p: RobotParams) -> tuple:
    """``(p, vmax, amax, jmax, pmin, pmax, ranges)`` of ``p`` as lists, made once per params.

    ``ranges`` holds ``(lo - eps, hi + eps)`` per joint for the target check.
    """
    c = _LIMITS.get(id(p))
    if c is None or c[0] is not p:  # the entry keeps p alive, so an id is never reused
        if len(_LIMITS) >= 64:
            _LIMITS.clear()
        c = (p, p.max_velocity.tolist(), p.max_acceleration.tolist(), p.max_jerk.tolist(),
             p.min_position.tolist(), p.max_position.tolist(),
             tuple((lo - _LIMIT_EPS, hi + _LIMIT_EPS) for lo, hi in p.position_limits))
        _LIMITS[id(p)] = c
    return c


def _check_target(target: list[float], p: RobotParams) -> None:
    for v, (lo, hi) in zip(target, _limits(p)[6], strict=True):
        if v < lo or v > hi:
            raise PlanningError(f"target: {limit_message(target, p)}")


def scaled_limits(p: RobotParams, speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis velocity, acceleration and jerk limits scaled in time by ``speed`` (0, 1]."""
    return p.max_velocity * speed, p.max_acceleration * speed**2, p.max_jerk * speed**3


def _check_options(speed: float, synchronization: str) -> None:
    if (isinstance(speed, bool) or not isinstance(speed, int | float) or not math.isfinite(speed)
            or not 0.0 < speed <= 1.0):
        raise PlanningError(f"speed = {speed!r} must be in (0, 1] (a fraction of the axis "
                            "velocity limits)")
    if synchronization not in _SYNC:
        raise PlanningError(f"synchronization = {synchronization!r} must be one of "
                            f"{', '.join(_SYNC)}")


def plan_ptp(current_position: np.ndarray | list[float],
             target_position: np.ndarray | list[float],
             p: RobotParams = DEFAULT_PARAMS,
             current_velocity: np.ndarray | list[float] | None = None,
             current_acceleration: np.ndarray | list[float] | None = None,
             target_velocity: np.ndarray | list[float] | None = None,
             target_acceleration: np.ndarray | list[float] | None = None,
             speed: float = 1.0, synchronization: str = "time",
             max_velocity: np.ndarray | None = None, dt: float | None = None) -> PtpTrajectory:
    """Plan a time-synchronized, jerk-limited PTP in ACS.

    Args:
        current_position: joints [m, rad], (7,).
        target_position: joints [m, rad], (7,); must lie inside the joint limits.
        p: robot parameters (limits).
        current_velocity: [m/s, rad/s]; zero when None. May exceed the (scaled) limit: ruckig
            brings it back within.
        current_acceleration: [m/s^2, rad/s^2]; zero when None.
        target_velocity: at the target [m/s, rad/s]; zero when None.
        target_acceleration: at the target; zero when None.
        speed: time scaling (0, 1] of the axis limits.
        synchronization: ``time``, ``phase`` (falls back to time where phase is impossible) or
            ``none``.
        max_velocity: override of the velocity limits [m/s, rad/s] (e.g. a feed override);
            acceleration and jerk keep the ``speed`` scaling.
        dt: control cycle [s]; when given the duration is a whole number of cycles, so the
            move ends exactly on a cycle.

    Raises:
        PlanningError: bad input, a target outside a joint limit, a zero or negative speed, or
            a trajectory that would leave the joint range on its way.
    """
    _check_options(speed, synchronization)
    start = _vec("current_position", current_position)
    target = _vec("target_position", target_position)
    _check_target(target, p)
    return _plan(start, target, p, current_velocity, current_acceleration, target_velocity,
                 target_acceleration, speed, synchronization, max_velocity, dt)


def _plan(start: list[float], target: list[float], p: RobotParams,
          current_velocity: np.ndarray | list[float] | None,
          current_acceleration: np.ndarray | list[float] | None,
          target_velocity: np.ndarray | list[float] | None,
          target_acceleration: np.ndarray | list[float] | None,
          speed: float, synchronization: str, max_velocity: np.ndarray | None,
          dt: float | None) -> PtpTrajectory:
    """:func:`plan_ptp` once ``start`` and ``target`` are checked (finite, target in range)."""
    _, vmax, amax, jmax, pmin, pmax, _ = _limits(p)
    if speed != 1.0:
        s2, s3 = speed**2, speed**3
        vmax = [v * speed for v in vmax]
        amax = [a * s2 for a in amax]
        jmax = [j * s3 for j in jmax]
    if max_velocity is not None:
        vmax = np.asarray(max_velocity, dtype=float).reshape(-1).tolist()
    inp = InputParameter(7)  # a fresh one: its defaults are zero states and time sync
    inp.current_position = start
    if current_velocity is not None:
        inp.current_velocity = _vec("current_velocity", current_velocity)
    if current_acceleration is not None:
        inp.current_acceleration = _vec("current_acceleration", current_acceleration)
    inp.target_position = target
    tv = _vec("target_velocity", target_velocity)
    if target_velocity is not None:
        inp.target_velocity = tv
    if target_acceleration is not None:
        inp.target_acceleration = _vec("target_acceleration", target_acceleration)
    inp.max_velocity = vmax
    inp.max_acceleration = amax
    inp.max_jerk = jmax
    inp.min_position = pmin
    inp.max_position = pmax
    if synchronization != "time":
        inp.synchronization = _SYNC[synchronization]
    if dt is not None:
        inp.duration_discretization = DurationDiscretization.Discrete
    traj = Trajectory(7)
    res = _calculate(_otg(dt), inp, traj, "PTP")
    if res is not _WORKING and res is not _FINISHED:
        if res == Result.ErrorPositionalLimits:
            raise PlanningError("the PTP from the current motion would leave the joint range "
                                "on its way (start velocity too high to stop inside the limits)")
        if synchronization == "phase":
            return _plan(start, target, p, current_velocity, current_acceleration,
                         target_velocity, target_acceleration, speed, "time", max_velocity, dt)
        raise PlanningError(f"ruckig could not plan the PTP ({res.name})")
    return PtpTrajectory._of(traj, traj.duration, np.array(target),
                             np.zeros(7) if target_velocity is None else np.array(tv))


def _calculate(otg: Ruckig, inp: InputParameter, traj: Trajectory, what: str) -> Result:
    """``otg.calculate(inp, traj)``; a result that ruckig's binding does not name (it raises
    ValueError for it) is a PlanningError that names it."""
    try:
        return otg.calculate(inp, traj)
    except ValueError as exc:
        code = re.search(r"-?\d+", str(exc))
        name = _UNNAMED_RESULTS.get(int(code.group()) if code else 0, str(exc))
        raise PlanningError(f"ruckig could not plan the {what} from this state ({name})"
                            ) from None


def _resolve(values: list[float], frame: str, p: RobotParams, pcs: Frame | None,
             elbow: int) -> list[float]:
    """:func:`resolve_target` on checked (finite) values, as a list."""
    if frame == "ACS":
        _check_target(values, p)
        return values
    if frame == "PCS":
        if pcs is None:
            raise PlanningError("frame = 'PCS' needs a pcs frame")
        values = _vec("target", x_to_mcs(np.array(values), pcs))
    elif frame != "MCS":
        raise PlanningError(f"frame = {frame!r} must be one of ACS, MCS, PCS")
    theta, code = _ik_scalar(values, p, elbow)
    if code:
        raise PlanningError(f"target {explain_ik(np.array(values), p, elbow, code)}")
    return theta


def _elbow(elbow: int) -> int:
    if elbow not in (1, -1):
        raise PlanningError(f"elbow = {elbow!r} must be +1 or -1")
    return elbow


def resolve_target(target: np.ndarray | list[float], frame: str = "ACS",
                   p: RobotParams = DEFAULT_PARAMS, pcs: Frame | None = None,
                   elbow: int = 1) -> np.ndarray:
    """Joints [m, rad] for a target in ACS, MCS or PCS (IK with the given elbow branch).

    Raises:
        PlanningError: an unreachable pose (the message says "unreachable"), a singular wrist,
            a joint limit, or a bad frame or elbow.
    """
    return np.array(_resolve(_vec("target", target), frame, p, pcs, _elbow(elbow)))


def plan_ptp_to(current_position: np.ndarray, target: np.ndarray | list[float],
                frame: str = "ACS", p: RobotParams = DEFAULT_PARAMS, pcs: Frame | None = None,
                elbow: int | None = None, speed: float = 1.0,
                current_velocity: np.ndarray | None = None,
                current_acceleration: np.ndarray | None = None,
                synchronization: str = "time") -> PtpTrajectory:
    """Resolve a target (IK for MCS/PCS, keeping the current elbow unless given) and plan.

    Raises:
        PlanningError: as :func:`resolve_target` and :func:`plan_ptp`.
    """
    _check_options(speed, synchronization)
    start = _vec("current_position", current_position)
    # the current branch as kinematics.elbow_of, on the float
    branch = (1 if math.sin(start[2]) >= 0 else -1) if elbow is None else _elbow(elbow)
    goal = _resolve(_vec("target", target), frame, p, pcs, branch)
    return _plan(start, goal, p, current_velocity, current_acceleration, None, None, speed,
                 synchronization, None, None)


def plan_velocity(current_position: np.ndarray, current_velocity: np.ndarray | None,
                  current_acceleration: np.ndarray | None, target_velocity: np.ndarray,
                  p: RobotParams = DEFAULT_PARAMS, synchronization: str = "none",
                  max_acceleration: np.ndarray | None = None,
                  max_jerk: np.ndarray | None = None) -> PtpTrajectory:
    """Velocity-interface ruckig move: ramp every axis to ``target_velocity``, jerk-limited.

    With ``target_velocity = 0`` and ``synchronization='none'`` this is the fastest stop each
    axis can make within its acceleration and jerk limits (the E-stop ramp); with ``time``
    all axes reach their target together (a stop that stays close to the path). The position
    is not limited: the caller keeps the jog target inside the range (see :func:`jog_velocity`).
    """
    _, vmax, amax, jmax, _, _, _ = _limits(p)
    inp = InputParameter(7)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = _vec("current_position", current_position)
    inp.current_velocity = _vec("current_velocity", current_velocity)
    inp.current_acceleration = _vec("current_acceleration", current_acceleration)
    tv = _vec("target_velocity", target_velocity)
    inp.target_velocity = tv
    inp.max_velocity = vmax
    inp.max_acceleration = (amax if max_acceleration is None
                            else np.asarray(max_acceleration, dtype=float).reshape(-1).tolist())
    inp.max_jerk = (jmax if max_jerk is None
                    else np.asarray(max_jerk, dtype=float).reshape(-1).tolist())
    inp.synchronization = _SYNC[synchronization]
    traj = Trajectory(7)
    res = _calculate(_OTG, inp, traj, "velocity move")
    if res is not _WORKING and res is not _FINISHED:
        raise PlanningError(f"ruckig could not plan the velocity move ({res.name})")
    duration = traj.duration
    end, _, _ = traj.at_time(duration)
    return PtpTrajectory._of(traj, duration, np.array(end), np.array(tv))


def jog_velocity(position: np.ndarray, velocity: np.ndarray, wanted: np.ndarray,
                 p: RobotParams = DEFAULT_PARAMS, margin: float = 1e-3) -> np.ndarray:
    """Jog velocity per axis [m/s, rad/s] clipped so that each axis can still stop in range.

    Args:
        position: current joints [m, rad].
        velocity: current joint velocities.
        wanted: requested joint velocities (clipped to the axis limits as well).
        margin: distance [m or rad] kept from each joint limit.
    """
    from agebot_core.planning.feedrate import speed_for_distance

    want = np.clip(np.asarray(wanted, dtype=float), -p.max_velocity, p.max_velocity)
    room_up = np.maximum(p.max_position - margin - position, 0.0)
    room_dn = np.maximum(position - p.min_position - margin, 0.0)
    v_up = speed_for_distance(room_up, np.zeros(7), p.max_acceleration, p.max_jerk)
    v_dn = speed_for_distance(room_dn, np.zeros(7), p.max_acceleration, p.max_jerk)
    return np.clip(want, -0.9 * v_dn, 0.9 * v_up)


__all__ = [
    "PtpTrajectory",
    "jog_velocity",
    "plan_ptp",
    "plan_ptp_to",
    "plan_velocity",
    "resolve_target",
    "scaled_limits",
]
