"""Design parameters (eq. 2) and axis limits of AGEBOT, in SI units.

The reference values and axis limits are those of docs/architecture.md ("Reference robot",
"Axis and TCP limits").
The core reads no file: :meth:`RobotParams.from_config` takes the mapping that ``server``
loaded from the robot config file (mm and degrees) and validates it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from functools import cached_property
from typing import Any

import numpy as np

from agebot_core.errors import ConfigError

AXIS_NAMES: tuple[str, ...] = ("d1", "th1", "th2", "th3", "l1", "l2", "l3")
"""Joint vector Theta (ACS), in order."""
X_NAMES: tuple[str, ...] = ("x", "y", "z", "phi", "alpha", "beta", "gamma")
"""Generalized coordinates X (MCS/PCS), in order."""
ROTARY_AXES: tuple[bool, ...] = (False, True, True, True, False, False, False)
"""Which joints are angles (rad); the others are lengths (m)."""
ANGULAR_X: tuple[bool, ...] = (False, False, False, True, True, True, True)
"""Which coordinates of X are angles (rad)."""


@dataclass(frozen=True)
class AxisLimits:
    """Limits of one joint. Lengths in m, angles in rad."""

    name: str
    min_position: float
    """Lower end of the range [m or rad]."""
    max_position: float
    """Upper end of the range [m or rad]."""
    max_velocity: float
    """[m/s or rad/s]."""
    max_acceleration: float
    """[m/s^2 or rad/s^2]."""
    max_jerk: float
    """[m/s^3 or rad/s^3]."""


def _default_axes() -> tuple[AxisLimits, ...]:
    rot = math.radians(150.0)
    return (
        AxisLimits("d1", 0.0, 6.0, 1.5, 3.0, 30.0),
        AxisLimits("th1", -rot, rot, 2.0, 6.0, 60.0),
        AxisLimits("th2", -rot, rot, 2.0, 6.0, 60.0),
        AxisLimits("th3", -rot, rot, 2.0, 6.0, 60.0),
        AxisLimits("l1", -0.10, 0.25, 0.5, 5.0, 100.0),
        AxisLimits("l2", -0.10, 0.25, 0.5, 5.0, 100.0),
        AxisLimits("l3", -0.10, 0.25, 0.5, 5.0, 100.0),
    )


@dataclass(frozen=True)
class RobotParams:
    """Design parameters xi of eq. (2) plus the axis and TCP limits. All SI."""

    L1: float = 0.25
    """Offset of the arm base from the belt carriage along y of MCS [m]."""
    L2: float = 0.90
    """First planar link [m]."""
    L3: float = 0.80
    """Second planar link [m]."""
    L4: float = 0.35
    """Third planar link [m]."""
    L5: float = 0.15
    """Offset of the SM end-effector frame along y4 [m]."""
    a1: float = 0.30
    """Side of the PM base triangle [m]."""
    a2: float = 0.16
    """Side of the PM platform triangle [m]."""
    l: float = 0.28  # noqa: E741 - the paper's name
    """Length of the links C_i D_i [m]."""
    v: float = 0.30
    """Height of the platform centre above the PM base [m]."""
    psi: float = math.radians(-60.0)
    """Torsion of the platform against the base at home [rad]; -60 deg reproduces eq. (14)."""
    axes: tuple[AxisLimits, ...] = field(default_factory=_default_axes)
    """Limits of the seven joints in ACS order."""
    tcp_max_velocity: float = 1.0
    """TCP speed limit of CP moves [m/s]."""
    tcp_max_acceleration: float = 4.0
    """TCP acceleration limit of CP moves [m/s^2]."""
    tcp_max_jerk: float = 40.0
    """TCP jerk limit of CP moves [m/s^3]."""
    manual_tcp_velocity: float = 0.25
    """TCP speed limit in manual (T1-like) mode [m/s]."""
    tool: tuple[float, float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """TCP on the platform: x, y, z [m] and XYZ Euler angles [rad] in the platform frame."""
    singular_margin: float = 0.02
    """Smallest admissible bd_z - l_i of a wrist link, as a fraction of ``l`` [-]."""
    home: tuple[float, ...] = (0.1, 0.0, math.pi / 2, 0.0, 0.0636387, 0.0636387, 0.0636387)
    """Joints the simulated drives start at [m, rad]: arm folded, wrist pointing down."""

    def __post_init__(self) -> None:
        for name in ("L1", "L2", "L3", "L4", "L5", "a1", "a2", "l", "v"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} = {value!r} must be a positive finite length in m")
        if not math.isfinite(self.psi):
            raise ConfigError(f"psi = {self.psi!r} must be a finite angle in rad")
        if len(self.axes) != 7 or tuple(a.name for a in self.axes) != AXIS_NAMES:
            raise ConfigError(f"axes must be the seven axes {' '.join(AXIS_NAMES)} in that order")
        for a in self.axes:
            for fname in ("max_velocity", "max_acceleration", "max_jerk"):
                value = getattr(a, fname)
                if not (math.isfinite(value) and value > 0):
                    raise ConfigError(f"axes.{a.name}.{fname} = {value!r} must be > 0")
            if not (math.isfinite(a.min_position) and math.isfinite(a.max_position)):
                raise ConfigError(f"axes.{a.name} range must be finite")
            if a.min_position >= a.max_position:
                raise ConfigError(
                    f"axes.{a.name}.min_position = {a.min_position!r} must be below "
                    f"max_position = {a.max_position!r}"
                )
        for name in ("tcp_max_velocity", "tcp_max_acceleration", "tcp_max_jerk",
                     "manual_tcp_velocity"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} = {value!r} must be > 0")
        if len(self.home) != 7 or not all(
                math.isfinite(h) and a.min_position <= h <= a.max_position
                for h, a in zip(self.home, self.axes, strict=False)):
            raise ConfigError(f"home = {self.home!r} must be 7 joints inside their ranges")
        if len(self.tool) != 6 or not all(math.isfinite(t) for t in self.tool):
            raise ConfigError(f"tool = {self.tool!r} must be 6 finite numbers")
        home_reach = self.l**2 - (self.a1**2 + self.a2**2 - 2 * self.a1 * self.a2 * math.cos(
            self.psi)) / 3.0
        if home_reach <= 0:
            raise ConfigError(
                f"l = {self.l!r} m is too short to close the wrist at home with a1 = {self.a1!r}, "
                f"a2 = {self.a2!r}, psi = {self.psi!r}"
            )

    @cached_property
    def pm_vertices(self) -> tuple[tuple[tuple[float, float], ...],
                                   tuple[tuple[float, float], ...]]:
        """In-plane vertices of the PM: base ``B_i`` and platform ``D_i`` (platform frame), m.

        ``B_i`` sit at 120, 240 and 0 deg on a circle of radius ``a1 / sqrt(3)``; ``D_i`` at the
        same angles plus ``psi``, radius ``a2 / sqrt(3)`` (eq. 14 with kinematics note 4).
        """
        rb, rp = self.a1 / math.sqrt(3.0), self.a2 / math.sqrt(3.0)
        angles = (math.radians(120.0), math.radians(240.0), 0.0)
        base = tuple((rb * math.cos(t), rb * math.sin(t)) for t in angles)
        platform = tuple(
            (rp * math.cos(t + self.psi), rp * math.sin(t + self.psi)) for t in angles
        )
        return base, platform

    @cached_property
    def pm_links(self) -> tuple[tuple[float, float, float, float], ...]:
        """Per wrist chain ``(B_ix, B_iy, D_ix, D_iy)`` [m], from :attr:`pm_vertices`."""
        base, platform = self.pm_vertices
        return tuple((b[0], b[1], d[0], d[1]) for b, d in zip(base, platform, strict=True))

    @cached_property
    def position_limits(self) -> tuple[tuple[float, float], ...]:
        """``(min, max)`` of each joint as Python floats [m or rad] (for scalar hot paths)."""
        return tuple((a.min_position, a.max_position) for a in self.axes)

    @cached_property
    def min_position(self) -> np.ndarray:
        """Lower joint limits, shape (7,) [m or rad]."""
        return np.array([a.min_position for a in self.axes])

    @cached_property
    def max_position(self) -> np.ndarray:
        """Upper joint limits, shape (7,) [m or rad]."""
        return np.array([a.max_position for a in self.axes])

    @cached_property
    def max_velocity(self) -> np.ndarray:
        """Joint velocity limits, shape (7,) [m/s or rad/s]."""
        return np.array([a.max_velocity for a in self.axes])

    @cached_property
    def max_acceleration(self) -> np.ndarray:
        """Joint acceleration limits, shape (7,) [m/s^2 or rad/s^2]."""
        return np.array([a.max_acceleration for a in self.axes])

    @cached_property
    def max_jerk(self) -> np.ndarray:
        """Joint jerk limits, shape (7,) [m/s^3 or rad/s^3]."""
        return np.array([a.max_jerk for a in self.axes])

    def with_tool(self, tool: tuple[float, float, float, float, float, float]) -> RobotParams:
        """A copy with another TCP (x, y, z [m], alpha, beta, gamma [rad])."""
        return replace(self, tool=tuple(float(t) for t in tool))  # type: ignore[arg-type]

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> RobotParams:
        """Build from a robot config mapping in mm and degrees (see ``server/bus/robot.yaml``).

        Expected keys: ``units`` (``{length: mm, angle: deg}``), ``geometry`` (``L1..L5, a1, a2,
        l, v`` in mm, ``psi`` in deg), ``axes`` (per axis name: ``min, max`` and ``max_velocity,
        max_acceleration, max_jerk`` in mm or deg based units), optional ``tcp`` limits in mm
        based units and optional ``tool`` (``x, y, z`` mm, ``alpha, beta, gamma`` deg).

        Raises:
            ConfigError: naming the field and the value that is wrong.
        """
        if not isinstance(config, Mapping):
            raise ConfigError(f"robot config must be a mapping, got {type(config).__name__}")
        known = {"units", "geometry", "axes", "tcp", "tool", "drives", "singular_margin", "home"}
        for key in config:
            if key not in known:
                raise ConfigError(f"robot config: unknown key {key!r} (expected one of "
                                  f"{', '.join(sorted(known))})")
        units = config.get("units", {"length": "mm", "angle": "deg"})
        if dict(units) != {"length": "mm", "angle": "deg"}:
            raise ConfigError(f"units = {dict(units)!r}: only {{length: mm, angle: deg}} is "
                              "accepted")
        kwargs: dict[str, Any] = {}
        geometry = config.get("geometry", {})
        names = [f.name for f in fields(cls)][:10]
        for key, value in dict(geometry).items():
            if key not in names:
                raise ConfigError(f"geometry.{key}: unknown parameter (expected "
                                  f"{', '.join(names)})")
            num = _number(f"geometry.{key}", value)
            kwargs[key] = math.radians(num) if key == "psi" else num / 1000.0
        axes_cfg = config.get("axes")
        if axes_cfg is not None:
            axes = []
            defaults = {a.name: a for a in _default_axes()}
            for key in axes_cfg:
                if key not in AXIS_NAMES:
                    raise ConfigError(f"axes.{key}: unknown axis (expected {' '.join(AXIS_NAMES)})")
            for i, name in enumerate(AXIS_NAMES):
                scale = math.pi / 180.0 if ROTARY_AXES[i] else 1e-3
                given = dict(axes_cfg.get(name, {}))
                base = defaults[name]
                values = {
                    "min_position": base.min_position, "max_position": base.max_position,
                    "max_velocity": base.max_velocity, "max_acceleration": base.max_acceleration,
                    "max_jerk": base.max_jerk,
                }
                alias = {"min": "min_position", "max": "max_position"}
                for k, val in given.items():
                    target = alias.get(k, k)
                    if target not in values:
                        raise ConfigError(f"axes.{name}.{k}: unknown field (expected min, max, "
                                          "max_velocity, max_acceleration, max_jerk)")
                    values[target] = _number(f"axes.{name}.{k}", val) * scale
                axes.append(AxisLimits(name, **values))
            kwargs["axes"] = tuple(axes)
        tcp = dict(config.get("tcp", {}))
        for key, value in tcp.items():
            attr = {"max_velocity": "tcp_max_velocity", "max_acceleration": "tcp_max_acceleration",
                    "max_jerk": "tcp_max_jerk", "manual_velocity": "manual_tcp_velocity"}.get(key)
            if attr is None:
                raise ConfigError(f"tcp.{key}: unknown field (expected max_velocity, "
                                  "max_acceleration, max_jerk, manual_velocity)")
            kwargs[attr] = _number(f"tcp.{key}", value) / 1000.0
        if "tool" in config:
            kwargs["tool"] = tool_from_mm_deg(config["tool"], "tool")
        if "home" in config:
            home = config["home"]
            if not isinstance(home, Mapping):
                raise ConfigError(f"home = {home!r} must map axis names to mm or deg")
            home_si: list[float] = []
            for i, name in enumerate(AXIS_NAMES):
                if name not in home:
                    raise ConfigError(f"home.{name} is missing")
                v = _number(f"home.{name}", home[name])
                home_si.append(math.radians(v) if ROTARY_AXES[i] else v / 1e3)
            kwargs["home"] = tuple(home_si)
        if "singular_margin" in config:
            kwargs["singular_margin"] = _number("singular_margin", config["singular_margin"])
        return cls(**kwargs)


def tool_from_mm_deg(tool: Any, field_name: str) -> tuple[float, float, float, float, float, float]:
    """Convert ``{x, y, z [mm], alpha, beta, gamma [deg]}`` (missing keys are 0) to SI."""
    if not isinstance(tool, Mapping):
        raise ConfigError(f"{field_name} = {tool!r} must be a mapping of x, y, z, alpha, beta, "
                          "gamma")
    keys = ("x", "y", "z", "alpha", "beta", "gamma")
    for key in tool:
        if key not in keys:
            raise ConfigError(f"{field_name}.{key}: unknown field (expected {', '.join(keys)})")
    vals = [_number(f"{field_name}.{k}", tool.get(k, 0.0)) for k in keys]
    return (vals[0] / 1e3, vals[1] / 1e3, vals[2] / 1e3,
            math.radians(vals[3]), math.radians(vals[4]), math.radians(vals[5]))


def _number(field_name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{field_name} = {value!r} must be a number")
    if not math.isfinite(value):
        raise ConfigError(f"{field_name} = {value!r} must be finite")
    return float(value)


DEFAULT_PARAMS = RobotParams()
"""The reference robot (docs/architecture.md "Reference robot")."""
