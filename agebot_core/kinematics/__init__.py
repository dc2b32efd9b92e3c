"""Kinematics of AGEBOT: serial manipulator, parallel wrist, whole robot (chapter II).

All SI (m, rad). Shapes ``(..., n)`` broadcast over leading axes; a single pose is ``(n,)``.
"""

from __future__ import annotations

from agebot_core.kinematics.pm import (
    PMForwardResult,
    PMObserver,
    pm_forward,
    pm_forward_codes,
    pm_inverse,
    pm_inverse_jacobian,
)
from agebot_core.kinematics.robot import (
    check_joint_limits,
    elbow_of,
    explain_ik,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_codes,
    limit_message,
    tcp_pose,
    x_from_tcp_pose,
)
from agebot_core.kinematics.sm import sm_forward, sm_inverse, sm_jacobian

__all__ = [
    "PMForwardResult",
    "PMObserver",
    "check_joint_limits",
    "elbow_of",
    "explain_ik",
    "forward_kinematics",
    "inverse_kinematics",
    "inverse_kinematics_codes",
    "limit_message",
    "pm_forward",
    "pm_forward_codes",
    "pm_inverse",
    "pm_inverse_jacobian",
    "sm_forward",
    "sm_inverse",
    "sm_jacobian",
    "tcp_pose",
    "x_from_tcp_pose",
]
