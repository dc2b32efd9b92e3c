"""Conversions between the SI used inside and the mm/deg of every external interface."""

from __future__ import annotations

import math

import numpy as np

from agebot_core.params import ANGULAR_X, AXIS_NAMES, ROTARY_AXES, X_NAMES

_JOINT_SCALE = np.where(ROTARY_AXES, 180.0 / math.pi, 1000.0)
_X_SCALE = np.where(ANGULAR_X, 180.0 / math.pi, 1000.0)


def joint_unit(index: int) -> str:
    """Display unit of joint ``index``: ``deg`` or ``mm``."""
    return "deg" if ROTARY_AXES[index] else "mm"


def x_unit(index: int) -> str:
    """Display unit of coordinate ``index`` of X: ``deg`` or ``mm``."""
    return "deg" if ANGULAR_X[index] else "mm"


def joints_to_display(theta: np.ndarray) -> np.ndarray:
    """Joints (..., 7) from m/rad to mm/deg."""
    return np.asarray(theta, dtype=float) * _JOINT_SCALE


def joints_from_display(values: np.ndarray | list[float]) -> np.ndarray:
    """Joints (..., 7) from mm/deg to m/rad."""
    return np.asarray(values, dtype=float) / _JOINT_SCALE


def x_to_display(x: np.ndarray) -> np.ndarray:
    """X (..., 7) from m/rad to mm/deg."""
    return np.asarray(x, dtype=float) * _X_SCALE


def x_from_display(values: np.ndarray | list[float]) -> np.ndarray:
    """X (..., 7) from mm/deg to m/rad."""
    return np.asarray(values, dtype=float) / _X_SCALE


def format_joint(index: int, value_si: float) -> str:
    """``th2 = 171.0 deg`` for joint ``index`` given in SI."""
    return f"{AXIS_NAMES[index]} = {value_si * _JOINT_SCALE[index]:.1f} {joint_unit(index)}"


def format_x(index: int, value_si: float) -> str:
    """``z = 1200 mm`` for coordinate ``index`` of X given in SI."""
    return f"{X_NAMES[index]} = {value_si * _X_SCALE[index]:.1f} {x_unit(index)}"
