"""Parameters of one simulated servo axis, and their loading from the robot config.

Everything here is SI. Motor-side quantities (inertia, torque, friction, speed band) refer to
the motor shaft; load-side quantities (range, following-error window, quick-stop ramp) refer to
the joint, in m or rad. ``ratio`` links them: motor angle [rad] = ``ratio`` x joint position.

The ``drives:`` section of ``server/bus/robot.yaml`` overrides the defaults below; its load-side
values are in mm or deg (see the comments there), the range and the default quick-stop ramp come
from the ``axes:`` section.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

AXIS_NAMES: tuple[str, ...] = ("d1", "th1", "th2", "th3", "l1", "l2", "l3")
"""The seven axes in ACS order (same as ``agebot_core.params.AXIS_NAMES``)."""

SAMPLE_PERIOD = 0.5e-3
"""Setpoint sample period of cyclic synchronous position mode [s] (2 kHz)."""
TICKS_PER_SAMPLE = 8
"""Drive control ticks per setpoint sample: 8 x 62.5 us = 0.5 ms (16 kHz)."""
TICK = SAMPLE_PERIOD / TICKS_PER_SAMPLE
"""Control period of the current, speed and position loops [s] (16 kHz)."""
MAX_FRAME_SAMPLES = 8
"""Most samples one setpoint frame may carry (4 ms)."""


class DriveConfigError(ValueError):
    """A drive parameter is missing, of the wrong type or out of range."""


@dataclass(frozen=True)
class DriveParams:
    """One servo axis: motor, mechanics, cascade tuning and monitoring. SI throughout."""

    axis: str
    """Axis name, one of ``AXIS_NAMES``."""
    rotary: bool
    """True for a joint angle (rad), False for a length (m)."""
    ratio: float
    """Motor angle per joint unit [rad/rad or rad/m]: gear ratio, or 2 pi / travel per rev."""
    motor_inertia: float
    """Rotor inertia [kg m^2]."""
    load_inertia: float
    """Load at the joint: inertia [kg m^2] (rotary) or moving mass [kg] (linear)."""
    torque_constant: float
    """Kt, q-axis torque per ampere [N m/A]; back-EMF constant is Kt / 1.5 [V s/rad]."""
    resistance: float
    """Phase resistance (q-axis) [Ohm]."""
    inductance: float
    """q-axis inductance [H]."""
    max_current: float
    """Current (torque) limit of the speed loop output [A]."""
    max_voltage: float
    """Voltage limit of the current loop output [V] (DC bus / sqrt 3)."""
    viscous_friction: float
    """Viscous friction at the motor shaft [N m s/rad]."""
    coulomb_friction: float
    """Coulomb friction at the motor shaft [N m]."""
    friction_band: float
    """Speed below which Coulomb friction is linear in the speed (stiction band) [rad/s]."""
    load_torque: float
    """Constant external torque at the motor shaft [N m] (e.g. a counterweight error)."""
    brake_torque: float
    """Holding-brake torque at the motor shaft when the power stage is off [N m]."""
    current_bandwidth: float
    """Current-loop bandwidth [Hz] (PI by pole-zero cancellation)."""
    speed_bandwidth: float
    """Speed-loop crossover [Hz] (PI)."""
    speed_integral_time: float
    """Integral time of the speed PI [s]."""
    position_gain: float
    """Position-loop P gain (Kv factor) [1/s]."""
    velocity_feedforward: float
    """Velocity feed-forward gain [-] (1 = full)."""
    acceleration_feedforward: float
    """Acceleration (torque) feed-forward gain [-] (1 = full)."""
    min_position: float
    """Lower end of the range [m or rad]."""
    max_position: float
    """Upper end of the range [m or rad]."""
    max_velocity: float
    """Axis velocity limit [m/s or rad/s]; scales the monitors' thresholds."""
    following_error_window: float
    """Following-error window [m or rad]."""
    following_error_time: float
    """Time the following error may stay outside the window before a fault [s]."""
    overcurrent_factor: float
    """Overcurrent trip level as a multiple of ``max_current`` [-]."""
    watchdog_cycles: int
    """Missing 0.5 ms setpoints in a row that trigger the setpoint watchdog [-]."""
    quick_stop_deceleration: float
    """Deceleration of the drive's own quick-stop ramp [m/s^2 or rad/s^2]."""
    quick_stop_jerk: float
    """Jerk of the drive's own quick-stop ramp [m/s^3 or rad/s^3]."""
    quick_stop_option: int
    """CiA 402 quick-stop option code (0x605A): 2 = ramp then Switch on disabled, 6 = ramp and
    stay in Quick stop active."""
    encoder_timeout: float
    """Time the encoder may stand still while the demand moves before an encoder fault [s]."""
    jitter_buffer: float
    """Real time, frames without a monotonic timestamp: delay from the arrival of a stream's
    first frame to its play-out [s] (timestamped frames play at their due time)."""

    def __post_init__(self) -> None:
        if self.axis not in AXIS_NAMES:
            raise DriveConfigError(f"axis = {self.axis!r} is not one of {' '.join(AXIS_NAMES)}")
        positive = ("ratio", "motor_inertia", "torque_constant", "resistance", "inductance",
                    "max_current", "max_voltage", "friction_band", "current_bandwidth",
                    "speed_bandwidth", "speed_integral_time", "position_gain", "max_velocity",
                    "following_error_window", "following_error_time", "quick_stop_deceleration",
                    "quick_stop_jerk", "encoder_timeout")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise DriveConfigError(f"drives.{self.axis}.{name} = {value!r} must be > 0")
        non_negative = ("load_inertia", "viscous_friction", "coulomb_friction", "brake_torque",
                        "velocity_feedforward", "acceleration_feedforward", "jitter_buffer")
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise DriveConfigError(f"drives.{self.axis}.{name} = {value!r} must be >= 0")
        if not math.isfinite(self.load_torque):
            raise DriveConfigError(f"drives.{self.axis}.load_torque = {self.load_torque!r} "
                                   "must be finite")
        if not (math.isfinite(self.min_position) and math.isfinite(self.max_position)
                and self.min_position < self.max_position):
            raise DriveConfigError(f"{self.axis} range {self.min_position!r}..{self.max_position!r}"
                                   " must be finite and increasing")
        if not 1.0 < self.overcurrent_factor <= 10.0:
            raise DriveConfigError(f"drives.{self.axis}.overcurrent_factor = "
                                   f"{self.overcurrent_factor!r} is outside 1..10")
        if not (isinstance(self.watchdog_cycles, int) and 1 <= self.watchdog_cycles <= 20000):
            raise DriveConfigError(f"drives.{self.axis}.watchdog_cycles = "
                                   f"{self.watchdog_cycles!r} is outside 1..20000")
        if self.quick_stop_option not in (2, 6):
            raise DriveConfigError(f"drives.{self.axis}.quick_stop_option = "
                                   f"{self.quick_stop_option!r} must be 2 or 6")
        if self.current_bandwidth * TICK > 0.25:
            raise DriveConfigError(f"drives.{self.axis}.current_bandwidth = "
                                   f"{self.current_bandwidth!r} Hz is over {0.25 / TICK:.0f} Hz "
                                   "(a quarter of the 16 kHz loop rate)")
        if self.speed_bandwidth * 4 > self.current_bandwidth:
            raise DriveConfigError(f"drives.{self.axis}.speed_bandwidth = "
                                   f"{self.speed_bandwidth!r} Hz must stay below a quarter of "
                                   f"current_bandwidth = {self.current_bandwidth!r} Hz")

    @property
    def total_inertia(self) -> float:
        """Rotor plus reflected load inertia at the motor shaft [kg m^2]."""
        return self.motor_inertia + self.load_inertia / self.ratio**2

    @property
    def back_emf_constant(self) -> float:
        """q-axis back-EMF constant [V s/rad] (amplitude-invariant dq: Kt = 1.5 Ke)."""
        return self.torque_constant / 1.5

    @property
    def overcurrent_trip(self) -> float:
        """Current above which the overcurrent monitor trips [A]."""
        return self.overcurrent_factor * self.max_current

    @property
    def scale(self) -> float:
        """Joint SI unit to external unit: 1000 (m to mm) or 180/pi (rad to deg)."""
        return 180.0 / math.pi if self.rotary else 1000.0

    @property
    def unit(self) -> str:
        """External unit of the joint position: ``deg`` or ``mm``."""
        return "deg" if self.rotary else "mm"


# Motor and mechanics per kind of axis. Linear axes give ``travel_per_rev`` [mm per motor
# revolution, gearbox included]; rotary axes give ``gear_ratio`` [motor rev per joint rev].
_MOTOR_BELT: dict[str, float] = {  # 2 kW servo, belt drive with a 4:1 gearbox
    "travel_per_rev": 40.0, "load_inertia": 250.0, "motor_inertia": 1.0e-3,
    "torque_constant": 1.2, "resistance": 0.8, "inductance": 5.0e-3, "max_current": 15.0,
    "viscous_friction": 1.0e-3, "coulomb_friction": 0.5, "friction_band": 0.5,
    "brake_torque": 20.0, "speed_bandwidth": 100.0, "position_gain": 150.0,
}
_MOTOR_ARM: dict[str, float] = {  # 1.5 kW servo, 100:1 strain-wave gear
    "gear_ratio": 100.0, "motor_inertia": 3.0e-4, "torque_constant": 0.9, "resistance": 1.2,
    "inductance": 6.0e-3, "max_current": 12.0, "viscous_friction": 2.0e-4,
    "coulomb_friction": 0.1, "friction_band": 0.5, "brake_torque": 8.0,
    "speed_bandwidth": 100.0, "position_gain": 150.0,
}
_MOTOR_WRIST: dict[str, float] = {  # 400 W servo, ball screw with a 10 mm lead
    "travel_per_rev": 10.0, "load_inertia": 8.0, "motor_inertia": 3.0e-5,
    "torque_constant": 0.35, "resistance": 2.0, "inductance": 4.0e-3, "max_current": 6.0,
    "viscous_friction": 3.0e-5, "coulomb_friction": 0.03, "friction_band": 1.0,
    "brake_torque": 2.0, "speed_bandwidth": 150.0, "position_gain": 200.0,
}
_COMMON: dict[str, float] = {
    "max_voltage": 300.0, "load_torque": 0.0, "current_bandwidth": 1000.0,
    "velocity_feedforward": 1.0, "acceleration_feedforward": 1.0, "following_error_time": 0.005,
    "overcurrent_factor": 1.5, "watchdog_cycles": 400, "quick_stop_option": 2,
    "encoder_timeout": 0.002, "jitter_buffer": 0.004,
}
# Load side: joint inertia [kg m^2] of the arm links, following-error windows [mm or deg].
_AXIS_DEFAULTS: dict[str, dict[str, float]] = {
    "d1": {**_MOTOR_BELT, "following_error_window": 2.0},
    "th1": {**_MOTOR_ARM, "load_inertia": 20.0, "following_error_window": 0.2},
    "th2": {**_MOTOR_ARM, "load_inertia": 6.0, "following_error_window": 0.2},
    "th3": {**_MOTOR_ARM, "load_inertia": 1.0, "following_error_window": 0.2},
    "l1": {**_MOTOR_WRIST, "following_error_window": 1.0},
    "l2": {**_MOTOR_WRIST, "following_error_window": 1.0},
    "l3": {**_MOTOR_WRIST, "following_error_window": 1.0},
}
# docs/architecture.md "Axis and TCP limits", in mm or deg based units (as ``axes:`` in robot.yaml).
_AXIS_LIMITS: dict[str, tuple[float, float, float, float, float]] = {
    "d1": (0.0, 6000.0, 1500.0, 3000.0, 30000.0),
    "th1": (-150.0, 150.0, math.degrees(2.0), math.degrees(6.0), math.degrees(60.0)),
    "th2": (-150.0, 150.0, math.degrees(2.0), math.degrees(6.0), math.degrees(60.0)),
    "th3": (-150.0, 150.0, math.degrees(2.0), math.degrees(6.0), math.degrees(60.0)),
    "l1": (-100.0, 250.0, 500.0, 5000.0, 100000.0),
    "l2": (-100.0, 250.0, 500.0, 5000.0, 100000.0),
    "l3": (-100.0, 250.0, 500.0, 5000.0, 100000.0),
}
_LOAD_SIDE_KEYS = ("following_error_window", "quick_stop_deceleration", "quick_stop_jerk")
_CONFIG_KEYS = frozenset(
    {f.name for f in fields(DriveParams)} - {"axis", "rotary", "ratio", "min_position",
                                             "max_position", "max_velocity"}
    | {"gear_ratio", "travel_per_rev", "speed_integral_time"}
)


def default_drive_params(axis: str) -> DriveParams:
    """The default drive of ``axis`` (the robot.yaml values when that file has no ``drives:``)."""
    return drive_params_from_config({}, axis)


def drive_params_from_config(config: Mapping[str, Any], axis: str) -> DriveParams:
    """Build the drive of ``axis`` from a robot config mapping (mm and deg at the boundary).

    Reads ``axes.<axis>`` (``min``, ``max``, ``max_velocity``, ``max_acceleration``,
    ``max_jerk``) for the range and the default quick-stop ramp, then ``drives.common`` and
    ``drives.<axis>`` (the latter wins). Unknown keys are refused.

    Raises:
        DriveConfigError: naming the field and the value that is wrong.
    """
    if axis not in AXIS_NAMES:
        raise DriveConfigError(f"axis = {axis!r} is not one of {' '.join(AXIS_NAMES)}")
    if not isinstance(config, Mapping):
        raise DriveConfigError(f"robot config must be a mapping, got {type(config).__name__}")
    rotary = axis.startswith("th")
    scale = math.pi / 180.0 if rotary else 1e-3
    lo, hi, vmax, amax, jmax = _AXIS_LIMITS[axis]
    axes_cfg = _mapping(config.get("axes", {}), "axes")
    given_axis = _mapping(axes_cfg.get(axis, {}), f"axes.{axis}")
    limits = {"min": lo, "max": hi, "max_velocity": vmax, "max_acceleration": amax,
              "max_jerk": jmax}
    for key, value in given_axis.items():
        if key in limits:
            limits[key] = _number(f"axes.{axis}.{key}", value)
    drives_cfg = _mapping(config.get("drives", {}), "drives")
    for key in drives_cfg:
        if key != "common" and key not in AXIS_NAMES:
            raise DriveConfigError(f"drives.{key}: unknown axis (expected common or "
                                   f"{' '.join(AXIS_NAMES)})")
    values: dict[str, Any] = {**_COMMON, **_AXIS_DEFAULTS[axis]}
    values["quick_stop_deceleration"] = limits["max_acceleration"]
    values["quick_stop_jerk"] = limits["max_jerk"]
    for section in ("common", axis):
        given = _mapping(drives_cfg.get(section, {}), f"drives.{section}")
        for key, value in given.items():
            if key not in _CONFIG_KEYS:
                raise DriveConfigError(f"drives.{section}.{key}: unknown parameter (expected one "
                                       f"of {', '.join(sorted(_CONFIG_KEYS))})")
            if key in ("watchdog_cycles", "quick_stop_option"):
                if isinstance(value, bool) or not isinstance(value, int):
                    raise DriveConfigError(f"drives.{section}.{key} = {value!r} must be an "
                                           "integer")
                values[key] = value
            else:
                values[key] = _number(f"drives.{section}.{key}", value)
    if rotary:
        if "travel_per_rev" in values:
            raise DriveConfigError(f"drives.{axis}.travel_per_rev: a rotary axis takes "
                                   "gear_ratio")
        ratio = values.pop("gear_ratio")
        if ratio <= 0:
            raise DriveConfigError(f"drives.{axis}.gear_ratio = {ratio!r} must be > 0")
    else:
        if "gear_ratio" in values:
            raise DriveConfigError(f"drives.{axis}.gear_ratio: a linear axis takes "
                                   "travel_per_rev [mm]")
        travel = values.pop("travel_per_rev")
        if travel <= 0:
            raise DriveConfigError(f"drives.{axis}.travel_per_rev = {travel!r} mm must be > 0")
        ratio = 2.0 * math.pi / (travel * 1e-3)
    for key in _LOAD_SIDE_KEYS:
        values[key] = values[key] * scale
    speed_bw = values["speed_bandwidth"]
    if "speed_integral_time" not in values:
        values["speed_integral_time"] = 4.0 / (2.0 * math.pi * speed_bw) if speed_bw > 0 else 1.0
    return DriveParams(
        axis=axis, rotary=rotary, ratio=ratio,
        min_position=limits["min"] * scale, max_position=limits["max"] * scale,
        max_velocity=limits["max_velocity"] * scale, **values,
    )


def with_changes(params: DriveParams, **changes: Any) -> DriveParams:
    """A validated copy of ``params`` with some SI fields replaced (tests, benchmarks)."""
    return replace(params, **changes)


def _mapping(value: Any, field_name: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise DriveConfigError(f"{field_name} = {value!r} must be a mapping")
    return value


def _number(field_name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DriveConfigError(f"{field_name} = {value!r} must be a number")
    if not math.isfinite(value):
        raise DriveConfigError(f"{field_name} = {value!r} must be finite")
    return float(value)
