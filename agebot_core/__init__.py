"""AGEBOT core: kinematics and planning of the 7-DoF degreasing-line robot.

Pure library (numpy, scipy, ruckig): no I/O, no transport, no GUI. SI units inside
(m, rad, s). The whole-robot kinematics are re-exported here; see
:mod:`agebot_core.kinematics` for the serial arm and the parallel wrist.
"""

from __future__ import annotations

from agebot_core.errors import AgebotError, ConfigError, KinematicsError, KinStatus, PlanningError
from agebot_core.frames import Cell, Frame, Place, x_from_mcs, x_to_mcs
from agebot_core.kinematics import (
    check_joint_limits,
    elbow_of,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_codes,
    tcp_pose,
    x_from_tcp_pose,
)
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS, X_NAMES, AxisLimits, RobotParams

__all__ = [
    "AXIS_NAMES",
    "DEFAULT_PARAMS",
    "X_NAMES",
    "AgebotError",
    "AxisLimits",
    "Cell",
    "ConfigError",
    "Frame",
    "KinStatus",
    "KinematicsError",
    "Place",
    "PlanningError",
    "RobotParams",
    "check_joint_limits",
    "elbow_of",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_codes",
    "tcp_pose",
    "x_from_mcs",
    "x_from_tcp_pose",
    "x_to_mcs",
]
