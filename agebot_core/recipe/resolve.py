"""Resolve a validated recipe into SI actions for the compiler (no cell, no store needed).

Defaults are applied, local points are inlined, PCS frames are named, and units are SI:
targets in m and rad, PTP speed as a fraction of each axis's maximum, CP speed in m/s,
blend in m, durations in s. Taught points (names that are not local) stay by name in a
:class:`TaughtGoal`, with the frame and elbow that apply where they are used. Each action
carries the recipe ``path`` of its step (e.g. ``steps[2].chamber.steps[0]``) so that later
checks can report where a problem is.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from agebot_core.recipe.errors import format_path
from agebot_core.recipe.model import (
    Chamber,
    Circ,
    Io,
    JointTarget,
    Lin,
    Nurbs,
    PoseTarget,
    Ptp,
    Recipe,
    Repeat,
    Step,
    Wait,
)


@dataclass(frozen=True)
class JointGoal:
    """A target in ACS."""

    joints: tuple[float, ...]
    """d1 [m], th1..th3 [rad], l1..l3 [m]."""
    point: str | None = None
    """Name of the local point it came from."""


@dataclass(frozen=True)
class PoseGoal:
    """A TCP pose in MCS (``frame == "MCS"``) or in the PCS named ``frame``."""

    X: tuple[float, ...]
    """x, y, z [m], phi, alpha, beta, gamma [rad] of the TCP."""
    frame: str
    elbow: int
    """+1 (sin th2 >= 0) or -1."""
    point: str | None = None


@dataclass(frozen=True)
class TaughtGoal:
    """A point from the store, resolved by the compiler."""

    point: str
    active_pcs: str | None
    """The PCS active where it is used (enclosing chamber, else ``defaults.pcs``)."""
    elbow: int
    """Elbow to use when the stored point gives none."""


Goal = JointGoal | PoseGoal | TaughtGoal


@dataclass(frozen=True)
class PtpMotion:
    """Synchronized PTP move."""

    path: str
    target: Goal
    speed: float
    """Fraction (0, 1] of each axis's maximum velocity."""
    blend: float
    """Zone radius [m]; 0 is an exact stop."""


@dataclass(frozen=True)
class LinMotion:
    """Straight TCP line."""

    path: str
    target: Goal
    speed: float
    """TCP speed [m/s]."""
    blend: float
    """[m]."""


@dataclass(frozen=True)
class CircMotion:
    """TCP arc through ``via`` to ``target``."""

    path: str
    via: Goal
    target: Goal
    speed: float
    """[m/s]."""
    blend: float
    """[m]."""


@dataclass(frozen=True)
class NurbsMotion:
    """NURBS path of the TCP position; orientation goes from the start pose to ``end``."""

    path: str
    degree: int
    control_points: tuple[tuple[float, float, float], ...]
    """[m] in ``frame``; the first one is the start of the path."""
    frame: str
    """``"MCS"`` or a PCS name."""
    weights: tuple[float, ...]
    knots: tuple[float, ...]
    """n + degree + 1 non-decreasing values (clamped uniform by default)."""
    end: tuple[float | None, float | None, float | None, float | None]
    """phi, alpha, beta, gamma [rad] at the end; ``None`` keeps the start value."""
    speed: float
    """[m/s]."""
    blend: float
    """[m]."""


@dataclass(frozen=True)
class DwellAction:
    """The robot stands still."""

    path: str
    duration: float
    """[s]."""


@dataclass(frozen=True)
class IoAction:
    """Set outputs (of ``chamber`` when inside one)."""

    path: str
    signals: tuple[tuple[str, bool | str], ...]
    chamber: str | None


@dataclass(frozen=True)
class WaitAction:
    """Wait for an input; fail after ``timeout``."""

    path: str
    signal: str
    state: bool
    timeout: float
    """[s]."""
    chamber: str | None


@dataclass(frozen=True)
class RepeatBlock:
    """``steps`` run ``times`` times."""

    path: str
    times: int
    steps: tuple[Action, ...]


@dataclass(frozen=True)
class ChamberBlock:
    """Steps in a chamber; the time from its first to its last action is the chamber time."""

    path: str
    name: str
    steps: tuple[Action, ...]
    dwell: float
    """Soak at the end of the steps [s] (0 when none)."""
    max_time: float | None
    """Longest allowed time in the chamber [s]."""


Motion = PtpMotion | LinMotion | CircMotion | NurbsMotion
Action = Motion | DwellAction | IoAction | WaitAction | RepeatBlock | ChamberBlock


@dataclass(frozen=True)
class ResolvedRecipe:
    """A recipe in SI with every default applied."""

    name: str
    description: str
    tool: tuple[float, float, float, float, float, float] | None
    """TCP on the platform (x, y, z [m], alpha, beta, gamma [rad]), ``None``: platform centre."""
    steps: tuple[Action, ...]

    def flat(self) -> Iterator[FlatAction]:
        """Every leaf action in execution order, repeats unrolled."""
        yield from flatten(self.steps)

    def taught_points(self) -> tuple[str, ...]:
        """Names the store must provide, in order of first use."""
        seen: dict[str, None] = {}
        for item in self.flat():
            for goal in _goals(item.action):
                if isinstance(goal, TaughtGoal):
                    seen.setdefault(goal.point)
        return tuple(seen)

    def frames(self) -> tuple[str, ...]:
        """PCS frames (and chambers) the cell must provide, in order of first use."""
        seen: dict[str, None] = {}

        def walk(actions: tuple[Action, ...]) -> None:
            for a in actions:
                if isinstance(a, ChamberBlock):
                    seen.setdefault(a.name)
                    walk(a.steps)
                elif isinstance(a, RepeatBlock):
                    walk(a.steps)
                else:
                    for goal in _goals(a):
                        if isinstance(goal, PoseGoal) and goal.frame != "MCS":
                            seen.setdefault(goal.frame)
                    if isinstance(a, NurbsMotion) and a.frame != "MCS":
                        seen.setdefault(a.frame)
        walk(self.steps)
        return tuple(seen)


@dataclass(frozen=True)
class FlatAction:
    """A leaf action with where it runs."""

    action: Motion | DwellAction | IoAction | WaitAction
    chamber: str | None
    """Enclosing chamber, if any."""
    iteration: tuple[int, ...]
    """Index of each enclosing repeat's pass, outermost first."""
    chamber_dwell: bool = False
    """True for the soak dwell a chamber adds after its steps."""


def _goals(action: object) -> tuple[Goal, ...]:
    if isinstance(action, PtpMotion | LinMotion):
        return (action.target,)
    if isinstance(action, CircMotion):
        return (action.via, action.target)
    return ()


def flatten(actions: tuple[Action, ...], chamber: str | None = None,
            iteration: tuple[int, ...] = ()) -> Iterator[FlatAction]:
    """Unroll repeats and chambers into leaf actions (a chamber's soak becomes a dwell)."""
    for a in actions:
        if isinstance(a, RepeatBlock):
            for i in range(a.times):
                yield from flatten(a.steps, chamber, (*iteration, i))
        elif isinstance(a, ChamberBlock):
            yield from flatten(a.steps, a.name, iteration)
            if a.dwell > 0:
                yield FlatAction(DwellAction(f"{a.path}.dwell", a.dwell), a.name, iteration,
                                 chamber_dwell=True)
        else:
            yield FlatAction(a, chamber, iteration)


def _rad(value: float | None) -> float | None:
    return None if value is None else math.radians(value)


class _Resolver:
    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        self.defaults = recipe.defaults

    def active_pcs(self, chamber: str | None) -> str | None:
        return chamber if chamber is not None else self.defaults.pcs

    def goal(self, target: str | JointTarget | PoseTarget, chamber: str | None) -> Goal:
        name: str | None = None
        if isinstance(target, str):
            local = self.recipe.points.get(target)
            if local is None:
                return TaughtGoal(target, self.active_pcs(chamber), self.defaults.elbow)
            name, target = target, local
        if isinstance(target, JointTarget):
            return JointGoal(target.joints_si(), name)
        frame = "MCS" if target.frame == "MCS" else (target.pcs or self.active_pcs(chamber))
        assert frame is not None, "the model refuses a PCS target without a frame"
        elbow = target.elbow if target.elbow is not None else self.defaults.elbow
        return PoseGoal(target.x_si(), frame, elbow, name)

    def blend(self, value: float | None) -> float:
        return (self.defaults.blend if value is None else value) / 1e3

    def cp_speed(self, value: float | None) -> float:
        return (self.defaults.cp_speed if value is None else value) / 1e3

    def steps(self, steps: list[Step], keys: tuple[str | int, ...],
              chamber: str | None) -> tuple[Action, ...]:
        return tuple(self.step(s, (*keys, i), chamber) for i, s in enumerate(steps))

    def step(self, step: Step, keys: tuple[str | int, ...], chamber: str | None) -> Action:
        path = format_path(keys)
        body = step.action
        kind = step.kind
        if isinstance(body, Ptp):
            speed = self.defaults.speed if body.speed is None else body.speed
            return PtpMotion(path, self.goal(body.to, chamber), speed / 100.0,
                             self.blend(body.blend))
        if isinstance(body, Lin):
            return LinMotion(path, self.goal(body.to, chamber), self.cp_speed(body.speed),
                             self.blend(body.blend))
        if isinstance(body, Circ):
            return CircMotion(path, self.goal(body.via, chamber), self.goal(body.to, chamber),
                              self.cp_speed(body.speed), self.blend(body.blend))
        if isinstance(body, Nurbs):
            frame = "MCS" if body.frame == "MCS" else (
                body.pcs or self.active_pcs(chamber) or "MCS")
            end = body.end
            end_rad: tuple[float | None, float | None, float | None, float | None] = (
                (None, None, None, None) if end is None else
                (_rad(end.phi), _rad(end.alpha), _rad(end.beta), _rad(end.gamma)))
            return NurbsMotion(
                path, body.degree,
                tuple((p[0] / 1e3, p[1] / 1e3, p[2] / 1e3) for p in body.control_points),
                frame,
                body.weights if body.weights is not None else (1.0,) * len(body.control_points),
                body.knots_or_default(), end_rad,
                self.cp_speed(body.speed), self.blend(body.blend))
        if isinstance(body, Io):
            return IoAction(path, tuple(body.signals().items()), chamber)
        if isinstance(body, Wait):
            return WaitAction(path, body.signal, body.state, body.timeout, chamber)
        if isinstance(body, Repeat):
            return RepeatBlock(path, body.times,
                               self.steps(body.steps, (*keys, "repeat", "steps"), chamber))
        if isinstance(body, Chamber):
            return ChamberBlock(path, body.name,
                                self.steps(body.steps, (*keys, "chamber", "steps"), body.name),
                                body.dwell or 0.0, body.max_time)
        assert kind == "dwell" and isinstance(body, float)
        return DwellAction(path, body)


def resolve_recipe(recipe: Recipe) -> ResolvedRecipe:
    """Apply defaults, inline local points, name frames and convert to SI."""
    r = _Resolver(recipe)
    return ResolvedRecipe(
        name=recipe.recipe,
        description=recipe.description,
        tool=recipe.tool.si() if recipe.tool is not None else None,
        steps=r.steps(recipe.steps, ("steps",), None),
    )
