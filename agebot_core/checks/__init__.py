"""Checks before motion: limits of sampled trajectories, collisions with the cell, the recipe
pre-flight check. Pure (numpy); see each module."""

from __future__ import annotations

from agebot_core.checks.collision import (
    BODY_NAMES,
    DEFAULT_RADII,
    Box,
    CollisionModel,
    Contact,
    RobotRadii,
    cell_obstacles,
    cell_structures,
    robot_capsules,
    segment_box_distance,
)
from agebot_core.checks.limits import LimitViolation, check_trajectory, pm_margins
from agebot_core.checks.preflight import (
    CheckIssue,
    CheckReport,
    Samples,
    check_recipe,
    sample_program,
)

__all__ = [
    "BODY_NAMES",
    "DEFAULT_RADII",
    "Box",
    "CheckIssue",
    "CheckReport",
    "CollisionModel",
    "Contact",
    "LimitViolation",
    "RobotRadii",
    "Samples",
    "cell_obstacles",
    "cell_structures",
    "check_recipe",
    "check_trajectory",
    "pm_margins",
    "robot_capsules",
    "sample_program",
    "segment_box_distance",
]
