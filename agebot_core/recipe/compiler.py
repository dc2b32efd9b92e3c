"""Compile a recipe for the interpolator: targets to MCS and joints, events, chamber spans.

Pure. Input: a :class:`~agebot_core.recipe.model.Recipe` (or its
:class:`~agebot_core.recipe.resolve.ResolvedRecipe`), the cell, the robot parameters, the taught
points of the store (passed in, never read here) and the joints the robot starts from.

Output: a :class:`CompiledRecipe`, a flat sequence (repeats unrolled) of

- :class:`CompiledMotion`: a PTP, LIN, CIRC or NURBS move with its start and target as
  :class:`Waypoint` (X in MCS and joints, elbow branch), speed and blend in SI;
- :class:`CompiledEvent`: a dwell, an output change (``io``) or a wait for an input;

plus one :class:`ChamberSpan` per chamber block (which items it holds, its ``max_time``).
:meth:`CompiledRecipe.program` turns it into the planning package's motion program, and
:meth:`CompiledRecipe.chamber_times` adds up the time of each chamber from item durations.

Conventions (see ``model.py``): ``X`` of an MCS/PCS target of the recipe is the TCP pose (the
position of the recipe's ``tool``); it is converted here to the robot's X, whose position is
the wrist centre. Taught points of the store hold the robot's X as taught (wrist centre; the
teach verb saves forward kinematics), so they are not shifted by the recipe's tool. The first
NURBS control point must be the TCP position where the path starts (within
:data:`NURBS_START_TOLERANCE`).

Every problem is collected and raised at the end as one :class:`CompileError` naming the recipe
path of each (``steps[9].chamber.steps[1].lin.to``): unknown chambers, frames and points,
unreachable targets (the message says ``unreachable``), targets outside a joint range, an
elbow change inside a CP move, a NURBS that does not start where the robot is.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agebot_core.errors import AgebotError, KinematicsError
from agebot_core.frames import Cell, Frame, x_from_mcs, x_to_mcs
from agebot_core.kinematics import elbow_of, forward_kinematics, inverse_kinematics
from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.sm import sm_end_rotation_xp
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS, ROTARY_AXES, RobotParams
from agebot_core.recipe.errors import RecipeError, RecipeIssue
from agebot_core.recipe.model import Recipe
from agebot_core.recipe.resolve import (
    Action,
    ChamberBlock,
    CircMotion,
    DwellAction,
    FlatAction,
    Goal,
    IoAction,
    JointGoal,
    LinMotion,
    NurbsMotion,
    PoseGoal,
    PtpMotion,
    RepeatBlock,
    ResolvedRecipe,
    TaughtGoal,
    WaitAction,
    resolve_recipe,
)
from agebot_core.units import joints_to_display, x_from_display

NURBS_START_TOLERANCE = 1e-3
"""Largest gap between the first NURBS control point and the TCP where it starts [m]."""


class CompileError(RecipeError):
    """The recipe cannot be compiled; ``errors`` lists each problem with its recipe path."""


@dataclass(frozen=True)
class TaughtPoint:
    """A point of the store as the compiler takes it (display units, like the store)."""

    frame: str
    """``ACS``, ``MCS`` or ``PCS``."""
    values: tuple[float, ...]
    """7 values: joints (mm, deg) in ACS, else the robot's X (mm, deg)."""
    pcs: str | None = None
    elbow: int | None = None

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any]) -> TaughtPoint:
        """From ``{frame, pcs, values, elbow}`` (the store's point dict)."""
        values = tuple(float(v) for v in data.get("values", ()))
        elbow = data.get("elbow")
        return cls(str(data.get("frame", "")), values, data.get("pcs"),
                   None if elbow is None else int(elbow))


@dataclass(frozen=True)
class Waypoint:
    """A pose of the robot: X in MCS (wrist centre) and the joints that reach it."""

    x: tuple[float, ...]
    """x, y, z [m] of the wrist centre, phi, alpha, beta, gamma [rad], in MCS."""
    joints: tuple[float, ...]
    """d1 [m], th1..th3 [rad], l1..l3 [m]."""
    elbow: int
    point: str | None = None
    """Name of the point it came from, if any."""

    @property
    def x_array(self) -> np.ndarray:
        """X as an array (7,)."""
        return np.array(self.x)

    @property
    def joints_array(self) -> np.ndarray:
        """Joints as an array (7,)."""
        return np.array(self.joints)


@dataclass(frozen=True)
class CompiledMotion:
    """One move, fully resolved in MCS and SI."""

    path: str
    """Recipe path of the step, e.g. ``steps[9].chamber.steps[2]``."""
    kind: str
    """``ptp``, ``lin``, ``circ`` or ``nurbs``."""
    chamber: str | None
    iteration: tuple[int, ...]
    start: Waypoint
    target: Waypoint
    speed: float
    """PTP: fraction (0, 1] of each axis's maximum; CP: TCP speed [m/s]."""
    blend: float
    """Zone radius [m]; 0 is an exact stop."""
    via: tuple[float, float, float] | None = None
    """CIRC: the TCP point the arc passes [m, MCS]."""
    control_points: tuple[tuple[float, float, float], ...] = ()
    """NURBS: TCP control points in MCS [m]; the first one is the start's TCP."""
    weights: tuple[float, ...] = ()
    knots: tuple[float, ...] = ()
    degree: int = 0


@dataclass(frozen=True)
class CompiledEvent:
    """A dwell, an output change or a wait, in execution order between the moves."""

    path: str
    kind: str
    """``dwell``, ``io`` or ``wait``."""
    chamber: str | None
    iteration: tuple[int, ...]
    duration: float = 0.0
    """Dwell [s]."""
    signals: tuple[tuple[str, bool | str], ...] = ()
    """io: the outputs set."""
    signal: str | None = None
    """wait: the input waited for."""
    state: bool = True
    timeout: float = 0.0
    """wait: fail after this long [s]."""
    chamber_dwell: bool = False
    """The soak dwell at the end of a chamber block."""


CompiledItem = CompiledMotion | CompiledEvent


@dataclass(frozen=True)
class ChamberSpan:
    """One pass through a chamber block: items ``first .. last`` (inclusive)."""

    name: str
    path: str
    first: int
    last: int
    """Index of the last item (``first - 1`` for an empty block)."""
    max_time: float | None
    """[s]."""


@dataclass(frozen=True)
class CompiledRecipe:
    """A recipe ready for planning; see the module docstring."""

    name: str
    params: RobotParams
    """The robot parameters with the recipe's tool."""
    start: Waypoint
    items: tuple[CompiledItem, ...]
    chambers: tuple[ChamberSpan, ...]
    warnings: tuple[RecipeIssue, ...] = field(default=())

    @property
    def motions(self) -> tuple[CompiledMotion, ...]:
        """The moves only."""
        return tuple(i for i in self.items if isinstance(i, CompiledMotion))

    @property
    def end(self) -> Waypoint:
        """Where the robot stands at the end."""
        motions = self.motions
        return motions[-1].target if motions else self.start

    def chamber_times(self, durations: Sequence[float]) -> dict[str, float]:
        """Time [s] spent in each chamber (summed over its blocks) from per-item durations."""
        out: dict[str, float] = {}
        for span in self.chambers:
            total = float(sum(durations[span.first: span.last + 1]))
            out[span.name] = out.get(span.name, 0.0) + total
        return out

    def program(self) -> Any:
        """The planning package's motion program of this recipe.

        Each segment carries the item's index in ``items`` as its tag, so that the
        interpolator's progress can be mapped back to recipe paths.
        """
        from agebot_core.recipe._program import build_program

        return build_program(self)


# ---------------------------------------------------------------------------------- helpers


def _es_rotation(phi: float) -> np.ndarray:
    return np.array(sm_end_rotation_xp(np.array(phi), ARRAY), dtype=float).reshape(3, 3)


def tcp_offset(x: np.ndarray, p: RobotParams) -> np.ndarray:
    """Vector from the wrist centre to the TCP in MCS [m] for X ``x`` (7,)."""
    tool = np.asarray(p.tool[:3], dtype=float)
    if not np.any(tool):
        return np.zeros(3)
    r_w = Rotation.from_euler("XYZ", np.asarray(x[4:7], dtype=float)).as_matrix()
    return np.asarray(_es_rotation(float(x[3])) @ r_w @ tool)


def x_from_tcp(x_tcp: np.ndarray, p: RobotParams) -> np.ndarray:
    """The robot's X (wrist centre) from a TCP-X ``[tcp xyz, phi, alpha, beta, gamma]``."""
    x = np.asarray(x_tcp, dtype=float).copy()
    x[:3] -= tcp_offset(x, p)
    return x


def tcp_of(x: np.ndarray, p: RobotParams) -> np.ndarray:
    """TCP position in MCS [m] of the robot's X."""
    return np.asarray(x[:3], dtype=float) + tcp_offset(np.asarray(x, dtype=float), p)


def _mm(v: Sequence[float] | np.ndarray) -> str:
    return "(" + ", ".join(f"{1e3 * float(c):.1f}" for c in v) + ") mm"


def _joints_text(joints: np.ndarray) -> str:
    shown = joints_to_display(joints)
    return "[" + ", ".join(f"{v:.1f}" for v in shown) + "] (mm, deg)"


class _Compiler:
    def __init__(self, resolved: ResolvedRecipe, cell: Cell, params: RobotParams,
                 points: Mapping[str, TaughtPoint | Mapping[str, Any]],
                 start_joints: Sequence[float]) -> None:
        self.resolved = resolved
        self.cell = cell
        tool = resolved.tool
        self.p = params.with_tool(tool) if tool is not None else params
        self.points = {name: pt if isinstance(pt, TaughtPoint) else TaughtPoint.from_mapping(pt)
                       for name, pt in points.items()}
        self.errors: list[RecipeIssue] = []
        self.warnings: list[RecipeIssue] = []
        self._seen: set[tuple[str, str]] = set()
        self.start = self._start(start_joints)

    def issue(self, path: str, message: str, value: str | None = None,
              warning: bool = False) -> None:
        key = (path, message)
        if key in self._seen:  # repeats unroll: one report per place in the text
            return
        self._seen.add(key)
        target = self.warnings if warning else self.errors
        target.append(RecipeIssue(path=path, line=None, column=None, value=value,
                                  message=message))

    def _start(self, start_joints: Sequence[float]) -> Waypoint:
        theta = np.asarray(start_joints, dtype=float).reshape(-1)
        if theta.shape != (7,) or not np.all(np.isfinite(theta)):
            raise CompileError([RecipeIssue(
                path="", line=None, column=None, value=None,
                message=f"start joints = {list(theta)} must be 7 finite numbers [m, rad]")])
        try:
            x = forward_kinematics(theta, self.p)
        except KinematicsError as exc:
            raise CompileError([RecipeIssue(path="", line=None, column=None, value=None,
                                            message=f"start joints: {exc}")]) from None
        return Waypoint(tuple(x.tolist()), tuple(theta.tolist()), elbow_of(theta))

    # -- frames and goals ----------------------------------------------------------------
    def frame(self, name: str, path: str) -> Frame | None:
        if name == "MCS":
            return None
        frame = self.cell.frames.get(name)
        if frame is None:
            self.issue(path, f"pcs = {name!r} is not a frame of the cell (known: "
                       f"{', '.join(sorted(self.cell.frames))})", repr(name))
        return frame

    def _ik(self, x: np.ndarray, elbow: int, path: str, what: str) -> np.ndarray | None:
        try:
            return inverse_kinematics(x, self.p, elbow)
        except KinematicsError as exc:
            text = str(exc)
            if "unreachable" not in text and exc.status != 5:  # singular wrist
                text = f"unreachable: {text}"
            self.issue(path, f"{what}: {text}")
            return None

    def waypoint(self, goal: Goal, path: str, current: Waypoint) -> Waypoint | None:
        """Resolve a goal; None (with an issue) when it cannot be reached."""
        if isinstance(goal, JointGoal):
            return self._joint_waypoint(np.array(goal.joints), path, goal.point)
        if isinstance(goal, PoseGoal):
            frame = self.frame(goal.frame, path) if goal.frame != "MCS" else None
            if goal.frame != "MCS" and frame is None:
                return None
            x_tcp = np.array(goal.X)
            if frame is not None:
                x_tcp = x_to_mcs(x_tcp, frame)
            x = x_from_tcp(x_tcp, self.p)
            what = f"point {goal.point}" if goal.point else "target"
            theta = self._ik(x, goal.elbow, path, what)
            if theta is None:
                return None
            return Waypoint(tuple(x.tolist()), tuple(theta.tolist()), goal.elbow, goal.point)
        assert isinstance(goal, TaughtGoal)
        return self._taught(goal, path)

    def _joint_waypoint(self, theta: np.ndarray, path: str, point: str | None) -> Waypoint | None:
        what = f"point {point}" if point else "target"
        lo, hi = self.p.min_position, self.p.max_position
        for i, name in enumerate(AXIS_NAMES):
            if not lo[i] - 1e-12 <= theta[i] <= hi[i] + 1e-12:
                scale = 180.0 / math.pi if ROTARY_AXES[i] else 1000.0
                unit = "deg" if ROTARY_AXES[i] else "mm"
                self.issue(path, f"{what}: {name} = {theta[i] * scale:.1f} {unit} is outside "
                           f"{lo[i] * scale:.4g}..{hi[i] * scale:.4g} {unit}")
                return None
        try:
            x = forward_kinematics(theta, self.p)
        except KinematicsError as exc:
            self.issue(path, f"{what}: unreachable: {exc}")
            return None
        return Waypoint(tuple(x.tolist()), tuple(theta.tolist()), elbow_of(theta), point)

    def _taught(self, goal: TaughtGoal, path: str) -> Waypoint | None:
        pt = self.points.get(goal.point)
        if pt is None:
            local = sorted(self.points)
            hint = f" (taught points: {', '.join(local[:20])})" if local else \
                " (the store has no taught points)"
            self.issue(path, f"point {goal.point!r} is neither a point of the recipe nor a "
                       f"taught point{hint}", repr(goal.point))
            return None
        if len(pt.values) != 7 or not all(math.isfinite(v) for v in pt.values):
            self.issue(path, f"taught point {goal.point!r} has values {list(pt.values)}; "
                       "expected 7 finite numbers")
            return None
        if pt.frame == "ACS":
            theta = np.array([v / (180.0 / math.pi) if ROTARY_AXES[i] else v / 1000.0
                              for i, v in enumerate(pt.values)])
            return self._joint_waypoint(theta, path, goal.point)
        if pt.frame not in ("MCS", "PCS"):
            self.issue(path, f"taught point {goal.point!r} has frame {pt.frame!r}; expected "
                       "ACS, MCS or PCS")
            return None
        x = x_from_display(list(pt.values))
        if pt.frame == "PCS":
            name = pt.pcs or goal.active_pcs
            if name is None:
                self.issue(path, f"taught point {goal.point!r} is in PCS without a frame and "
                           "no chamber or defaults.pcs gives one")
                return None
            frame = self.frame(name, path)
            if frame is None:
                return None
            x = x_to_mcs(x, frame)
        elbow = pt.elbow if pt.elbow in (1, -1) else goal.elbow
        theta_ik = self._ik(x, int(elbow), path, f"taught point {goal.point}")
        if theta_ik is None:
            return None
        return Waypoint(tuple(x.tolist()), tuple(theta_ik.tolist()), int(elbow), goal.point)

    # -- actions -------------------------------------------------------------------------
    def compile(self) -> CompiledRecipe:
        items: list[CompiledItem] = []
        chambers: list[ChamberSpan] = []
        blocks = _chamber_blocks(self.resolved)
        span_key: tuple[str, tuple[int, ...]] | None = None
        span_first = 0
        current = self.start
        for flat in self.resolved.flat():
            block = blocks.get(flat.action.path) if flat.chamber is not None else None
            key = None if block is None else (block[1], flat.iteration[:block[0]])
            if key != span_key:
                if span_key is not None:
                    chambers.append(self._span(span_key[0], span_first, len(items) - 1))
                span_key, span_first = key, len(items)
                if key is not None:
                    self._check_chamber(str(flat.chamber), key[0])
            item, current = self.action(flat, current)
            items.append(item)
        if span_key is not None:
            chambers.append(self._span(span_key[0], span_first, len(items) - 1))
        if self.errors:
            raise CompileError(self.errors, self.resolved.name)
        return CompiledRecipe(self.resolved.name, self.p, self.start, tuple(items),
                              tuple(chambers), tuple(self.warnings))

    def _span(self, block_path: str, first: int, last: int) -> ChamberSpan:
        name, max_time = _block_info(self.resolved, block_path)
        return ChamberSpan(name, block_path, first, last, max_time)

    def _check_chamber(self, name: str, block_path: str) -> None:
        place = self.cell.places.get(name)
        path = f"{block_path}.chamber.name"
        if place is None:
            chambers = [n for n, pl in self.cell.places.items() if pl.kind == "chamber"]
            self.issue(path, f"chamber {name!r} is not a chamber of the cell (chambers: "
                       f"{', '.join(chambers)})", repr(name))
        elif place.kind != "chamber":
            self.issue(path, f"{name!r} is a {place.kind}, not a chamber", repr(name))

    def action(self, flat: FlatAction, current: Waypoint) -> tuple[CompiledItem, Waypoint]:
        a = flat.action
        ch, it = flat.chamber, flat.iteration
        if isinstance(a, DwellAction):
            return CompiledEvent(a.path, "dwell", ch, it, duration=a.duration,
                                 chamber_dwell=flat.chamber_dwell), current
        if isinstance(a, IoAction):
            if ch is None:
                wet = [s for s, _ in a.signals if s in ("spray", "rinse", "ultrasonic")]
                if wet:
                    self.issue(f"{a.path}.io", f"{', '.join(wet)} set outside a chamber block",
                               warning=True)
            return CompiledEvent(a.path, "io", ch, it, signals=a.signals), current
        if isinstance(a, WaitAction):
            return CompiledEvent(a.path, "wait", ch, it, signal=a.signal, state=a.state,
                                 timeout=a.timeout), current
        if isinstance(a, PtpMotion):
            target = self.waypoint(a.target, f"{a.path}.ptp.to", current)
            motion = CompiledMotion(a.path, "ptp", ch, it, current, target or current, a.speed,
                                    a.blend)
            return motion, target or current
        if isinstance(a, LinMotion):
            target = self.waypoint(a.target, f"{a.path}.lin.to", current)
            if target is not None:
                target = self._same_branch(target, current, f"{a.path}.lin.to", "lin")
            motion = CompiledMotion(a.path, "lin", ch, it, current, target or current, a.speed,
                                    a.blend)
            return motion, target or current
        if isinstance(a, CircMotion):
            via = self.waypoint(a.via, f"{a.path}.circ.via", current)
            target = self.waypoint(a.target, f"{a.path}.circ.to", current)
            if target is not None:
                target = self._same_branch(target, current, f"{a.path}.circ.to", "circ")
            via_tcp = tuple(tcp_of(via.x_array, self.p).tolist()) if via is not None else None
            motion = CompiledMotion(a.path, "circ", ch, it, current, target or current, a.speed,
                                    a.blend, via=via_tcp)
            return motion, target or current
        assert isinstance(a, NurbsMotion)
        return self._nurbs(a, ch, it, current)

    def _same_branch(self, target: Waypoint, current: Waypoint, path: str,
                     kind: str) -> Waypoint | None:
        if target.elbow == current.elbow:
            return target
        # a pose target resolved on the other branch: try the start's branch first
        theta = self._ik(target.x_array, current.elbow, path,
                         f"target on the start's elbow {current.elbow:+d}")
        if theta is None:
            return None
        self.issue(path, f"elbow = {target.elbow:+d} of the target differs from the elbow "
                   f"{current.elbow:+d} where the {kind} starts; a {kind} keeps its branch, "
                   "so the target is taken on the start's branch (use a ptp to change it)",
                   warning=True)
        return Waypoint(target.x, tuple(theta.tolist()), current.elbow, target.point)

    def _nurbs(self, a: NurbsMotion, ch: str | None, it: tuple[int, ...],
               current: Waypoint) -> tuple[CompiledItem, Waypoint]:
        path = f"{a.path}.nurbs"
        frame = self.frame(a.frame, f"{path}.pcs") if a.frame != "MCS" else None
        pts = np.array(a.control_points, dtype=float)
        start_x = current.x_array
        start_tcp = tcp_of(start_x, self.p)
        if a.frame != "MCS" and frame is None:
            return CompiledMotion(a.path, "nurbs", ch, it, current, current, a.speed,
                                  a.blend), current
        if frame is not None:
            r_f = frame.matrix[:3, :3]
            pts = np.asarray(frame.origin) + pts @ r_f.T
            start_local = x_from_mcs(np.concatenate([start_tcp, start_x[3:]]), frame)
        else:
            start_local = np.concatenate([start_tcp, start_x[3:]])
        gap = float(np.linalg.norm(pts[0] - start_tcp))
        if gap > NURBS_START_TOLERANCE:
            shown = pts[0] if frame is None else np.array(a.control_points[0])
            self.issue(f"{path}.control_points[0]",
                       f"the NURBS starts at {_mm(shown)} in {a.frame}, {gap * 1e3:.1f} mm from "
                       f"where the robot is ({_mm(start_local[:3])} in {a.frame}); the first "
                       "control point must be the start of the path (move there first)")
        end_local = np.array([v if v is not None else float(start_local[3 + k])
                              for k, v in enumerate(a.end)])
        end_tcp_x = np.concatenate([np.array(a.control_points[-1], dtype=float), end_local])
        if frame is not None:
            end_tcp_x = x_to_mcs(end_tcp_x, frame)
        else:
            end_tcp_x = np.concatenate([pts[-1], end_local])
        x_end = x_from_tcp(end_tcp_x, self.p)
        theta = self._ik(x_end, current.elbow, f"{path}.control_points[{len(pts) - 1}]",
                         "end of the NURBS")
        target = current if theta is None else Waypoint(tuple(x_end.tolist()),
                                                        tuple(theta.tolist()), current.elbow)
        pts[0] = start_tcp
        motion = CompiledMotion(a.path, "nurbs", ch, it, current, target, a.speed, a.blend,
                                control_points=tuple(tuple(p) for p in pts.tolist()),
                                weights=tuple(a.weights), knots=tuple(a.knots), degree=a.degree)
        return motion, target


def _chamber_blocks(resolved: ResolvedRecipe) -> dict[str, tuple[int, str]]:
    """Path of every leaf inside a chamber -> (repeats around the block, the block's path)."""
    out: dict[str, tuple[int, str]] = {}

    def walk(actions: tuple[Action, ...], block: tuple[int, str] | None, depth: int) -> None:
        for a in actions:
            if isinstance(a, ChamberBlock):
                here = (depth, a.path)
                out[f"{a.path}.dwell"] = here
                walk(a.steps, here, depth)
            elif isinstance(a, RepeatBlock):
                walk(a.steps, block, depth + 1)
            elif block is not None:
                out[a.path] = block
    walk(resolved.steps, None, 0)
    return out


def _block_info(resolved: ResolvedRecipe, block_path: str) -> tuple[str, float | None]:
    """Name and ``max_time`` of the chamber block at ``block_path``."""
    todo = list(resolved.steps)
    while todo:
        a = todo.pop()
        if isinstance(a, ChamberBlock):
            if a.path == block_path:
                return a.name, a.max_time
            todo.extend(a.steps)
        elif isinstance(a, RepeatBlock):
            todo.extend(a.steps)
    raise AssertionError(f"no chamber block at {block_path}")


def compile_recipe(recipe: Recipe | ResolvedRecipe, cell: Cell,
                   params: RobotParams = DEFAULT_PARAMS,
                   points: Mapping[str, TaughtPoint | Mapping[str, Any]] | None = None,
                   start_joints: Sequence[float] | None = None) -> CompiledRecipe:
    """Compile a recipe; see the module docstring.

    Args:
        recipe: the validated recipe, or its resolution.
        cell: places and PCS frames.
        params: robot parameters (the recipe's ``tool`` replaces ``params.tool``).
        points: taught points by name (``TaughtPoint`` or the store's ``{frame, pcs, values,
            elbow}`` dicts, values in mm/deg).
        start_joints: where the robot stands [m, rad]; :data:`DEFAULT_START` if None.

    Raises:
        CompileError: listing every problem with its recipe path (no line numbers: the
            pre-flight check adds them from the text).
    """
    resolved = recipe if isinstance(recipe, ResolvedRecipe) else resolve_recipe(recipe)
    start = DEFAULT_START if start_joints is None else start_joints
    try:
        return _Compiler(resolved, cell, params, points or {}, start).compile()
    except CompileError:
        raise
    except AgebotError as exc:  # a bad cell or parameter set: still name it
        raise CompileError([RecipeIssue(path="", line=None, column=None, value=None,
                                        message=str(exc))], resolved.name) from None


DEFAULT_START: tuple[float, ...] = (0.6, 0.0, math.radians(60.0), math.radians(30.0),
                                    0.063639, 0.063639, 0.063639)
"""Parked pose used when no start joints are given: over the load station, arm high [m, rad]."""


__all__ = [
    "DEFAULT_START",
    "NURBS_START_TOLERANCE",
    "ChamberSpan",
    "CompileError",
    "CompiledEvent",
    "CompiledItem",
    "CompiledMotion",
    "CompiledRecipe",
    "TaughtPoint",
    "Waypoint",
    "compile_recipe",
    "tcp_of",
    "tcp_offset",
    "x_from_tcp",
]
