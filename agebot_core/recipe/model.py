"""Pydantic model of a cleaning recipe (mm and deg at the interface; see ``resolve`` for SI).

Every mapping refuses unknown keys, every number must be finite and in range, and every
error names the path, the value and what was expected. The format::

    recipe: degrease-housing          # [a-z0-9_-]+
    description: free text
    units: {length: mm, angle: deg}   # the only accepted units
    tool: {z: 120}                    # TCP on the platform: x, y, z mm, alpha, beta, gamma deg
    defaults: {speed: 50%, cp_speed: 200, blend: 0, elbow: 1}   # optional pcs: <frame>
    points:
      above_wash: {frame: MCS, X: [x, y, z, phi, alpha, beta, gamma]}
      home: {frame: ACS, joints: [d1, th1, th2, th3, l1, l2, l3]}
    steps:
      - ptp: {to: above_wash, speed: 80%}
      - chamber:
          name: washing               # the chamber's PCS becomes the active frame
          dwell: 10                   # s, soak at the end of the chamber's steps
          max_time: 120               # s, longest allowed time in the chamber
          steps:
            - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: 150, blend: 5}
            - io: {spray: on}
            - circ: {via: {frame: PCS, X: [...]}, to: {frame: PCS, X: [...]}, speed: 150}
            - nurbs: {degree: 3, control_points: [[x, y, z], ...], weights: [...], speed: 100}
            - dwell: 5.0              # s
            - repeat: {times: 3, steps: [...]}
            - wait: {signal: chamber_ready, state: on, timeout: 30}
            - io: {spray: off}
            - {dwell: 2, comment: let it drip}
      - ptp: {to: home}

Choices (the compiler relies on them):

- ``X`` of an MCS/PCS target is the TCP pose: position of the tool (the wrist centre when
  no ``tool`` is given) in mm, then ``phi, alpha, beta, gamma`` in deg.
- A PCS target without ``pcs`` uses the active frame: the enclosing chamber's PCS, else
  ``defaults.pcs``; with neither it is refused. The same holds where a local point in PCS
  without ``pcs`` is used by name. Names that are not local points are taught points of the
  store, resolved by the compiler.
- NURBS control points are TCP positions in ``frame``/``pcs`` (default: the active frame,
  else MCS). The first control point is where the path starts; the compiler refuses a gap
  from the current position. Knots default to clamped uniform. Orientation and ``phi``
  interpolate from the start pose to ``end`` (missing angles stay as they are).
- PTP speed is a percent of each axis's maximum (``80%``); CP speed is TCP mm/s
  (0 < v <= 1000, the TCP limit). ``blend`` is the zone radius in mm (0 = exact stop).
- ``io`` sets outputs of the active chamber (:data:`IO_OUTPUTS`); ``wait`` waits for an
  input (:data:`IO_INPUTS`) or fails after ``timeout``.
- Chambers do not nest. A recipe expands (repeats unrolled) to at most
  :data:`MAX_EXPANDED_STEPS` steps.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar, Literal

from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    GetCoreSchemaHandler,
    GetJsonSchemaHandler,
    PlainSerializer,
    Strict,
    Tag,
    ValidationError,
    ValidatorFunctionWrapHandler,
    WithJsonSchema,
    model_validator,
)
from pydantic.json_schema import GenerateJsonSchema, JsonDict, JsonSchemaValue
from pydantic_core import CoreSchema, PydanticCustomError, core_schema

from agebot_core.params import AXIS_NAMES, ROTARY_AXES, X_NAMES
from agebot_core.recipe.errors import RecipeError, issues_from_raw, raw_issues

MAX_LENGTH_MM = 100_000.0
"""Largest |coordinate| of a target or control point [mm]."""
MAX_ANGLE_DEG = 360.0
"""Largest |angle| of a target [deg]."""
MAX_TCP_SPEED_MM_S = 1000.0
"""CP speed limit (the TCP limit of docs/architecture.md "Axis and TCP limits") [mm/s]."""
MAX_BLEND_MM = 500.0
"""Largest blend zone [mm]."""
MAX_DURATION_S = 3600.0
"""Largest dwell, chamber time or wait timeout [s]."""
MAX_REPEAT = 1000
"""Largest repeat count."""
MAX_CONTROL_POINTS = 1000
"""Most NURBS control points in one step."""
MAX_EXPANDED_STEPS = 100_000
"""Most steps of a recipe once every repeat is unrolled."""
MAX_NURBS_DEGREE = 7

IO_OUTPUTS: tuple[str, ...] = ("spray", "rinse", "air", "dryer", "ultrasonic", "gripper")
"""Outputs an ``io`` step may set: on/off, except ``gripper`` (open/close)."""
IO_INPUTS: tuple[str, ...] = ("part_present", "chamber_ready", "gripper_closed")
"""Inputs a ``wait`` step may wait for."""

RECIPE_NAME_PATTERN = r"^[a-z0-9_-]{1,64}$"
POINT_NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"
"""Also the pattern of taught points in the store."""
FRAME_NAME_PATTERN = r"^[A-Za-z0-9_.-]{1,64}$"

STEP_KINDS: tuple[str, ...] = (
    "ptp", "lin", "circ", "nurbs", "dwell", "io", "wait", "repeat", "chamber",
)


def _err(message: str, *, at: tuple[Any, ...] = (), value: Any = None,
         at_key: bool = False) -> PydanticCustomError:
    """An error placed at ``at`` below the current location."""
    return _errs([(at, value, message, at_key)])


def _errs(items: list[tuple[tuple[Any, ...], Any, str, bool]]) -> PydanticCustomError:
    """Several errors at once, each ``(suffix keys, value, message, at_key)``."""
    assert items
    return PydanticCustomError("recipe", items[0][2].replace("{", "(").replace("}", ")"),
                               {"issues": items})


# ---------------------------------------------------------------------------- scalar types

@dataclass(frozen=True)
class _Range:
    """Range check with a unit in the message and in the JSON Schema."""

    unit: str
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    abs_le: float | None = None

    def describe(self) -> str:
        if self.abs_le is not None:
            return f"within -{self.abs_le:g}..{self.abs_le:g} {self.unit}".rstrip()
        parts = []
        if self.gt is not None:
            parts.append(f"> {self.gt:g}")
        if self.ge is not None:
            parts.append(f">= {self.ge:g}")
        if self.le is not None:
            parts.append(f"<= {self.le:g}")
        return f"{' and '.join(parts)} {self.unit}".rstrip()

    def check(self, value: float) -> float:
        ok = ((self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge)
              and (self.le is None or value <= self.le)
              and (self.abs_le is None or abs(value) <= self.abs_le))
        if not ok:
            raise PydanticCustomError("out_of_range", "must be {expected}",
                                      {"expected": self.describe()})
        return value

    def __get_pydantic_core_schema__(self, source: Any,
                                     handler: GetCoreSchemaHandler) -> CoreSchema:
        return core_schema.no_info_after_validator_function(self.check, handler(source))

    def __get_pydantic_json_schema__(self, schema: CoreSchema,
                                     handler: GetJsonSchemaHandler) -> JsonSchemaValue:
        js = handler(schema)
        if self.gt is not None:
            js["exclusiveMinimum"] = self.gt
        if self.ge is not None:
            js["minimum"] = self.ge
        if self.le is not None:
            js["maximum"] = self.le
        if self.abs_le is not None:
            js["minimum"], js["maximum"] = -self.abs_le, self.abs_le
        return js


Number = Annotated[float, Strict(), AllowInfNan(False)]
"""A finite number (int or float, never bool or text)."""
Length = Annotated[Number, _Range("mm", abs_le=MAX_LENGTH_MM)]
Angle = Annotated[Number, _Range("deg", abs_le=MAX_ANGLE_DEG)]
CpSpeed = Annotated[Number, _Range("mm/s", gt=0.0, le=MAX_TCP_SPEED_MM_S),
                    Field(description="TCP speed [mm/s]")]
Blend = Annotated[Number, _Range("mm", ge=0.0, le=MAX_BLEND_MM),
                  Field(description="blend zone radius [mm], 0 = exact stop")]
Dwell = Annotated[Number, _Range("s", ge=0.0, le=MAX_DURATION_S)]
Timeout = Annotated[Number, _Range("s", gt=0.0, le=MAX_DURATION_S)]
Weight = Annotated[Number, _Range("", gt=0.0, le=1e6)]

_PERCENT = re.compile(r"\s*([0-9]+(?:\.[0-9]*)?|\.[0-9]+)\s*%\s*\Z")


def _percent(value: Any) -> float:
    if isinstance(value, str):
        m = _PERCENT.match(value)
        if m:
            pct = float(m.group(1))
            if 0.0 < pct <= 100.0:
                return pct
            raise PydanticCustomError("out_of_range", "must be > 0% and <= 100%")
        raise PydanticCustomError("percent", "must be a percent of the axis maximum, e.g. 50%")
    if isinstance(value, int | float) and not isinstance(value, bool):
        raise PydanticCustomError(
            "percent", "must be a percent with a % sign, e.g. 50% (PTP speed is a share of "
            "each axis's maximum; CP moves take mm/s)")
    raise PydanticCustomError("percent", "must be a percent, e.g. 50%")


Percent = Annotated[
    float,
    BeforeValidator(_percent),
    PlainSerializer(lambda v: f"{v:g}%", return_type=str),
    WithJsonSchema({"type": "string", "pattern": r"^\s*([0-9]+(\.[0-9]*)?|\.[0-9]+)\s*%\s*$",
                    "description": "percent of each axis's maximum, 0 < p <= 100, e.g. 50%"}),
]
"""PTP speed written ``50%``; holds the percent (50.0)."""


def _on_off(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.lower() in ("on", "off"):
        return value.lower() == "on"
    raise PydanticCustomError("on_off", "must be on or off")


OnOff = Annotated[
    bool, BeforeValidator(_on_off),
    WithJsonSchema({"anyOf": [{"type": "boolean"}, {"enum": ["on", "off"]}]}),
]


def _elbow(value: Any) -> int:
    if isinstance(value, int) and not isinstance(value, bool) and value in (1, -1):
        return value
    raise PydanticCustomError("elbow", "must be 1 or -1 (1: sin th2 >= 0)")


Elbow = Annotated[int, BeforeValidator(_elbow),
                  WithJsonSchema({"enum": [1, -1], "description": "elbow branch, 1: sin th2 >= 0"})]


def _int_in(lo: int, hi: int, what: str) -> Callable[[Any], int]:
    def check(value: Any) -> int:
        if isinstance(value, float) and value.is_integer() and lo <= value <= hi:
            return int(value)
        if not isinstance(value, int) or isinstance(value, bool):
            raise PydanticCustomError("int_type", "must be a whole number of {what}",
                                      {"what": what})
        if not lo <= value <= hi:
            raise PydanticCustomError("out_of_range", "must be {lo}..{hi}", {"lo": lo, "hi": hi})
        return value
    return check


Times = Annotated[int, BeforeValidator(_int_in(1, MAX_REPEAT, "times")),
                  WithJsonSchema({"type": "integer", "minimum": 1, "maximum": MAX_REPEAT})]
Degree = Annotated[int, BeforeValidator(_int_in(1, MAX_NURBS_DEGREE, "degree")),
                   WithJsonSchema({"type": "integer", "minimum": 1, "maximum": MAX_NURBS_DEGREE})]


def _name_check(pattern: str, what: str, hint: str) -> Callable[[Any], str]:
    regex = re.compile(pattern)

    def check(value: Any) -> str:
        if not isinstance(value, str):
            raise PydanticCustomError("string_type", "must be a {what} (text)", {"what": what})
        if not regex.fullmatch(value):
            raise PydanticCustomError("name", "must be a {what}: {hint}",
                                      {"what": what, "hint": hint})
        return value
    return check


RecipeName = Annotated[
    str, BeforeValidator(_name_check(RECIPE_NAME_PATTERN, "recipe name",
                                     "1 to 64 of a-z, 0-9, _ and - (lowercase)")),
    WithJsonSchema({"type": "string", "pattern": RECIPE_NAME_PATTERN}),
]
PointName = Annotated[
    str, BeforeValidator(_name_check(POINT_NAME_PATTERN, "point name",
                                     "1 to 64 of A-Z, a-z, 0-9, _, . and -")),
    WithJsonSchema({"type": "string", "pattern": POINT_NAME_PATTERN}),
]
FrameName = Annotated[
    str, BeforeValidator(_name_check(FRAME_NAME_PATTERN, "frame name",
                                     "1 to 64 of A-Z, a-z, 0-9, _, . and -")),
    WithJsonSchema({"type": "string", "pattern": FRAME_NAME_PATTERN}),
]
Text = Annotated[str, Strict(), Field(max_length=2000)]


def _vector_check(names: tuple[str, ...],
                  rotary: tuple[bool, ...]) -> Callable[[tuple[float, ...]], tuple[float, ...]]:
    n = len(names)
    ranges = [_Range("deg", abs_le=MAX_ANGLE_DEG) if r else _Range("mm", abs_le=MAX_LENGTH_MM)
              for r in rotary]

    def check(values: tuple[float, ...]) -> tuple[float, ...]:
        if len(values) != n:
            raise PydanticCustomError(
                "length", "must have {n} values [{names}], got {got}",
                {"n": n, "names": ", ".join(names), "got": len(values)})
        bad = [((i,), v, f"{names[i]} must be {rg.describe()}", False)
               for i, (v, rg) in enumerate(zip(values, ranges, strict=True))
               if abs(v) > (rg.abs_le or math.inf)]
        if bad:
            raise _errs(bad)
        return values
    return check


def _vector_schema(names: tuple[str, ...], rotary: tuple[bool, ...], what: str) -> JsonDict:
    units = ", ".join(f"{nm} [{'deg' if r else 'mm'}]" for nm, r in zip(names, rotary, strict=True))
    return {"type": "array", "items": {"type": "number"}, "minItems": len(names),
            "maxItems": len(names), "description": f"{what}: {units}"}


_POSE_ROTARY = (False, False, False, True, True, True, True)
Joints = Annotated[tuple[Number, ...], AfterValidator(_vector_check(AXIS_NAMES, ROTARY_AXES)),
                   WithJsonSchema(_vector_schema(AXIS_NAMES, ROTARY_AXES, "joint values"))]
"""d1 [mm], th1..th3 [deg], l1..l3 [mm]."""
Pose = Annotated[tuple[Number, ...], AfterValidator(_vector_check(X_NAMES, _POSE_ROTARY)),
                 WithJsonSchema(_vector_schema(X_NAMES, _POSE_ROTARY, "TCP pose"))]
"""x, y, z [mm], phi, alpha, beta, gamma [deg]."""
Point3 = Annotated[tuple[Number, ...],
                   AfterValidator(_vector_check(("x", "y", "z"), (False,) * 3)),
                   WithJsonSchema(_vector_schema(("x", "y", "z"), (False,) * 3,
                                                 "control point"))]
"""x, y, z [mm]."""


# ---------------------------------------------------------------------------- scope

@dataclass
class _Scope:
    """What a target needs to know of where it stands in the recipe."""

    default_pcs: bool
    floating_points: frozenset[str]
    chamber: str | None = None


_SCOPE: ContextVar[_Scope | None] = ContextVar("agebot_recipe_scope", default=None)


def _pcs_available() -> bool:
    scope = _SCOPE.get()
    return scope is None or scope.chamber is not None or scope.default_pcs


_NO_PCS = ("frame PCS needs a PCS frame: put the step in a chamber, give pcs: <frame>, "
           "or set defaults.pcs")


# ---------------------------------------------------------------------------- models

class _Model(BaseModel):
    """Frozen, refuses unknown keys (with a suggestion) and explicit nulls."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False,
                              validate_default=False)

    @model_validator(mode="before")
    @classmethod
    def _known_keys(cls, data: Any) -> Any:
        if not isinstance(data, dict):
            return data
        allowed = list(cls.model_fields)
        items: list[tuple[tuple[Any, ...], Any, str, bool]] = []
        for key, value in data.items():
            if key not in cls.model_fields:
                lower = {a.lower(): a for a in allowed}
                close = difflib.get_close_matches(str(key).lower(), list(lower), n=1, cutoff=0.6)
                hint = f" (did you mean {lower[close[0]]}?)" if close else ""
                items.append(((key,), None, f"unknown key{hint}; expected one of: "
                               f"{', '.join(allowed)}", True))
            elif value is None:
                items.append(((key,), None, "has no value (give one or leave the key out)",
                              False))
        if items:
            raise _errs(items)
        return data


class Units(_Model):
    """Units of the recipe: only mm and deg are accepted."""

    length: Literal["mm"] = "mm"
    angle: Literal["deg"] = "deg"


class Tool(_Model):
    """TCP on the wrist platform: offset in mm and XYZ Euler angles in deg."""

    name: PointName | None = None
    x: Annotated[Number, _Range("mm", abs_le=1000.0)] = 0.0
    y: Annotated[Number, _Range("mm", abs_le=1000.0)] = 0.0
    z: Annotated[Number, _Range("mm", abs_le=1000.0)] = 0.0
    alpha: Annotated[Number, _Range("deg", abs_le=180.0)] = 0.0
    beta: Annotated[Number, _Range("deg", abs_le=180.0)] = 0.0
    gamma: Annotated[Number, _Range("deg", abs_le=180.0)] = 0.0

    def si(self) -> tuple[float, float, float, float, float, float]:
        """``(x, y, z [m], alpha, beta, gamma [rad])``, the order of ``RobotParams.tool``."""
        return (self.x / 1e3, self.y / 1e3, self.z / 1e3, math.radians(self.alpha),
                math.radians(self.beta), math.radians(self.gamma))


class Defaults(_Model):
    """Values a move takes when it does not give its own."""

    speed: Percent = 50.0
    cp_speed: CpSpeed = 200.0
    blend: Blend = 0.0
    elbow: Elbow = 1
    pcs: FrameName | None = None


class JointTarget(_Model):
    """A target in ACS: ``joints`` = d1 [mm], th1..th3 [deg], l1..l3 [mm]."""

    frame: Literal["ACS"]
    joints: Joints
    comment: Text | None = None

    def joints_si(self) -> tuple[float, ...]:
        """Joint vector [m, rad], ACS order."""
        return tuple(math.radians(v) if r else v / 1e3
                     for v, r in zip(self.joints, ROTARY_AXES, strict=True))


class PoseTarget(_Model):
    """A TCP pose in MCS or in a PCS: ``X`` = x, y, z [mm], phi, alpha, beta, gamma [deg]."""

    _check_scope: ClassVar[bool] = True
    frame: Literal["MCS", "PCS"]
    pcs: FrameName | None = Field(default=None, description="PCS frame name (frame PCS only); "
                                 "default: the enclosing chamber, else defaults.pcs")
    X: Pose
    elbow: Elbow | None = None
    comment: Text | None = None

    @model_validator(mode="after")
    def _frame_rules(self) -> PoseTarget:
        if self.pcs is not None and self.frame != "PCS":
            raise _err("pcs is only for frame PCS", at=("pcs",), value=self.pcs)
        if self._check_scope and self.frame == "PCS" and self.pcs is None \
                and not _pcs_available():
            raise _err(_NO_PCS, at=("frame",), value="PCS")
        return self

    def x_si(self) -> tuple[float, ...]:
        """X [m, rad]."""
        return (*(v / 1e3 for v in self.X[:3]), *(math.radians(v) for v in self.X[3:]))


class PosePoint(PoseTarget):
    """A local point in MCS/PCS; a PCS point without ``pcs`` takes the frame where it is used."""

    _check_scope: ClassVar[bool] = False


def _check_point_use(name: str) -> str:
    scope = _SCOPE.get()
    if scope is not None and name in scope.floating_points and not _pcs_available():
        raise PydanticCustomError(
            "recipe", "point {name} is in PCS without pcs: use it inside a chamber, give it "
            "pcs: <frame>, or set defaults.pcs", {"name": name})
    return name


def _point_tag(value: Any) -> str | None:
    if isinstance(value, dict):
        return "ACS target" if value.get("frame") == "ACS" else "pose target"
    if isinstance(value, JointTarget):
        return "ACS target"
    if isinstance(value, PoseTarget):
        return "pose target"
    return None


def _target_tag(value: Any) -> str | None:
    if isinstance(value, str):
        return "point name"
    return _point_tag(value)


Target = Annotated[
    Annotated[PointName, AfterValidator(_check_point_use), Tag("point name")]
    | Annotated[JointTarget, Tag("ACS target")]
    | Annotated[PoseTarget, Tag("pose target")],
    Discriminator(_target_tag, custom_error_type="target",
                  custom_error_message="must be a point name, {frame: ACS, joints: [7 values]} "
                  "or {frame: MCS|PCS, X: [7 values]}"),
]
"""A point name, an ACS target or an MCS/PCS pose."""




PointDef = Annotated[
    Annotated[JointTarget, Tag("ACS target")] | Annotated[PosePoint, Tag("pose target")],
    Discriminator(_point_tag, custom_error_type="point",
                  custom_error_message="must be {frame: ACS, joints: [7 values]} or "
                  "{frame: MCS|PCS, X: [7 values]}"),
]


class Ptp(_Model):
    """Point-to-point move, synchronized over all axes."""

    to: Target
    speed: Percent | None = None
    blend: Blend | None = None


class Lin(_Model):
    """Straight line of the TCP."""

    to: Target
    speed: CpSpeed | None = None
    blend: Blend | None = None


class Circ(_Model):
    """Circular arc of the TCP from the current pose through ``via`` to ``to``."""

    via: Target
    to: Target
    speed: CpSpeed | None = None
    blend: Blend | None = None


class Orientation(_Model):
    """End orientation of a NURBS path [deg]; a missing angle keeps its start value."""

    phi: Angle | None = None
    alpha: Angle | None = None
    beta: Angle | None = None
    gamma: Angle | None = None


class Nurbs(_Model):
    """NURBS path of the TCP: control points [mm] in ``frame``, optional weights and knots."""

    degree: Degree = 3
    control_points: Annotated[tuple[Point3, ...], Field(min_length=2,
                                                        max_length=MAX_CONTROL_POINTS)]
    weights: Annotated[tuple[Weight, ...], Field(max_length=MAX_CONTROL_POINTS)] | None = None
    knots: Annotated[tuple[Annotated[Number, _Range("", abs_le=1e9)], ...],
                     Field(max_length=MAX_CONTROL_POINTS + MAX_NURBS_DEGREE + 1)] | None = None
    frame: Literal["MCS", "PCS"] | None = Field(
        default=None, description="frame of the control points; default: the active PCS, "
        "else MCS")
    pcs: FrameName | None = None
    end: Orientation | None = None
    speed: CpSpeed | None = None
    blend: Blend | None = None

    @model_validator(mode="after")
    def _spline(self) -> Nurbs:
        n, p = len(self.control_points), self.degree
        if n < p + 1:
            raise _err(f"a degree {p} NURBS needs at least {p + 1} control points, got {n}",
                       at=("control_points",), value=list(self.control_points))
        if self.weights is not None and len(self.weights) != n:
            raise _err(f"needs one weight per control point ({n}), got {len(self.weights)}",
                       at=("weights",), value=list(self.weights))
        if self.knots is not None:
            k = self.knots
            if len(k) != n + p + 1:
                raise _err(f"needs n_control + degree + 1 = {n} + {p} + 1 = {n + p + 1} "
                           f"knots, got {len(k)}", at=("knots",), value=list(k))
            for i in range(1, len(k)):
                if k[i] < k[i - 1]:
                    raise _err(f"knots must be non-decreasing: knots[{i}] = {k[i]:g} is below "
                               f"knots[{i - 1}] = {k[i - 1]:g}", at=("knots", i), value=k[i])
            if not k[p] < k[n]:
                raise _err(f"the knot span knots[{p}]..knots[{n}] is empty",
                           at=("knots",), value=list(k))
            start = 0
            for i in range(1, len(k) + 1):
                if i < len(k) and k[i] == k[start]:
                    continue
                mult, v = i - start, k[start]
                inner = k[p] < v < k[n]
                if mult > (p if inner else p + 1):
                    what = f"inner knot {v:g}" if inner else f"knot {v:g}"
                    most = f"degree ({p})" if inner else f"degree + 1 ({p + 1})"
                    raise _err(f"{what} repeats {mult} times; at most {most}",
                               at=("knots", start), value=v)
                start = i
        if self.pcs is not None and self.frame != "PCS":
            raise _err("pcs is only for frame PCS", at=("pcs",), value=self.pcs)
        if self.frame == "PCS" and self.pcs is None and not _pcs_available():
            raise _err(_NO_PCS, at=("frame",), value="PCS")
        return self

    def knots_or_default(self) -> tuple[float, ...]:
        """The knots, or the clamped uniform vector on 0..1 when none are given."""
        if self.knots is not None:
            return self.knots
        n, p = len(self.control_points), self.degree
        inner = tuple(i / (n - p) for i in range(1, n - p))
        return (0.0,) * (p + 1) + inner + (1.0,) * (p + 1)


class Io(_Model):
    """Set outputs of the active chamber: ``{spray: on}``, ``{gripper: close}``."""

    spray: OnOff | None = None
    rinse: OnOff | None = None
    air: OnOff | None = None
    dryer: OnOff | None = None
    ultrasonic: OnOff | None = None
    gripper: Literal["open", "close"] | None = None

    @model_validator(mode="after")
    def _some(self) -> Io:
        if not self.signals():
            raise _err(f"sets no output; expected one or more of: {', '.join(IO_OUTPUTS)}")
        return self

    def signals(self) -> dict[str, bool | str]:
        """The outputs this step sets, in :data:`IO_OUTPUTS` order."""
        return {k: getattr(self, k) for k in IO_OUTPUTS if getattr(self, k) is not None}


class Wait(_Model):
    """Wait until an input has a state; fail after ``timeout`` [s]."""

    signal: Literal["part_present", "chamber_ready", "gripper_closed"]
    state: OnOff = True
    timeout: Timeout = 60.0


class Repeat(_Model):
    """Run ``steps`` ``times`` times."""

    times: Times
    steps: Annotated[list[Step], Field(min_length=1)]


class Chamber(_Model):
    """Steps done in a chamber: its PCS is the active frame; time in it is recorded."""

    name: FrameName
    dwell: Dwell | None = Field(default=None, description="soak time at the end of the "
                               "chamber's steps [s]")
    max_time: Timeout | None = Field(default=None, description="longest allowed time in the "
                                    "chamber [s]")
    steps: list[Step] = Field(default_factory=list)

    @model_validator(mode="wrap")
    @classmethod
    def _enter(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        scope = _SCOPE.get()
        if scope is None or not isinstance(data, dict):
            return handler(data)
        if scope.chamber is not None:
            raise _err(f"chambers do not nest: this one is inside chamber {scope.chamber}")
        name = data.get("name")
        scope.chamber = name if isinstance(name, str) else "?"
        try:
            return handler(data)
        finally:
            scope.chamber = None

    @model_validator(mode="after")
    def _times(self) -> Chamber:
        if self.dwell is not None and self.max_time is not None and self.dwell > self.max_time:
            raise _err(f"dwell = {self.dwell:g} s is longer than max_time = "
                       f"{self.max_time:g} s", at=("dwell",), value=self.dwell)
        return self


_ACTION_SCHEMA: JsonDict = {"oneOf": [{"required": [k]} for k in STEP_KINDS]}


class Step(_Model):
    """One step: exactly one of ``ptp lin circ nurbs dwell io wait repeat chamber``."""

    model_config = ConfigDict(json_schema_extra=_ACTION_SCHEMA)

    ptp: Ptp | None = None
    lin: Lin | None = None
    circ: Circ | None = None
    nurbs: Nurbs | None = None
    dwell: Dwell | None = Field(default=None, description="wait [s], robot still")
    io: Io | None = None
    wait: Wait | None = None
    repeat: Repeat | None = None
    chamber: Chamber | None = None
    comment: Text | None = None

    @model_validator(mode="before")
    @classmethod
    def _one_action(cls, data: Any) -> Any:
        if isinstance(data, dict) and all(k in cls.model_fields for k in data):
            kinds = [k for k in STEP_KINDS if k in data]
            if len(kinds) != 1:
                got = f"got {', '.join(kinds)}" if kinds else "got none"
                raise _err(f"a step needs exactly one of: {', '.join(STEP_KINDS)}; {got}",
                           value=data)
        return data

    @property
    def kind(self) -> str:
        """Which action this step is (``ptp``, ``lin``, ..., ``chamber``)."""
        for k in STEP_KINDS:
            if getattr(self, k) is not None:
                return k
        raise AssertionError("a validated step has an action")

    @property
    def action(self) -> Ptp | Lin | Circ | Nurbs | float | Io | Wait | Repeat | Chamber:
        """The action's body (the dwell is its duration in s)."""
        value = getattr(self, self.kind)
        assert value is not None
        return value


def _expanded(steps: list[Step]) -> int:
    total = 0
    for step in steps:
        if step.repeat is not None:
            total += step.repeat.times * _expanded(step.repeat.steps)
        elif step.chamber is not None:
            total += 1 + _expanded(step.chamber.steps)
        else:
            total += 1
        if total > MAX_EXPANDED_STEPS:
            return total
    return total


class Recipe(_Model):
    """A cleaning recipe. Build it with :func:`validate_recipe` (or the YAML loader)."""

    model_config = ConfigDict(title="AGEBOT cleaning recipe")

    recipe: RecipeName = Field(description="recipe name, [a-z0-9_-]")
    description: Text = ""
    units: Units = Field(default_factory=Units)
    tool: Tool | None = None
    defaults: Defaults = Field(default_factory=Defaults)
    points: dict[PointName, PointDef] = Field(default_factory=dict)
    steps: Annotated[list[Step], Field(min_length=1)]

    @model_validator(mode="wrap")
    @classmethod
    def _scoped(cls, data: Any, handler: ValidatorFunctionWrapHandler) -> Any:
        if not isinstance(data, dict) or _SCOPE.get() is not None:
            return handler(data)
        defaults = data.get("defaults")
        has_pcs = isinstance(defaults, dict) and isinstance(defaults.get("pcs"), str)
        points = data.get("points")
        floating = frozenset(
            name for name, p in points.items()
            if isinstance(name, str) and isinstance(p, dict) and p.get("frame") == "PCS"
            and p.get("pcs") is None
        ) if isinstance(points, dict) else frozenset()
        token = _SCOPE.set(_Scope(default_pcs=has_pcs, floating_points=floating))
        try:
            return handler(data)
        finally:
            _SCOPE.reset(token)

    @model_validator(mode="after")
    def _size(self) -> Recipe:
        n = _expanded(self.steps)
        if n > MAX_EXPANDED_STEPS:
            raise _err(f"expands to more than {MAX_EXPANDED_STEPS} steps once repeats are "
                       "unrolled", at=("steps",))
        return self


Repeat.model_rebuild()
Chamber.model_rebuild()
Step.model_rebuild()
Recipe.model_rebuild()


def validate_recipe(data: Any, source: str = "<recipe>") -> Recipe:
    """Validate recipe data (mappings, lists, numbers, text: e.g. parsed JSON).

    Raises:
        RecipeError: listing every issue with its path, value and expectation.
    """
    try:
        return Recipe.model_validate(data)
    except ValidationError as exc:
        raise RecipeError(issues_from_raw(raw_issues(exc, data)), source) from None


class _NoNullSchema(GenerateJsonSchema):
    """Optional keys may be left out but never be null (the model refuses null)."""

    def nullable_schema(self, schema: core_schema.NullableSchema) -> JsonSchemaValue:
        return self.generate_inner(schema["schema"])

    def default_schema(self, schema: core_schema.WithDefaultSchema) -> JsonSchemaValue:
        js = super().default_schema(schema)
        if js.get("default", ...) is None:
            del js["default"]
        return js


def recipe_json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of a recipe, for editors and ``recipes/schema.json``."""
    schema = Recipe.model_json_schema(schema_generator=_NoNullSchema)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}
