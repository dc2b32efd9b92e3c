"""Hold-to-run jogging of one coordinate in ACS, MCS or a PCS.

A jog moves one coordinate with a 1-D ruckig velocity ramp (jerk-limited, one online step of
a few microseconds per cycle). In ACS the coordinate is the joint itself, with half its
acceleration and jerk limits, and it brakes so as to stand still inside its range. In MCS or a
PCS the coordinate is one of X in that frame; every cycle the new X goes through the IK and the
step is shortened so that no axis exceeds half its velocity limit (near a singularity the jog
slows down). At a joint limit, the workspace border or a singular wrist the jog ends and says
why; the controller then brings the axes to rest with the interpolator.

The cell supervises every jog: with each start and renewal the controller gives the jog how
far its coordinate may go before the robot comes within the cell's margin of a wall
(:func:`agebot_core.checks.supervision.jog_reach`). Within :data:`SLOW_TIME` of travel before
that point the jog slows in proportion to the travel left (down to :data:`CREEP_FRACTION` of
its speed), then brakes to stand before it, as before a joint's range end. The slow-down
follows the travel left along the jog, not the clearance: a jog alongside a wall keeps its
speed.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig

from agebot_core.checks.supervision import JogReach, speed_bound
from agebot_core.frames import Frame, x_from_mcs, x_to_mcs
from agebot_core.kinematics import explain_ik, forward_kinematics, inverse_kinematics_codes
from agebot_core.params import AXIS_NAMES, RobotParams

JOG_HOLD_S = 0.2
"""A continuous jog stops unless renewed within this time [s]."""
JOG_SPEED_FRACTION = 0.25
"""Joint jog speed at velocity 1.0, as a fraction of each axis's maximum [-]."""
CART_ROT_SPEED = 0.5
"""Cartesian jog angular speed at velocity 1.0 [rad/s]."""
CART_ACC, CART_JERK = 1.0, 10.0
"""Cartesian jog ramp: [m/s^2, m/s^3] (angles use the same numbers in rad)."""


SLOW_TIME = 0.25
"""A jog heading for its reach's halt slows to at most the travel left over this time [s]
(a first-order approach: at 250 mm/s it slows from 62 mm before the halt)."""
CREEP_FRACTION = 0.1
"""The slowest a jog gets before its halt, as a fraction of its commanded speed [-]."""

REACH_HORIZON_S = 0.3
"""A jog's reach looks this far ahead at its top speed [s], beyond its brake: renewals come
every 0.1 s (the HMI's hold messages at 10 Hz) and a jog not renewed for 0.2 s ends."""


def top_speed(p: RobotParams, frame: str, axis: int, speed_limit: float) -> float:
    """The coordinate's speed at jog velocity 1.0 [m/s or rad/s]."""
    if frame == "ACS":
        return JOG_SPEED_FRACTION * float(p.max_velocity[axis])
    return speed_limit if axis < 3 else CART_ROT_SPEED


def ramp_limits(p: RobotParams, frame: str, axis: int) -> tuple[float, float]:
    """The jog ramp's acceleration and jerk [m/s^2, m/s^3 or rad]: half the joint's in ACS."""
    if frame == "ACS":
        return 0.5 * float(p.max_acceleration[axis]), 0.5 * float(p.max_jerk[axis])
    return CART_ACC, CART_JERK


def reach_horizon(p: RobotParams, frame: str, axis: int, velocity: float,
                  speed_limit: float) -> float:
    """How far ahead a jog at ``velocity`` (-1..1) needs its reach [m or rad]: its travel in
    :data:`REACH_HORIZON_S` and its brake from that speed."""
    v = abs(velocity) * top_speed(p, frame, axis, speed_limit)
    acc, jerk = ramp_limits(p, frame, axis)
    return v * REACH_HORIZON_S + v * v / (2.0 * acc) + v * acc / jerk


class Jog:
    """One jog; :meth:`step` gives the next joint setpoint while :attr:`active`."""

    def __init__(self, p: RobotParams, dt: float) -> None:
        self.p = p
        self.dt = dt
        self.active = False
        self.message: str | None = None
        """Why the last jog stopped early (limit, workspace, the cell), until a jog moves
        again; else None."""
        self.reach: JogReach | None = None
        """How far the coordinate may go in the jog's direction (None: unsupervised)."""
        self.pair: tuple[tuple[float, ...], tuple[float, ...]] | None = None
        """While :attr:`message` is the cell's halt: the body's and the obstacle's nearest
        points where the jog stands [m, MCS] (``JogReach.pair``)."""
        self.frame = "MCS"
        self.axis = 0
        self.pcs: Frame | None = None
        self._elbow = 1
        self._deadline = 0.0
        self._target = 0.0
        self._otg = Ruckig(1, dt)
        self._in = InputParameter(1)
        self._out = OutputParameter(1)
        self._x = np.zeros(7)
        self.position = np.zeros(7)
        self.velocity = np.zeros(7)
        self.acceleration = np.zeros(7)

    def start(self, frame: str, axis: int, velocity: float, now: float, position: np.ndarray,
              elbow: int, pcs: Frame | None, speed_limit: float,
              reach: JogReach | None = None) -> None:
        """Start (from rest) or renew a jog of coordinate ``axis`` at ``velocity`` (-1..1).

        Args:
            speed_limit: TCP speed at velocity 1.0 [m/s] (manual mode: 0.25 m/s).
            reach: how far the coordinate may go in the direction of ``velocity``.
        """
        same = self.active and (frame, axis, pcs) == (self.frame, self.axis, self.pcs)
        if not same:
            if frame != "ACS":
                x = forward_kinematics(position, self.p)
                self._x = x if pcs is None else x_from_mcs(x, pcs)
            self.frame, self.axis, self.pcs, self._elbow = frame, axis, pcs, elbow
            self.position = position.copy()
            self.velocity = np.zeros(7)
            self.acceleration = np.zeros(7)
            inp = self._in
            inp.control_interface = ControlInterface.Velocity
            inp.current_position, inp.current_velocity = [0.0], [0.0]
            inp.current_acceleration = [0.0]
            acc, jerk = ramp_limits(self.p, frame, axis)
            inp.max_velocity = [float(self.p.max_velocity[axis]) if frame == "ACS" else 10.0]
            inp.max_acceleration, inp.max_jerk = [acc], [jerk]
            self.active = True
        target = velocity * top_speed(self.p, frame, axis, speed_limit)
        if reach is not None and reach.speed_cap is not None:
            target = float(np.clip(target, -reach.speed_cap, reach.speed_cap))
        self._target = target
        self._deadline = now + JOG_HOLD_S
        self.reach = reach

    def halt(self) -> None:
        """Ramp down now (button released)."""
        self._deadline = -1.0

    def step(self, now: float) -> None:
        """Advance one cycle; updates ``position/velocity/acceleration``, may end the jog."""
        inp = self._in
        held = now <= self._deadline
        target = self._target if held else 0.0
        if target != 0.0 and self._must_stand(target):
            self._target = target = 0.0
        if target != 0.0:
            self.message = None  # it moves (again): what stopped the last one is past
            self.pair = None
            target = self._slowed(target)
        inp.target_velocity = [target]
        inp.target_acceleration = [0.0]
        result = self._otg.update(inp, self._out)
        speed = float(self._out.new_velocity[0])
        self._out.pass_to_input(inp)
        if self.frame == "ACS":
            self._step_joint(speed, float(self._out.new_acceleration[0]))
            if result == Result.Finished and target == 0.0 and abs(speed) < 1e-12:
                self.velocity = np.zeros(7)
                self.acceleration = np.zeros(7)
                self.active = False
            return
        x_new = self._x.copy()
        x_new[self.axis] += speed * self.dt
        x_mcs = x_new if self.pcs is None else x_to_mcs(x_new, self.pcs)
        theta, status = inverse_kinematics_codes(x_mcs, self.p, self._elbow)
        if int(status) != 0:
            self.message = "jog stopped: " + explain_ik(x_mcs, self.p, self._elbow, int(status))
            self.active = False
            return
        step = theta - self.position
        ratio = float(np.max(np.abs(step) / (self.p.max_velocity * 0.5 * self.dt)))
        r = self.reach
        if r is not None and r.gains is not None and r.speed_limit is not None:
            ratio = max(ratio, float(speed_bound(r.gains, step)) / (r.speed_limit * self.dt))
        if ratio > 1.0:  # near a singularity: shorten the step and slow the ramp
            inp.current_velocity = [speed / ratio]
            inp.current_acceleration = [0.0]
            step = step / ratio
            x_new = self._x + (x_new - self._x) / ratio
        velocity = step / self.dt
        self.acceleration = (velocity - self.velocity) / self.dt
        self.velocity = velocity
        self.position = self.position + step
        self._x = x_new
        if result == Result.Finished and not held and abs(speed) < 1e-12:
            self.velocity = np.zeros(7)
            self.acceleration = np.zeros(7)
            self.active = False

    def coordinate(self) -> float:
        """The jogged coordinate now [m or rad]: the joint (ACS) or X in the jog's frame."""
        return float(self.position[self.axis] if self.frame == "ACS" else self._x[self.axis])

    def _slowed(self, target: float) -> float:
        """``target`` [m/s or rad/s] capped by the travel left before the reach's halt."""
        r = self.reach
        if r is None or r.halt is None:
            return target
        left = max(0.0, (r.limit - self.coordinate()) * (1.0 if target > 0 else -1.0))
        cap = max(CREEP_FRACTION * abs(target), left / SLOW_TIME)
        return target if abs(target) <= cap else (cap if target > 0 else -cap)

    def _must_stand(self, target: float) -> bool:
        """True when the jog must start braking now to stand inside the joint's range (ACS) and
        before its reach; sets :attr:`message` when that ends the jog early."""
        v = float(self._in.current_velocity[0])
        a_max = float(self._in.max_acceleration[0])
        j_max = float(self._in.max_jerk[0])
        # still speeding up: the acceleration ramps down first, at a higher speed at its end
        a_up = max(0.0, float(self._in.current_acceleration[0]) * (1.0 if v >= 0 else -1.0))
        top = abs(v) + a_up * a_up / (2.0 * j_max)
        brake = (top * a_up / j_max + top * top / (2.0 * a_max)
                 + top * (a_max / j_max + 2.0 * self.dt))
        c = self.coordinate()
        if self.frame == "ACS":
            lo, hi = self.p.position_limits[self.axis]
            if (target > 0 and c + brake >= hi) or (target < 0 and c - brake <= lo):
                self.message = f"jog stopped: {AXIS_NAMES[self.axis]} reached its range end"
                return True
        r = self.reach
        if r is None or not ((target > 0 and c + brake >= r.limit)
                             or (target < 0 and c - brake <= r.limit)):
            return False
        if r.halt is not None:
            self.message, self.pair = r.halt, r.pair
        return True

    def _step_joint(self, speed: float, acceleration: float) -> None:
        self.position = self.position.copy()
        self.position[self.axis] += speed * self.dt
        self.velocity = np.zeros(7)
        self.velocity[self.axis] = speed
        self.acceleration = np.zeros(7)
        self.acceleration[self.axis] = acceleration
