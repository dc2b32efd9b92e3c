"""Pre-flight check of a recipe: everything that must hold before the robot moves.

:func:`check_recipe` compiles the recipe (:mod:`agebot_core.recipe.compiler`), samples the
whole program at 2 kHz exactly as the interpolator will run it, and checks:

1. every target is reachable on a consistent elbow branch (the message says ``unreachable``);
2. every sample of every motion is inside the joint ranges and PM strokes, below the velocity,
   acceleration and jerk limits, and away from the wrist's singularities
   (:mod:`agebot_core.checks.limits`);
3. no body of the robot touches a chamber's walls or floor or a station
   (:mod:`agebot_core.checks.collision`);
4. the programmed CP speeds are reached (a warning names the segments where the feedrate
   cannot reach them), and each chamber's time stays within its ``max_time``.

The report (:class:`CheckReport`) lists errors and warnings with the recipe path and, when the
recipe came from YAML text, the line and column; it estimates the cycle time in total and per
chamber (a ``wait`` counts as 0 s), and holds the TCP path for previews (``path_mm``, decimated).
:meth:`CheckReport.as_dict` is what the API sends.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agebot_core.checks.collision import DEFAULT_RADII, CollisionModel, RobotRadii
from agebot_core.checks.limits import check_trajectory
from agebot_core.errors import AgebotError
from agebot_core.frames import Cell
from agebot_core.kinematics.geometry import link_points
from agebot_core.kinematics.pm import pm_forward_codes
from agebot_core.params import DEFAULT_PARAMS, RobotParams
from agebot_core.recipe.compiler import (
    CompiledMotion,
    CompiledRecipe,
    CompileError,
    TaughtPoint,
    compile_recipe,
)
from agebot_core.recipe.errors import RecipeError, RecipeIssue
from agebot_core.recipe.model import Recipe

DT = 0.0005
"""Sample period of the check [s] (the interpolator's 2 kHz)."""
PATH_POINTS = 3000
"""Most points of the preview path ``path_mm``."""
SPEED_SHORTFALL = 0.9
"""A CP segment whose TCP peaks below this share of its programmed speed gets a warning."""
CLEARANCE_WARNING = 0.01
"""A body closer than this to an obstacle gets a warning [m]."""
CLEARANCE_MEASURED = 0.2
"""Clearances up to this are measured for ``min_clearance_mm`` [m] (beyond: reported None)."""
SPEED_MIN_LENGTH = 0.01
"""CP moves shorter than this (TCP path) [m] get no speed warning (e.g. a reorientation)."""


class _Located(Protocol):
    """What the check needs of a loaded recipe (``server.recipes.LoadedRecipe``)."""

    @property
    def recipe(self) -> Recipe: ...

    @property
    def source(self) -> str: ...

    def position(self, path: str) -> tuple[int, int] | None: ...


@dataclass(frozen=True)
class CheckIssue:
    """One error or warning of the check."""

    path: str
    """Recipe path, e.g. ``steps[9].chamber.steps[2].lin.to`` ("" for the whole recipe)."""
    line: int | None
    column: int | None
    message: str
    value: str | None = None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready ``{path, line, column, value, message}``."""
        return {"path": self.path, "line": self.line, "column": self.column,
                "value": self.value, "message": self.message}

    def text(self, source: str, severity: str) -> str:
        """``source:line:col: error: path: message``."""
        where = source
        if self.line is not None:
            where += f":{self.line}"
            if self.column is not None:
                where += f":{self.column}"
        what = self.path
        if self.value is not None:
            what = f"{what} = {self.value}" if what else self.value
        return f"{where}: {severity}: {what + ': ' if what else ''}{self.message}"


@dataclass
class CheckReport:
    """Result of :func:`check_recipe`; see the module docstring."""

    recipe: str
    source: str
    errors: list[CheckIssue] = field(default_factory=list)
    warnings: list[CheckIssue] = field(default_factory=list)
    cycle_time_s: float | None = None
    """Estimated cycle time [s] (waits count 0 s); None when the recipe did not compile."""
    chambers: dict[str, float] = field(default_factory=dict)
    """Time in each chamber [s]."""
    path_mm: list[list[float]] = field(default_factory=list)
    """TCP path in MCS [mm], decimated to at most :data:`PATH_POINTS` points."""
    motions: int = 0
    samples: int = 0
    """2 kHz samples checked."""
    min_clearance_mm: float | None = None
    """Smallest distance of any body to any obstacle over the whole recipe [mm] (None: more
    than :data:`CLEARANCE_MEASURED` everywhere)."""
    limit_violations: int = 0
    """Number of (motion, kind, axis) limit violations found."""

    @property
    def ok(self) -> bool:
        """True when there is no error (warnings allowed)."""
        return not self.errors

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready report (mm, s), the API's ``check`` payload."""
        return {
            "ok": self.ok,
            "recipe": self.recipe,
            "source": self.source,
            "errors": [e.as_dict() for e in self.errors],
            "warnings": [w.as_dict() for w in self.warnings],
            "cycle_time_s": self.cycle_time_s,
            "chambers": dict(self.chambers),
            "path_mm": self.path_mm,
            "motions": self.motions,
            "samples": self.samples,
            "min_clearance_mm": self.min_clearance_mm,
            "limit_violations": self.limit_violations,
            "units": {"length": "mm", "time": "s"},
        }

    def text(self) -> str:
        """Readable report: one line per issue, then a summary."""
        lines = [e.text(self.source, "error") for e in self.errors]
        lines += [w.text(self.source, "warning") for w in self.warnings]
        verdict = "check passed" if self.ok else "check FAILED"
        head = (f"{self.source}: {verdict}: {len(self.errors)} error(s), "
                f"{len(self.warnings)} warning(s)")
        lines.append(head)
        if self.cycle_time_s is not None:
            per = ", ".join(f"{k} {v:.1f} s" for k, v in self.chambers.items())
            lines.append(f"  estimated cycle time {self.cycle_time_s:.1f} s"
                         + (f" ({per})" if per else ""))
            clear = ("" if self.min_clearance_mm is None
                     else f", smallest clearance {self.min_clearance_mm:.0f} mm")
            lines.append(f"  {self.motions} motions, {self.samples} samples at 2 kHz checked"
                         + clear)
        return "\n".join(lines)

    @classmethod
    def from_recipe_error(cls, error: RecipeError, recipe: str = "") -> CheckReport:
        """A failed report from a loader or model error (its issues keep their lines)."""
        return cls(recipe=recipe, source=error.source,
                   errors=[CheckIssue(i["path"], i["line"], i["column"], i["message"],
                                      i["value"]) for i in error.errors])


@dataclass(frozen=True)
class Samples:
    """A program sampled every ``dt``: joints and their derivatives, and which item runs."""

    position: np.ndarray
    """(n, 7) [m, rad]."""
    velocity: np.ndarray
    acceleration: np.ndarray
    item: np.ndarray
    """(n,) index into ``CompiledRecipe.items`` of the item each sample belongs to."""
    dt: float = DT
    wrist: np.ndarray | None = None
    """(n, 3) ``[alpha, beta, gamma]`` [rad] if the sampler knows them (else PM forward)."""


Sampler = Callable[[CompiledRecipe, float], Iterable[Samples]]
"""Samples a compiled recipe at the given period, in pieces of whole items, in order (the
default runs the interpolator)."""


def sample_program(compiled: CompiledRecipe, dt: float = DT) -> Iterator[Samples]:
    """Run the recipe's motion program through the interpolator, in pieces of whole items.

    Raises:
        AgebotError: when the planner refuses a segment (the message names it).
    """
    from agebot_core.recipe._program import sample_compiled

    return sample_compiled(compiled, dt)


def _position(located: _Located | None, path: str) -> tuple[int | None, int | None]:
    if located is None:
        return None, None
    pos = located.position(path)
    return (None, None) if pos is None else pos


def _issue(located: _Located | None, path: str, message: str,
           value: str | None = None) -> CheckIssue:
    line, col = _position(located, path)
    return CheckIssue(path, line, col, message, value)


def _from_recipe_issue(located: _Located | None, issue: RecipeIssue) -> CheckIssue:
    line, col = issue["line"], issue["column"]
    if line is None:
        line, col = _position(located, issue["path"])
    return CheckIssue(issue["path"], line, col, issue["message"], issue["value"])


def _decimate(points: np.ndarray, most: int) -> np.ndarray:
    if points.shape[0] <= most:
        return points
    idx = np.unique(np.linspace(0, points.shape[0] - 1, most).round().astype(int))
    return points[idx]


def _motion_path(motion: CompiledMotion) -> str:
    return f"{motion.path}.{motion.kind}"


def check_recipe(recipe: _Located | Recipe, params: RobotParams = DEFAULT_PARAMS,
                 cell: Cell | None = None,
                 points: Mapping[str, TaughtPoint | Mapping[str, Any]] | None = None,
                 start_joints: Sequence[float] | None = None, *,
                 radii: RobotRadii = DEFAULT_RADII, solid_stations: bool = False,
                 sampler: Sampler | None = None, dt: float = DT) -> CheckReport:
    """Pre-flight check of a recipe (see the module docstring).

    Args:
        recipe: a loaded recipe (``server.recipes.LoadedRecipe``: gives line numbers) or a
            validated :class:`Recipe`.
        params: robot parameters (the recipe's tool replaces ``params.tool``).
        cell: the cell; required.
        points: taught points by name (``{frame, pcs, values (mm, deg), elbow}``).
        start_joints: where the robot starts [m, rad] (the compiler's default if None).
        radii: capsule radii of the collision model.
        solid_stations: model stations as solid blocks.
        sampler: replaces the interpolator run (tests).
        dt: sample period [s].

    Returns:
        The report; ``report.ok`` is False when anything would stop or harm the robot.
    """
    if cell is None:
        raise ValueError("cell is required: the check needs the chambers and frames")
    located: _Located | None = None if isinstance(recipe, Recipe) else recipe
    model: Recipe = recipe if isinstance(recipe, Recipe) else recipe.recipe
    source = "<recipe>" if located is None else located.source
    report = CheckReport(recipe=model.recipe, source=source)
    try:
        compiled = compile_recipe(model, cell, params, points, start_joints)
    except CompileError as exc:
        report.errors = [_from_recipe_issue(located, i) for i in exc.errors]
        return report
    report.warnings += [_from_recipe_issue(located, i) for i in compiled.warnings]
    report.motions = len(compiled.motions)
    collision = CollisionModel.for_cell(cell, compiled.params, radii, solid_stations=solid_stations)
    checker = _SampleCheck(report, compiled, collision, located)
    try:
        for piece in (sampler or sample_program)(compiled, dt):
            checker.piece(piece)
    except AgebotError as exc:
        path = getattr(exc, "path", "") or ""
        report.errors.append(_issue(located, path, f"the planner refuses the program: {exc}"))
        return report
    checker.finish(dt)
    return report


class _SampleCheck:
    """The checks of a recipe's samples, piece by piece (each piece whole items): limits,
    contacts and speed per motion, durations, the decimated TCP path."""

    def __init__(self, report: CheckReport, compiled: CompiledRecipe, model: CollisionModel,
                 located: _Located | None) -> None:
        self.report = report
        self.compiled = compiled
        self.model = model
        self.located = located
        self.counts = np.zeros(len(compiled.items), dtype=np.int64)
        self.min_clear = math.inf
        self.path: list[np.ndarray] = []
        """TCP samples every ``stride``-th (at most ``2 * PATH_POINTS`` kept)."""
        self.stride = 1
        self.seen = 0

    def _keep_path(self, tcp: np.ndarray) -> None:
        first = (-self.seen) % self.stride
        self.path.append(tcp[first::self.stride])
        self.seen += tcp.shape[0]
        if sum(p.shape[0] for p in self.path) > 2 * PATH_POINTS:
            kept = np.concatenate(self.path)[::2]
            self.path, self.stride = [kept], self.stride * 2

    def piece(self, samples: Samples) -> None:
        """Check the items of one piece."""
        report, compiled, located = self.report, self.compiled, self.located
        p = compiled.params
        n = samples.position.shape[0]
        report.samples += int(n)
        self.counts += np.bincount(samples.item[samples.item >= 0],
                                   minlength=len(compiled.items))[: len(compiled.items)]
        if n == 0:
            return
        self._check_piece(samples, p, report, compiled, located)

    def finish(self, dt: float) -> None:
        """Durations, chambers and what spans the whole program."""
        report, compiled, located = self.report, self.compiled, self.located
        durations = (self.counts * dt).tolist()
        for k, item in enumerate(compiled.items):
            if (not isinstance(item, CompiledMotion) and item.kind == "dwell"
                    and self.counts[k] == 0):
                durations[k] = item.duration  # a sampler that does not play dwells
        durations = [float(d) for d in durations]
        report.cycle_time_s = float(sum(durations))
        report.chambers = {k: float(v) for k, v in compiled.chamber_times(durations).items()}
        for span in compiled.chambers:
            took = float(sum(durations[span.first: span.last + 1]))
            if span.max_time is not None and took > span.max_time:
                report.errors.append(_issue(
                    located, f"{span.path}.chamber.max_time",
                    f"chamber {span.name} takes {took:.1f} s, longer than max_time = "
                    f"{span.max_time:g} s", f"{span.max_time:g}"))
        if self.path:
            tcp = np.concatenate(self.path)
            report.path_mm = (_decimate(tcp, PATH_POINTS) * 1e3).round(2).tolist()
        if math.isfinite(self.min_clear):
            report.min_clearance_mm = round(self.min_clear * 1e3, 1)
        _dedupe(report)

    def _check_piece(self, samples: Samples, p: RobotParams, report: CheckReport,
                     compiled: CompiledRecipe, located: _Located | None) -> None:
        if samples.wrist is not None:
            wrist = np.asarray(samples.wrist, dtype=float)
            bad_fk = np.zeros(0, dtype=int)
        else:
            wrist_fk = pm_forward_codes(samples.position[:, 4:], p)
            wrist = wrist_fk.x_p
            bad_fk = np.flatnonzero(wrist_fk.status != 0)
        lp = link_points(samples.position, p, wrist=wrist)
        tool = np.asarray(p.tool[:3])
        tcp = lp.wrist + np.einsum("nij,j->ni", lp.platform_rotation, tool)
        self._keep_path(tcp)
        model = self.model
        item_of = samples.item
        order = np.argsort(item_of, kind="stable")
        bounds = np.searchsorted(item_of[order], np.arange(len(compiled.items) + 1))
        for k, item in enumerate(compiled.items):
            idx = order[bounds[k]: bounds[k + 1]]
            if idx.size == 0 or not isinstance(item, CompiledMotion):
                continue
            where = _motion_path(item)
            if np.intersect1d(idx, bad_fk).size:
                report.errors.append(_issue(located, where, "unreachable: the wrist lengths of a "
                                            "sample have no assembled pose"))
            for v in check_trajectory(samples.position[idx], samples.dt, p,
                                      samples.velocity[idx], samples.acceleration[idx],
                                      wrist[idx]):
                report.limit_violations += 1
                t_in = v.sample * samples.dt
                report.errors.append(_issue(located, where, f"{v.message} at t = {t_in:.3f} s "
                                            f"into the {item.kind} ({v.samples} samples)"))
            contacts = model.contacts(samples.position[idx], wrist[idx],
                                      threshold=CLEARANCE_MEASURED)
            for c in contacts:
                self.min_clear = min(self.min_clear, c.clearance)
                if c.clearance >= CLEARANCE_WARNING:
                    continue
                at_sample = c.first_sample if c.clearance < 0 else c.sample
                t_in = at_sample * samples.dt
                at = tcp[idx[at_sample]] * 1e3
                where_tcp = f"TCP at ({at[0]:.0f}, {at[1]:.0f}, {at[2]:.0f}) mm"
                if c.clearance < 0:
                    report.errors.append(_issue(located, where,
                                                f"{c.message()} at t = {t_in:.3f} s into "
                                                f"the {item.kind} ({where_tcp})"))
                else:
                    report.warnings.append(_issue(located, where, f"{c.message()} ({where_tcp})"))
            seg = tcp[idx]
            steps = np.linalg.norm(np.diff(seg, axis=0), axis=1) if idx.size > 2 else np.zeros(0)
            if item.kind != "ptp" and float(np.sum(steps)) > SPEED_MIN_LENGTH:
                speed = float(np.max(steps)) / samples.dt
                if speed < SPEED_SHORTFALL * item.speed:
                    report.warnings.append(_issue(
                        located, f"{where}.speed",
                        f"the TCP peaks at {speed * 1e3:.0f} mm/s, below the programmed "
                        f"{item.speed * 1e3:.0f} mm/s (the feedrate cannot reach it here: short "
                        "segment, curvature, axis limits or a blend)", f"{item.speed * 1e3:g}"))


def _dedupe(report: CheckReport) -> None:
    """Repeats run the same step many times: keep the first report of each (path, kind)."""
    for name in ("errors", "warnings"):
        seen: set[tuple[str, str]] = set()
        kept: list[CheckIssue] = []
        for issue in getattr(report, name):
            key = (issue.path, re.sub(r"-?[0-9][0-9.]*", "#", issue.message))
            if key in seen:
                continue
            seen.add(key)
            kept.append(issue)
        setattr(report, name, kept)


__all__ = [
    "CLEARANCE_WARNING",
    "DT",
    "PATH_POINTS",
    "CheckIssue",
    "CheckReport",
    "Sampler",
    "Samples",
    "check_recipe",
    "sample_program",
]
