"""From a compiled recipe to the planner: motion program and 2 kHz samples.

:func:`sample_compiled` plays the recipe the way the controller does: when the planning package
offers its interpolator (``agebot_core.planning.Interpolator`` and a motion program), the
program runs through it cycle by cycle; until then (and for the planner's own tests) a direct
reference sampler is used: PTP with ruckig (time-synchronized, from rest to rest, velocity
scaled by the speed fraction) and each CP move along its path with a conservative 1-DoF ruckig
time law under the smallest speed, acceleration and jerk that the feedrate table of
``agebot_core.planning.feedrate`` allows anywhere on it (exact stop at its end, no blends).
Its durations are therefore upper bounds of the interpolator's.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

from agebot_core.errors import PlanningError

if TYPE_CHECKING:
    from agebot_core.checks.preflight import Samples
    from agebot_core.recipe.compiler import CompiledMotion, CompiledRecipe


class SegmentError(PlanningError):
    """The planner refuses one motion; ``path`` is its recipe path."""

    def __init__(self, message: str, path: str) -> None:
        super().__init__(message)
        self.path = path


def _planning() -> Any:
    return importlib.import_module("agebot_core.planning")


def build_program(compiled: CompiledRecipe) -> Any:
    """The planning package's :class:`MotionProgram`, one segment per compiled item.

    Segment ``k`` is ``compiled.items[k]``, so the interpolator's segment index maps back to
    the recipe path. PTP targets are the joints the compiler resolved (ACS, so the elbow
    branch is the one checked); CP targets are MCS X (wrist centre; the program must run with
    ``compiled.params``, whose tool is the recipe's). ``io`` and ``wait`` become
    :class:`IoEvent` markers: ``io`` with ``"spray=on air=on"``, ``wait`` with
    ``"part_present=on timeout=30"``.
    """
    from agebot_core.planning.program import Circ, Dwell, IoEvent, Lin, MotionProgram, Nurbs, Ptp
    from agebot_core.recipe.compiler import CompiledMotion

    segments: list[Any] = []
    for it in compiled.items:
        if isinstance(it, CompiledMotion):
            where = f"{it.path}.{it.kind}"
            try:
                if it.kind == "ptp":
                    segments.append(Ptp(it.target.joints, "ACS", speed=it.speed,
                                        blend=it.blend))
                elif it.kind == "lin":
                    segments.append(Lin(it.target.x, "MCS", speed=it.speed, blend=it.blend))
                elif it.kind == "circ":
                    segments.append(Circ(it.target.x, via=it.via, frame="MCS", speed=it.speed,
                                         blend=it.blend))
                else:
                    segments.append(Nurbs(it.control_points, it.weights, it.knots, it.degree,
                                          it.target.x[3:], "MCS", speed=it.speed,
                                          blend=it.blend))
            except PlanningError as exc:
                raise SegmentError(str(exc), where) from None
        elif it.kind == "dwell":
            segments.append(Dwell(it.duration))
        elif it.kind == "io":
            segments.append(IoEvent("io", " ".join(
                f"{k}={'on' if v is True else 'off' if v is False else v}"
                for k, v in it.signals)))
        else:
            segments.append(IoEvent("wait", f"{it.signal}={'on' if it.state else 'off'} "
                                            f"timeout={it.timeout:g}"))
    return MotionProgram(tuple(segments))


def piece_of(motion: CompiledMotion, params: Any) -> Any:
    """The CP geometry (``agebot_core.planning.paths`` piece) of a lin, circ or nurbs move."""
    from agebot_core.planning import paths

    x0 = motion.start.x_array
    x1 = motion.target.x_array
    try:
        if motion.kind == "lin":
            return paths.line_path(x0, x1, params)
        if motion.kind == "circ":
            assert motion.via is not None
            return paths.circle_through(x0, np.array(motion.via), x1, params)
        if motion.kind == "nurbs":
            return paths.nurbs_path(x0, np.array(motion.control_points),
                                    np.array(motion.weights), np.array(motion.knots),
                                    motion.degree, x1[3:], params)
    except PlanningError as exc:
        raise SegmentError(str(exc), f"{motion.path}.{motion.kind}") from None
    raise AssertionError(motion.kind)


Sampled = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""Joints, velocities, accelerations (n, 7) and wrist angles (n, 3)."""


def _sample_ptp(motion: CompiledMotion, params: Any, dt: float) -> Sampled:
    from ruckig import InputParameter, Result, Ruckig, Synchronization, Trajectory

    start = motion.start.joints_array
    target = motion.target.joints_array
    if np.allclose(start, target, atol=1e-12, rtol=0.0):
        return np.zeros((0, 7)), np.zeros((0, 7)), np.zeros((0, 7)), np.zeros((0, 3))
    otg = Ruckig(7)
    inp = InputParameter(7)
    inp.current_position = start.tolist()
    inp.current_velocity = [0.0] * 7
    inp.current_acceleration = [0.0] * 7
    inp.target_position = target.tolist()
    inp.target_velocity = [0.0] * 7
    inp.target_acceleration = [0.0] * 7
    inp.max_velocity = (params.max_velocity * motion.speed * 0.999).tolist()
    inp.max_acceleration = (params.max_acceleration * 0.999).tolist()
    inp.max_jerk = (params.max_jerk * 0.999).tolist()
    inp.synchronization = Synchronization.Time
    traj = Trajectory(7)
    result = otg.calculate(inp, traj)
    if result not in (Result.Working, Result.Finished):
        raise SegmentError(f"ruckig refuses the move ({result})", f"{motion.path}.ptp")
    n = int(np.ceil(traj.duration / dt))
    pos = np.empty((n, 7))
    vel = np.empty((n, 7))
    acc = np.empty((n, 7))
    for k in range(n):
        p_k, v_k, a_k = traj.at_time(min((k + 1) * dt, traj.duration))
        pos[k], vel[k], acc[k] = p_k, v_k, a_k
    return pos, vel, acc, _wrist_along(pos, motion, params)


def _wrist_along(pos: np.ndarray, motion: CompiledMotion, params: Any) -> np.ndarray:
    """Wrist angles of joint samples by PM forward, warm-started on the straight blend."""
    from agebot_core.kinematics.pm import pm_forward_codes

    w0 = motion.start.x_array[4:]
    w1 = motion.target.x_array[4:]
    f = np.linspace(0.0, 1.0, pos.shape[0])[:, None]
    result = pm_forward_codes(pos[:, 4:], params, w0 + f * (w1 - w0))
    if np.any(result.status):
        raise SegmentError("a sample's wrist lengths have no assembled pose (the PTP passes "
                           "an unreachable wrist orientation)", f"{motion.path}.ptp")
    return np.asarray(result.x_p)


def _sample_cp(motion: CompiledMotion, params: Any, dt: float) -> Sampled:
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    from agebot_core.planning.blend import CompositePath
    from agebot_core.planning.feedrate import build_table

    piece = piece_of(motion, params)
    block = CompositePath([piece], [], [0], [motion.speed])
    try:
        table = build_table(block, params, motion.start.elbow)
    except PlanningError as exc:
        raise SegmentError(str(exc), f"{motion.path}.{motion.kind}") from None
    # a conservative time law: one jerk-limited 1-DoF move of the path parameter under the
    # smallest speed, acceleration and jerk the table allows anywhere on the path
    v_max = float(np.min(table.vel_lim))
    a_max = float(np.min(table.acc_lim))
    j_max = float(np.min(table.jerk_lim))
    if not (v_max > 0 and a_max > 0 and j_max > 0):
        raise SegmentError(f"the path has no feasible feed (speed {v_max:.3g} m/s, acceleration "
                           f"{a_max:.3g} m/s^2, jerk {j_max:.3g} m/s^3)",
                           f"{motion.path}.{motion.kind}")
    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.target_position = [float(table.length)]
    inp.max_velocity = [v_max]
    inp.max_acceleration = [a_max]
    inp.max_jerk = [j_max]
    traj = Trajectory(1)
    if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise SegmentError("ruckig refuses the path's time law", f"{motion.path}.{motion.kind}")
    n = max(1, int(np.ceil(traj.duration / dt)))
    states = np.array([[v[0] for v in traj.at_time(min((k + 1) * dt, traj.duration))]
                       for k in range(n)])
    s, v, a = states.T
    x, q, q1, q2 = table.evaluate_many(np.clip(s, 0.0, table.length))
    vel = q1 * v[:, None]
    acc = q2 * (v * v)[:, None] + q1 * a[:, None]
    return q, vel, acc, x[:, 4:]


def reference_samples(compiled: CompiledRecipe, dt: float) -> list[Samples]:
    """The direct reference sampler (see the module docstring), in one piece."""
    from agebot_core.checks.preflight import Samples
    from agebot_core.recipe.compiler import CompiledMotion

    pos: list[np.ndarray] = []
    vel: list[np.ndarray] = []
    acc: list[np.ndarray] = []
    wrist: list[np.ndarray] = []
    item: list[np.ndarray] = []
    p = compiled.params
    for k, it in enumerate(compiled.items):
        if isinstance(it, CompiledMotion):
            if it.kind == "ptp":
                q, v, a, w = _sample_ptp(it, p, dt)
            else:
                q, v, a, w = _sample_cp(it, p, dt)
        elif it.kind == "dwell":
            n = round(it.duration / dt)
            last = next((b[-1] for b in reversed(pos) if len(b)), compiled.start.joints_array)
            last_w = next((b[-1] for b in reversed(wrist) if len(b)),
                          compiled.start.x_array[4:])
            q, v, a = np.tile(last, (n, 1)), np.zeros((n, 7)), np.zeros((n, 7))
            w = np.tile(last_w, (n, 1))
        else:
            continue
        pos.append(q)
        vel.append(v)
        acc.append(a)
        wrist.append(w)
        item.append(np.full(q.shape[0], k, dtype=int))
    if not pos:
        z = np.zeros((0, 7))
        return [Samples(z, z, z, np.zeros(0, dtype=int), dt, np.zeros((0, 3)))]
    return [Samples(np.concatenate(pos), np.concatenate(vel), np.concatenate(acc),
                    np.concatenate(item), dt, np.concatenate(wrist))]


STALL_TIME = 5.0
"""A motion segment whose setpoints stand still this long means the planner is stuck [s]."""


def interpolator_samples(compiled: CompiledRecipe, dt: float) -> Iterator[Samples]:
    """The recipe's program run through the planning package's interpolator at ``dt``, in
    pieces of whole items (an item's samples come once it ends): a check holds one item's
    samples and the look-ahead's windows, whatever the program's length.

    Raises:
        SegmentError: the planner refuses a segment, fails while running, stalls (no motion
            for :data:`STALL_TIME` inside a motion segment) or overruns a generous budget.
    """
    from agebot_core.checks.preflight import Samples
    from agebot_core.planning import Interpolator, InterpStatus
    from agebot_core.planning.interpolator import SAMPLE_BATCH
    from agebot_core.recipe.compiler import CompiledMotion

    def where(k: int) -> str:
        if 0 <= k < len(compiled.items):
            item = compiled.items[k]
            return f"{item.path}.{item.kind}"
        return ""

    program = build_program(compiled)
    start = compiled.start.joints_array
    ip = Interpolator(compiled.params, dt, start)
    try:
        ip.load(program)
    except PlanningError as exc:
        k = getattr(exc, "segment", None)
        raise SegmentError(str(exc), where(k) if isinstance(k, int) else "") from None
    budget = int((60.0 + 3.0 * sum(_nominal(it) for it in compiled.items)) / dt)
    stall = int(STALL_TIME / dt)
    moving = np.array([isinstance(it, CompiledMotion) for it in compiled.items], dtype=bool)
    pos: list[np.ndarray] = []
    vel: list[np.ndarray] = []
    acc: list[np.ndarray] = []
    seg: list[np.ndarray] = []

    def piece(upto: int | None) -> Samples:
        """The buffered samples of the items before ``upto`` (all when None), taken out."""
        items = np.concatenate(seg)
        cut = items.size if upto is None else int(np.searchsorted(items, upto, "left"))
        whole = [np.concatenate(rows) for rows in (pos, vel, acc)]
        out = Samples(whole[0][:cut], whole[1][:cut], whole[2][:cut], items[:cut], dt)
        for rows, arr in zip((pos, vel, acc, seg), (*whole, items), strict=True):
            rows[:] = [arr[cut:]]
        return out

    still = 0
    cycles = 0
    while cycles < budget:
        out = ip.step_many(min(SAMPLE_BATCH, budget - cycles))
        cycles += out.cycles
        if ip.status == InterpStatus.ERROR:
            raise SegmentError(f"the program fails while running: {ip.error}",
                               where(int(out.segment[-1])))
        kept = out.segment >= 0
        pos.append(out.position[kept])
        vel.append(out.velocity[kept])
        acc.append(out.acceleration[kept])
        seg.append(out.segment[kept])
        standing = moving[seg[-1]] & ~np.any(vel[-1], axis=1)
        if not standing.any():  # the common case
            still = 0
        else:  # count the run of standing cycles one by one
            for segment, stands in zip(seg[-1].tolist(), standing.tolist(), strict=True):
                still = still + 1 if stands else 0
                if still > stall:
                    raise SegmentError(f"the interpolator stands still for {STALL_TIME:g} s "
                                       "in this motion without reaching its end (planner "
                                       "defect)", where(segment))
        if not ip.busy and ip.status == InterpStatus.IDLE:
            break
        first = next((int(b[0]) for b in seg if b.size), None)
        if first is not None and seg[-1].size and int(seg[-1][-1]) > first:
            yield piece(int(seg[-1][-1]))  # the items before the one running now
    else:
        last = next((int(b[-1]) for b in reversed(seg) if b.size), -1)
        raise SegmentError(f"the program does not end within {budget * dt:.0f} s", where(last))
    yield piece(None)


def _nominal(item: Any) -> float:
    """A generous duration guess [s] for the run budget."""
    from agebot_core.recipe.compiler import CompiledMotion

    if isinstance(item, CompiledMotion):
        dist = float(np.linalg.norm(item.target.x_array[:3] - item.start.x_array[:3]))
        speed = item.speed if item.kind != "ptp" else 0.1 * item.speed
        return 2.0 + dist / max(speed, 1e-3)
    return float(getattr(item, "duration", 0.0))


def sample_compiled(compiled: CompiledRecipe, dt: float) -> Iterator[Samples]:
    """2 kHz samples of the recipe in pieces of whole items: the interpolator's
    (:func:`interpolator_samples`) when the planning package has one."""
    try:
        importlib.import_module("agebot_core.planning.interpolator")
    except ImportError:
        return iter(reference_samples(compiled, dt))
    return interpolator_samples(compiled, dt)
