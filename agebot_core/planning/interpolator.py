"""The 2 kHz interpolator: a queue of motion blocks sampled into ACS setpoints.

:meth:`Interpolator.load` compiles a :class:`~agebot_core.planning.program.MotionProgram`
before anything moves: every target is resolved (PCS -> MCS -> IK), every CP block (CP
segments joined by blends) is sampled and checked along its whole path, so bad input is
refused with a :class:`~agebot_core.errors.PlanningError` naming the field and the value.
Then :meth:`Interpolator.step` is called once per cycle and returns a :class:`Setpoint`; it
never raises: problems show in :attr:`Interpolator.status`.

- PTP blocks are planned with ruckig when they start, from the actual state; a PTP with a
  blend into a CP segment flies into it (arrives with the path's velocity).
- CP blocks run a :class:`~agebot_core.planning.feedrate.FeedrateGenerator`; the joints come
  from the IK of the path pose at ``s(t)`` (elbow kept), their rates from the path table.
- Override (0..1), pause/resume and a controlled stop act on the running motion with the jerk
  limited: along the path for CP, by a ruckig re-plan (override) or a synchronized ruckig
  brake (pause, stop) for PTP. E-stop brakes every axis as fast as its limits allow (stop
  category 1: the caller then disables the drives).
- A ``wait`` marker (``IoEvent("wait", ...)``) is an exact stop: fired when reached, it holds
  the motion with standstill setpoints while :attr:`Interpolator.hold_at_waits` is set, until
  the caller's :meth:`Interpolator.release_wait` (the interpolator reads no input itself).
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum

import numpy as np

from agebot_core.errors import PlanningError
from agebot_core.frames import Frame, x_to_mcs
from agebot_core.kinematics import elbow_of, forward_kinematics
from agebot_core.kinematics.robot import _all_finite, _ik_array, _ik_scalar
from agebot_core.params import DEFAULT_PARAMS, RobotParams
from agebot_core.planning.blend import CompositePath
from agebot_core.planning.feedrate import (
    DEFAULT_MARGINS,
    FeedMargins,
    FeedrateGenerator,
    FeedStatus,
    PathTable,
)
from agebot_core.planning.lookahead import SPAN, Window, WindowPlan
from agebot_core.planning.paths import (
    Piece,
    circle_by_centre,
    circle_through,
    line_path,
    nurbs_path,
    split_at,
)
from agebot_core.planning.program import (
    Circ,
    Dwell,
    IoEvent,
    Lin,
    MotionProgram,
    Nurbs,
    Ptp,
    Segment,
)
from agebot_core.planning.ptp import (
    PtpTrajectory,
    jog_velocity,
    plan_ptp,
    plan_velocity,
    resolve_target,
)


class InterpStatus(IntEnum):
    """What the interpolator is doing (result code of :meth:`Interpolator.step`)."""

    IDLE = 0
    """Nothing to do; holding the last position."""
    MOVING = 1
    PAUSED = 2
    """Held on the path by :meth:`Interpolator.pause` (or override 0); resumable."""
    STOPPING = 3
    """Controlled stop in progress; the queue is dropped once still."""
    ESTOP = 4
    """E-stop ramp in progress or done; :meth:`Interpolator.reset` clears it."""
    ERROR = 5
    """A block could not be executed at run time; holding. See ``error``."""
    JOGGING = 6


@dataclass(frozen=True)
class Setpoint:
    """ACS setpoint of one cycle."""

    position: np.ndarray
    """[m, rad], (7,)."""
    velocity: np.ndarray
    """[m/s, rad/s], (7,)."""
    acceleration: np.ndarray
    """[m/s^2, rad/s^2], (7,)."""
    status: InterpStatus
    segment: int
    """Program segment being executed (-1 when none)."""

    @classmethod
    def _of(cls, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
            status: InterpStatus, segment: int) -> Setpoint:
        """The same as the constructor without its per-field ``object.__setattr__`` (~2 us)."""
        sp = _new_object(cls)
        d = sp.__dict__
        d["position"] = position
        d["velocity"] = velocity
        d["acceleration"] = acceleration
        d["status"] = status
        d["segment"] = segment
        return sp


_new_object = object.__new__

SAMPLE_BATCH = 240
"""Cycles that the offline samplers (:func:`sample_program`, the pre-flight check) ask of
:meth:`Interpolator.step_many` at a time."""
BATCH_MIN_CYCLES = 16
"""Fewest cycles that :meth:`Interpolator.step_many` evaluates as one batch. The batch's
path table and IK cost about 310 us whatever their length, then 16 us a cycle (the feed),
against 37 us a cycle one by one (recipe-like test program): even from about 15 cycles."""


@dataclass(frozen=True)
class SetpointBatch:
    """ACS setpoints of consecutive cycles (:meth:`Interpolator.step_many`)."""

    position: np.ndarray
    """[m, rad], (m, 7)."""
    velocity: np.ndarray
    """[m/s, rad/s], (m, 7)."""
    acceleration: np.ndarray
    """[m/s^2, rad/s^2], (m, 7)."""
    status: np.ndarray
    """:class:`InterpStatus` after each cycle, (m,)."""
    segment: np.ndarray
    """Program segment of each cycle (-1 when none), (m,)."""

    @property
    def cycles(self) -> int:
        """Number of cycles ``m``."""
        return int(self.segment.shape[0])


@dataclass(frozen=True)
class Progress:
    """Where the program is."""

    segment: int
    """Index of the segment being executed (-1 when idle)."""
    fraction: float
    """Done part of that segment, 0..1."""
    remaining_time: float
    """Estimate of the time to the end of the queue at the current override [s]."""


@dataclass(frozen=True)
class FiredEvent:
    """An :class:`IoEvent` the motion has passed."""

    segment: int
    event: IoEvent
    time: float
    """Interpolator time [s] of the cycle it was passed in."""


# -- compiled blocks -----------------------------------------------------------------------------


@dataclass(eq=False)
class _PtpBlock:
    segment: int
    target: np.ndarray
    speed: float
    synchronization: str
    nominal: float
    fly: _CpBlock | None = None
    traj: PtpTrajectory | None = None
    t: float = 0.0
    planned_override: float = -1.0
    braking: bool = False


@dataclass(eq=False)
class _CpBlock:
    segment: int
    path: CompositePath
    plan: WindowPlan
    first: Window | None
    """Window 0 (None until it is planned: by the window source when the block starts)."""
    q_start: np.ndarray
    """Joints at the block's start [m, rad]."""
    segments: list[int]
    nominal: float
    """Estimated duration at 100 % [s]."""
    events: list[tuple[float, int, IoEvent]] = field(default_factory=list)
    entry_s: float = 0.0
    entry_v: float = 0.0
    window: Window | None = None
    """The window the feed runs in (None before the block starts)."""
    failed: str = ""
    """Why the next window could not be planned (the feed then comes to rest at the end of
    the one it runs in)."""
    gen: FeedrateGenerator | None = None
    fixed_segment: int | None = None
    """The segment of a block of one piece (no blend): no per-cycle look-up."""

    @property
    def table(self) -> PathTable:
        """The feed table of the window the feed runs in (window 0 before the start)."""
        window = self.window or self.first
        assert window is not None
        return window.table

    @property
    def offset(self) -> float:
        """Block parameter of the running table's ``s = 0`` [m]."""
        return self.window.offset if self.window is not None else 0.0

    @property
    def s(self) -> float:
        """The feed's block parameter [m]."""
        return self.offset + (self.gen.s if self.gen is not None else 0.0)

    def segment_at(self, s: float) -> int:
        """Program segment at block parameter ``s`` [m]."""
        fixed = self.fixed_segment
        return fixed if fixed is not None else self.path.segment_at(s)[0]

    def segments_at(self, s: np.ndarray) -> np.ndarray | int:
        """:meth:`segment_at` of many parameters (one int for a block of one piece)."""
        fixed = self.fixed_segment
        return fixed if fixed is not None else self.path.segments_at(s)


@dataclass(eq=False)
class _DwellBlock:
    segment: int
    duration: float
    t: float = 0.0


@dataclass(eq=False)
class _EventBlock:
    segment: int
    event: IoEvent


@dataclass(eq=False)
class _WaitBlock:
    """A ``wait`` marker: fired when reached, then (with :attr:`Interpolator.hold_at_waits`)
    the robot stands until :meth:`Interpolator.release_wait`."""

    segment: int
    event: IoEvent
    fired: bool = False
    released: bool = False


WAIT_EVENT = "wait"
"""Name of the :class:`IoEvent` that holds the motion (:class:`_WaitBlock`)."""

_Block = _PtpBlock | _CpBlock | _DwellBlock | _EventBlock | _WaitBlock

WindowSource = Callable[[_CpBlock, int], Window | None]
"""Gives window ``k`` of a CP block, or None while it is not planned yet; raises
:class:`PlanningError` when it cannot be planned."""


def _plan_window(blk: _CpBlock, k: int) -> Window:
    """The default :data:`WindowSource`: window ``k`` planned now."""
    return blk.plan.window(k, blk.first)


def _to_mcs(values: tuple[float, ...], frame: str, pcs: Frame | None) -> np.ndarray:
    x = np.asarray(values, dtype=float)
    return x_to_mcs(x, pcs) if frame == "PCS" and pcs is not None else x


def _point_to_mcs(values: tuple[float, ...], frame: str, pcs: Frame | None) -> np.ndarray:
    pt = np.asarray(values, dtype=float)
    if frame == "PCS" and pcs is not None:
        return pcs.matrix[:3, :3] @ pt + pcs.matrix[:3, 3]
    return pt


def _vector_to_mcs(values: tuple[float, ...], frame: str, pcs: Frame | None) -> np.ndarray:
    vec = np.asarray(values, dtype=float)
    return pcs.matrix[:3, :3] @ vec if frame == "PCS" and pcs is not None else vec


def _cp_state(tab: PathTable, s: float, v: float, a: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(X, theta, dtheta, ddtheta)`` at the path state ``s`` [m], ``v`` [m/s], ``a`` [m/s^2].

    :meth:`PathTable.evaluate` with the chain rule ``dtheta = theta' v`` and
    ``ddtheta = theta'' v^2 + theta' a`` folded into the basis: two small matrix products
    per cycle instead of a product and five vector operations.
    """
    ds = tab.ds
    u = s / ds
    i = min(max(int(u), 0), tab.x_coef.shape[0] - 1)
    t = min(max(u - i, 0.0), 1.0)
    t2 = t * t
    t3 = t2 * t
    w1 = v / ds
    w2 = (v * v) / (ds * ds)
    wa = a / ds
    basis = np.array([[1.0, t, t2, t3, t3 * t, t3 * t2],
                      [0.0, w1, 2 * t * w1, 3 * t2 * w1, 4 * t3 * w1, 5 * t3 * t * w1],
                      [0.0, wa, 2 * t * wa + 2.0 * w2, 3 * t2 * wa + 6 * t * w2,
                       4 * t3 * wa + 12 * t2 * w2, 5 * t3 * t * wa + 20 * t3 * w2]])
    qq = basis @ tab.q_coef[i]
    return basis[0] @ tab.x_coef[i], qq[0], qq[1], qq[2]


def _cp_states(tab: PathTable, s: np.ndarray, v: np.ndarray, a: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_cp_state` of ``m`` cycles at once: ``(X, theta, dtheta, ddtheta)``, each (m, 7)."""
    ds = tab.ds
    u = s / ds
    i = np.clip(u.astype(np.int64), 0, tab.x_coef.shape[0] - 1)
    t = np.clip(u - i, 0.0, 1.0)
    t2 = t * t
    t3 = t2 * t
    w1 = v / ds
    w2 = (v * v) / (ds * ds)
    wa = a / ds
    one = np.ones_like(t)
    zero = np.zeros_like(t)
    basis = np.stack([
        np.stack([one, t, t2, t3, t3 * t, t3 * t2], axis=-1),
        np.stack([zero, w1, 2 * t * w1, 3 * t2 * w1, 4 * t3 * w1, 5 * t3 * t * w1], axis=-1),
        np.stack([zero, wa, 2 * t * wa + 2.0 * w2, 3 * t2 * wa + 6 * t * w2,
                  4 * t3 * wa + 12 * t2 * w2, 5 * t3 * t * wa + 20 * t3 * w2], axis=-1)],
        axis=1)
    qq = basis @ tab.q_coef[i]
    x = (basis[:, :1] @ tab.x_coef[i])[:, 0]
    return x, qq[:, 0], qq[:, 1], qq[:, 2]


def _where_on(blk: _CpBlock, exc: PlanningError) -> str:
    """A feed error with the segment and the distance along the block's path."""
    return f"{blk.path.where(blk.s)}: {exc}"


def _with_index(exc: PlanningError, k: int, seg: Segment) -> PlanningError:
    kind = type(seg).__name__.upper()
    text = str(exc)
    if text.startswith("segment "):
        return PlanningError(text)
    return PlanningError(f"segment {k} ({kind}): {text}")


def _cp_pieces(seg: Lin | Circ | Nurbs, x0: np.ndarray, p: RobotParams) -> list[Piece]:
    """Geometry of one CP segment from the pose ``x0`` (NURBS split at its corners)."""
    if isinstance(seg, Lin):
        return [line_path(x0, _to_mcs(seg.target, seg.frame, seg.pcs), p)]
    if isinstance(seg, Circ):
        if seg.centre is not None:
            assert seg.angle is not None
            end_ori = None
            if seg.target is not None:
                end_ori = _to_mcs(seg.target, seg.frame, seg.pcs)[3:]
            return [circle_by_centre(x0, _point_to_mcs(seg.centre, seg.frame, seg.pcs),
                                     seg.angle, _vector_to_mcs(seg.normal, seg.frame, seg.pcs),
                                     end_ori, p)]
        assert seg.via is not None and seg.target is not None
        return [circle_through(x0, _point_to_mcs(seg.via, seg.frame, seg.pcs),
                               _to_mcs(seg.target, seg.frame, seg.pcs), p)]
    pts = np.array([_point_to_mcs(c, seg.frame, seg.pcs) for c in seg.control_points])
    ori = None
    if seg.orientation is not None:
        ori = np.asarray(seg.orientation, dtype=float)
        if seg.frame == "PCS" and seg.pcs is not None:
            ori = x_to_mcs(np.concatenate([pts[-1], ori]), seg.pcs)[3:]
    path = nurbs_path(x0, pts, None if seg.weights is None else np.array(seg.weights),
                      None if seg.knots is None else np.array(seg.knots), seg.degree, ori, p)
    scale = path.length / max(path.tcp_length, 1e-12)
    return split_at(path, [c * scale for c in path.corner_lengths()])


@dataclass
class _Compiler:
    p: RobotParams
    margins: FeedMargins
    tcp_velocity_limit: float | None
    q: np.ndarray
    x: np.ndarray
    plan_first: bool
    blocks: list[_Block] = field(default_factory=list)
    names: dict[int, str] = field(default_factory=dict)

    def compile(self, segments: Sequence[Segment], offset: int = 0) -> list[_Block]:
        items = list(enumerate(segments, start=offset))
        self.names = {i: f"segment {i} ({type(seg).__name__.upper()})" for i, seg in items}
        # IO markers between two blended CP segments stay inside the block, at the blend; a
        # wait is an exact stop (the robot stands while it waits)
        attached: dict[int, list[tuple[int, IoEvent]]] = {}
        kept: list[tuple[int, Segment]] = []
        k = 0
        while k < len(items):
            idx, seg = items[k]
            kept.append((idx, seg))
            k += 1
            if isinstance(seg, Lin | Circ | Nurbs) and seg.blend > 0.0:
                e = k
                while (e < len(items) and isinstance(items[e][1], IoEvent)
                       and items[e][1].name != WAIT_EVENT):  # type: ignore[union-attr]
                    e += 1
                if e > k and e < len(items) and isinstance(items[e][1], Lin | Circ | Nurbs):
                    attached[idx] = [(i, ev) for i, ev in items[k:e]]  # type: ignore[misc]
                    k = e
        k = 0
        while k < len(kept):
            idx, seg = kept[k]
            if isinstance(seg, Ptp):
                self._ptp(seg, idx)
                k += 1
            elif isinstance(seg, Lin | Circ | Nurbs):
                k = self._cp_block(kept, k, attached)
            elif isinstance(seg, Dwell):
                self.blocks.append(_DwellBlock(idx, float(seg.duration)))
                k += 1
            else:
                assert isinstance(seg, IoEvent)
                self.blocks.append(_WaitBlock(idx, seg) if seg.name == WAIT_EVENT
                                   else _EventBlock(idx, seg))
                k += 1
        return self.blocks

    def _ptp(self, seg: Ptp, idx: int) -> None:
        try:
            elbow = elbow_of(self.q) if seg.elbow is None else seg.elbow
            target = resolve_target(np.asarray(seg.target), seg.frame, self.p, seg.pcs, elbow)
            nominal = plan_ptp(self.q, target, self.p, speed=seg.speed).duration
        except PlanningError as exc:
            raise _with_index(exc, idx, seg) from None
        self.blocks.append(_PtpBlock(idx, target, float(seg.speed), seg.synchronization,
                                     nominal))
        self.q = target
        if seg.frame == "ACS":
            self.x = forward_kinematics(target, self.p)
        else:
            self.x = _to_mcs(seg.target, seg.frame, seg.pcs)

    def _cp_block(self, kept: list[tuple[int, Segment]], k: int,
                  attached: dict[int, list[tuple[int, IoEvent]]]) -> int:
        """Compile the CP segments from ``kept[k]`` on; returns the index after them.

        Consecutive CP segments joined by a blend form one block; a zero blend (and a NURBS
        corner) is an exact stop and ends the block.
        """
        elbow = elbow_of(self.q)
        pieces: list[Piece] = []
        zones: list[float] = []
        seg_of: list[int] = []
        speeds: list[float] = []
        events: list[tuple[int, int, IoEvent]] = []  # (piece it follows, segment, event)
        x = self.x
        j = k
        blend = 0.0
        while j < len(kept):
            idx, seg = kept[j]
            if not isinstance(seg, Lin | Circ | Nurbs):
                break
            if pieces and blend <= 0.0:
                break
            if seg.speed > self.p.tcp_max_velocity * (1 + 1e-9):
                raise PlanningError(f"segment {idx} ({type(seg).__name__.upper()}): speed = "
                                    f"{seg.speed * 1e3:.4g} mm/s is above the TCP limit "
                                    f"{self.p.tcp_max_velocity * 1e3:.4g} mm/s")
            try:
                new = _cp_pieces(seg, x, self.p)
            except PlanningError as exc:
                raise _with_index(exc, idx, seg) from None
            if pieces:
                zones.append(blend)
            zones.extend([0.0] * (len(new) - 1))
            pieces.extend(new)
            seg_of.extend([idx] * len(new))
            speeds.extend([float(seg.speed)] * len(new))
            events.extend((len(pieces) - 1, i, ev) for i, ev in attached.get(idx, []))
            x = new[-1].end_x
            blend = float(seg.blend)
            j += 1
        # zero zones (NURBS corners) split the chain into blocks that stop in between
        start = 0
        for m_ in range(len(pieces)):
            if m_ == len(pieces) - 1 or zones[m_] <= 0.0:
                self._emit_block(pieces[start:m_ + 1], zones[start:m_], seg_of[start:m_ + 1],
                                 speeds[start:m_ + 1], elbow,
                                 [(pi - start, s_, e) for pi, s_, e in events
                                  if start <= pi <= m_])
                start = m_ + 1
        return j

    def _emit_block(self, pieces: list[Piece], zones: list[float], seg_of: list[int],
                    speeds: list[float], elbow: int,
                    events: list[tuple[int, int, IoEvent]]) -> None:
        path = CompositePath(pieces, zones, seg_of, speeds, self.names)
        plan = WindowPlan(path, self.p, elbow, self.margins, self.tcp_velocity_limit)
        q_start, self.x, self.q = plan.reach()
        first = plan.window(0) if self.plan_first else None
        # an event fires in the middle of the blend after its piece
        at: list[tuple[float, int, IoEvent]] = []
        for pi, seg, ev in events:
            s_mark = path.length
            for it in path.items:
                if it.next_piece is not None and it.piece is pieces[pi]:
                    s_mark = 0.5 * (it.start + it.end)
                    break
            at.append((s_mark, seg, ev))
        at.sort(key=lambda e: e[0])
        single = len(path.items) == 1 and path.items[0].next_piece is None
        if first is not None and first.last:
            nominal = first.table.nominal_time
        else:  # at the programmed speed (a rough estimate)
            along = np.linspace(0.0, path.length, 64)
            speed = np.minimum(path.speed_at(along), self.p.tcp_max_velocity)
            nominal = float(np.mean(1.0 / np.maximum(speed, 1e-3))) * path.length
        self.blocks.append(_CpBlock(seg_of[0], path, plan, first, q_start, seg_of, nominal, at,
                                    fixed_segment=path.items[0].segment if single else None))


def compile_program(program: MotionProgram | Sequence[Segment], start: np.ndarray,
                    p: RobotParams = DEFAULT_PARAMS, margins: FeedMargins = DEFAULT_MARGINS,
                    tcp_velocity_limit: float | None = None, offset: int = 0,
                    plan_first: bool = True) -> tuple[list[_Block], np.ndarray]:
    """Resolve and check every segment; returns the blocks and the end joints.

    Every target is resolved and every CP block's reach checked (``WindowPlan.reach``);
    ``plan_first`` plans each CP block's window 0 here too (its turns and singularities are
    then refused here), else the interpolator's window source plans it when the block starts
    (a run that starts at once: the controller's window planner plans ahead of the feed).

    Raises:
        PlanningError: naming the segment, the field and the value.
    """
    prog = MotionProgram.of(program)
    q = np.asarray(start, dtype=float).reshape(7)
    comp = _Compiler(p, margins, tcp_velocity_limit, q.copy(), forward_kinematics(q, p),
                     plan_first)
    blocks = comp.compile(prog.segments, offset)
    # a PTP with a blend flies into a CP block that follows it
    for a, b in itertools.pairwise(blocks):
        if isinstance(a, _PtpBlock) and isinstance(b, _CpBlock):
            seg = prog.segments[a.segment - offset]
            assert isinstance(seg, Ptp)
            if seg.blend > 0.0 and np.allclose(a.target, b.q_start, atol=1e-9):
                a.fly = b
                b.entry_s = min(float(seg.blend), 0.5 * min(SPAN, b.path.length))
    return blocks, comp.q


# -- the interpolator ----------------------------------------------------------------------------


class Interpolator:
    """Samples motion blocks at a fixed cycle into ACS setpoints (see the module docstring)."""

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, dt: float = 0.0005,
                 position: np.ndarray | Sequence[float] | None = None,
                 margins: FeedMargins = DEFAULT_MARGINS,
                 tcp_velocity_limit: float | None = None,
                 free: Callable[[Sequence[object]], None] | None = None,
                 windows: WindowSource | None = None) -> None:
        """Args:
            params: robot parameters and limits.
            dt: cycle time [s].
            position: start joints [m, rad]; the robot's home pose when None.
            margins: feed-rate margins.
            tcp_velocity_limit: TCP speed cap [m/s] for CP moves (manual mode: 0.25).
            free: takes the blocks and windows that ran or were dropped, to free them
                elsewhere (a window's tables take up to milliseconds to free: a 2 kHz loop
                hands them to a thread of its own); None: they are freed in the calling thread.
            windows: gives a CP block's next window when the feed reaches its handover
                (None while it is not planned yet: the feed goes on in the window it has);
                None: each is planned then, in the calling thread (offline sampling).
        """
        if not (math.isfinite(dt) and dt > 0):
            raise PlanningError(f"dt = {dt!r} s must be > 0")
        self.p = params
        self.dt = float(dt)
        self.margins = margins
        self.tcp_velocity_limit = tcp_velocity_limit
        if position is None:
            position = getattr(params, "home", (1.0, 0.3, 1.2, -0.3, 0.0636, 0.0636, 0.0636))
        self.q = np.asarray(position, dtype=float).reshape(7).copy()
        self.qd = np.zeros(7)
        self.qdd = np.zeros(7)
        self.x = forward_kinematics(self.q, self.p)
        self.time = 0.0
        """Interpolator time [s] (cycles times dt)."""
        self.status = InterpStatus.IDLE
        self.error = ""
        """Why the status is ERROR."""
        self.override = 1.0
        self._blocks: deque[_Block] = deque()
        self._active: _Block | None = None
        self._paused = False
        self._stopping = False
        self._brake: PtpTrajectory | None = None
        self._brake_t = 0.0
        self._events: list[FiredEvent] = []
        self._retired: list[_Block] = []
        self._free = free
        self._windows: WindowSource = windows or _plan_window
        self._end_q = self.q.copy()
        self._count = 0
        self._jog_target: np.ndarray | None = None
        self.hold_at_waits = False
        """True: a ``wait`` marker holds the motion (standstill setpoints) until
        :meth:`release_wait`; False (offline sampling, the pre-flight check): it passes like
        any marker, in no time."""

    # -- programs --------------------------------------------------------------------------------

    @property
    def busy(self) -> bool:
        """True while anything is queued or moving."""
        return bool(self._active is not None or self._blocks or self._brake is not None
                    or self.status in (InterpStatus.JOGGING, InterpStatus.STOPPING))

    def load(self, program: MotionProgram | Sequence[Segment]) -> None:
        """Compile and queue ``program`` after what is queued (all checks happen here).

        Raises:
            PlanningError: bad input, unreachable target, joint limit, ... (nothing is queued
                then); also while an E-stop is latched.
        """
        if self.status == InterpStatus.ESTOP:
            raise PlanningError("E-stop is latched: reset first")
        if self.status == InterpStatus.JOGGING:
            raise PlanningError("the robot is jogging: end the jog first")
        start = self._end_q if self.busy else self.q
        blocks, end = compile_program(program, start, self.p, self.margins,
                                      self.tcp_velocity_limit, self._count)
        self._count += len(MotionProgram.of(program).segments)
        self._release()
        self._prepare(blocks)
        self._blocks.extend(blocks)
        self._end_q = end
        if self.status in (InterpStatus.IDLE, InterpStatus.ERROR) and blocks:
            self.status = InterpStatus.MOVING
            self.error = ""

    def load_compiled(self, blocks: list[_Block], end: np.ndarray, start: np.ndarray) -> None:
        """Queue blocks made by :func:`compile_program` from ``start`` (in another thread).

        Compiling a CP program takes tens to hundreds of milliseconds: a 2 kHz loop compiles
        outside the loop and hands the result over with this call.

        Raises:
            PlanningError: when the queue no longer ends at ``start`` (the robot moved since),
                or while an E-stop is latched.
        """
        if self.status == InterpStatus.ESTOP:
            raise PlanningError("E-stop is latched: reset first")
        here = self._end_q if self.busy else self.q
        if not np.allclose(here, start, atol=1e-9, rtol=0.0):
            raise PlanningError("the robot moved since the program was planned: plan it again")
        self._release()
        self._prepare(blocks)
        self._blocks.extend(blocks)
        self._end_q = np.asarray(end, dtype=float).copy()
        if self.status in (InterpStatus.IDLE, InterpStatus.ERROR) and blocks:
            self.status = InterpStatus.MOVING
            self.error = ""

    def replace(self, program: MotionProgram | Sequence[Segment]) -> None:
        """Drop the queue and start ``program`` from the current (possibly moving) state.

        The first motion must be a :class:`Ptp` when the robot moves (a CP path starts at rest).

        Raises:
            PlanningError: as :meth:`load`; the running motion goes on unchanged then.
        """
        prog = MotionProgram.of(program)
        moving = bool(np.any(np.abs(self.qd) > 1e-9) or np.any(np.abs(self.qdd) > 1e-9))
        first = next((s for s in prog.segments if not isinstance(s, IoEvent)), None)
        if moving and not isinstance(first, Ptp):
            raise PlanningError("a new program that starts while the robot moves must begin "
                                f"with a PTP (got {type(first).__name__})")
        if self.status == InterpStatus.ESTOP:
            raise PlanningError("E-stop is latched: reset first")
        blocks, end = compile_program(prog, self.q, self.p, self.margins,
                                      self.tcp_velocity_limit, self._count)
        self._count += len(prog.segments)
        self._prepare(blocks)
        self._retire(queue=True)
        self._release(at_rest=not moving)
        self._blocks = deque(blocks)
        self._brake = None
        self._paused = self._stopping = False
        self._jog_target = None
        self._end_q = end
        self.status = InterpStatus.MOVING if blocks else InterpStatus.IDLE

    # -- operator commands ----------------------------------------------------------------------

    def set_override(self, value: float) -> None:
        """Feed override 0..1 (0 holds the motion like a pause)."""
        if not (isinstance(value, int | float) and math.isfinite(value) and 0 <= value <= 1):
            raise PlanningError(f"override = {value!r} must be in 0..1 (0..100 %)")
        self.override = float(value)

    def pause(self) -> None:
        """Brake along the path (jerk-limited) and hold; :meth:`resume` goes on."""
        if self.busy and self.status != InterpStatus.ESTOP:
            self._paused = True

    def resume(self) -> None:
        """Go on after :meth:`pause`."""
        if self._paused and not self._stopping and self.status != InterpStatus.ESTOP:
            self._paused = False
            if self.status == InterpStatus.PAUSED:
                self.status = InterpStatus.MOVING

    def stop(self) -> None:
        """Controlled stop: brake along the path (jerk-limited), then drop the queue."""
        if self.busy and self.status != InterpStatus.ESTOP:
            self._stopping = True
            self.status = InterpStatus.STOPPING

    def estop(self) -> None:
        """E-stop (category 1): every axis brakes as fast as its limits allow; latched."""
        self._retire(queue=True)
        self._jog_target = None
        self._paused = self._stopping = False
        self._brake = plan_velocity(self.q, self.qd, self.qdd, np.zeros(7), self.p, "none")
        self._brake_t = 0.0
        self.status = InterpStatus.ESTOP

    def reset(self) -> None:
        """Clear an E-stop or an error once at rest; the queue is empty afterwards."""
        if self.status in (InterpStatus.ESTOP, InterpStatus.ERROR) and self._brake is None:
            self._retire(queue=True)
            self.status = InterpStatus.IDLE
            self._release()
            self.error = ""
            self._end_q = self.q.copy()

    def jog(self, velocity: np.ndarray | Sequence[float]) -> None:
        """Jog in ACS: ramp the axes to ``velocity`` [m/s, rad/s] (zeros: ramp to rest).

        Only when no program runs. Each axis slows so that it stops inside its range.

        Raises:
            PlanningError: while a program runs or an E-stop is latched.
        """
        if self.status == InterpStatus.ESTOP:
            raise PlanningError("E-stop is latched: reset first")
        if self._active is not None or self._blocks:
            raise PlanningError("cannot jog while a program runs: stop it first")
        v = np.asarray(velocity, dtype=float).reshape(7)
        if not np.all(np.isfinite(v)):
            raise PlanningError(f"velocity = {v.tolist()} must be finite")
        self._jog_target = v
        self.status = InterpStatus.JOGGING

    @property
    def waiting(self) -> IoEvent | None:
        """The ``wait`` marker the motion stands at (None when not held at one)."""
        blk = self._active
        if isinstance(blk, _WaitBlock) and self.hold_at_waits and not blk.released:
            return blk.event
        return None

    def release_wait(self) -> None:
        """The awaited condition holds: the motion goes on from the wait (after a pause,
        once resumed)."""
        if isinstance(self._active, _WaitBlock):
            self._active.released = True

    def pop_events(self) -> list[FiredEvent]:
        """The IO events passed since the last call."""
        out, self._events = self._events, []
        return out

    # -- progress -------------------------------------------------------------------------------

    @staticmethod
    def _nominal(block: _Block) -> float:
        if isinstance(block, _PtpBlock):
            return block.nominal
        if isinstance(block, _CpBlock):
            return block.nominal
        if isinstance(block, _DwellBlock):
            return block.duration
        return 0.0

    @property
    def progress(self) -> Progress:
        """Segment index, fraction of it done, remaining time estimate."""
        blk = self._active
        k = max(self.override, 1e-2)
        rest = sum(self._nominal(b) for b in self._blocks) / k
        if blk is None:
            return Progress(-1, 0.0, rest)
        if isinstance(blk, _PtpBlock):
            dur = blk.traj.duration if blk.traj is not None else blk.nominal
            frac = min(blk.t / dur, 1.0) if dur > 0 else 1.0
            return Progress(blk.segment, frac, max(dur - blk.t, 0.0) + rest)
        if isinstance(blk, _CpBlock):
            seg, frac = blk.path.segment_at(blk.s)
            done = min(blk.s / blk.path.length, 1.0) if blk.path.length > 0 else 1.0
            return Progress(seg, frac, blk.nominal * (1.0 - done) / k + rest)
        if isinstance(blk, _DwellBlock):
            frac = min(blk.t / blk.duration, 1.0) if blk.duration > 0 else 1.0
            return Progress(blk.segment, frac, max(blk.duration - blk.t, 0.0) + rest)
        return Progress(blk.segment, 1.0, rest)

    # -- the cycle ------------------------------------------------------------------------------

    def _setpoint(self, segment: int) -> Setpoint:
        return Setpoint._of(self.q, self.qd, self.qdd, self.status, segment)

    def _hold(self) -> None:
        self.qd = np.zeros(7)
        self.qdd = np.zeros(7)

    def _fail(self, message: str) -> Setpoint:
        self.error = message
        self._retire(queue=True)
        # bring what moves to rest in a synchronized, jerk-limited way
        if np.any(np.abs(self.qd) > 1e-9) or np.any(np.abs(self.qdd) > 1e-9):
            try:
                self._brake = plan_velocity(self.q, self.qd, self.qdd, np.zeros(7), self.p,
                                            "time")
                self._brake_t = 0.0
            except PlanningError:
                self._brake = None
        self.status = InterpStatus.ERROR
        return self._run_brake(-1)

    def _run_brake(self, segment: int) -> Setpoint:
        if self._brake is None:
            self._hold()
            return self._setpoint(segment)
        self._brake_t += self.dt
        self.q, self.qd, self.qdd = self._brake.at_time(self._brake_t)
        if self._brake_t >= self._brake.duration - 1e-9:
            self._brake = None
            self.qd = np.zeros(7)
            self.qdd = np.zeros(7)
        return self._setpoint(segment)

    def step(self) -> Setpoint:
        """Advance one cycle and return the setpoint. Never raises."""
        self.time += self.dt
        try:
            return self._step()
        except Exception as exc:  # the loop must go on: report instead
            return self._fail(f"{type(exc).__name__}: {exc}")

    def step_many(self, n: int) -> SetpointBatch:
        """Advance up to ``n`` cycles; the setpoints are those of as many :meth:`step` calls.

        When at least :data:`BATCH_MIN_CYCLES` are asked for, a running block's cycles are
        evaluated together: a CP block's feed steps one cycle at a time, then the path table
        and the IK run once for all of them; a PTP's samples are read off its trajectory and
        a dwell's held position repeated, up to the cycle that ends the block. Everything else
        (a block's first and last cycle, pause, stop, override changes, jog) goes cycle by
        cycle. Returns early, after the cycle, when an I/O event fired or the interpolator is
        no longer :attr:`busy`, so that the caller can act on it in that cycle. Never raises.
        """
        pos = np.empty((n, 7))
        vel = np.empty((n, 7))
        acc = np.empty((n, 7))
        status = np.empty(n, dtype=np.int64)
        seg = np.empty(n, dtype=np.int64)
        events = len(self._events)
        k = 0
        while k < n:
            blk = self._active
            m = 0
            if n - k >= BATCH_MIN_CYCLES and self.status in (InterpStatus.MOVING,
                                                             InterpStatus.STOPPING):
                if isinstance(blk, _CpBlock) and blk.gen is not None:
                    m = self._cp_run(blk, pos[k:], vel[k:], acc[k:], status[k:], seg[k:])
                elif isinstance(blk, _PtpBlock):
                    m = self._ptp_run(blk, pos[k:], vel[k:], acc[k:], status[k:], seg[k:])
                elif isinstance(blk, _DwellBlock):
                    m = self._dwell_run(blk, pos[k:], vel[k:], acc[k:], status[k:], seg[k:])
            if not m:
                sp = self.step()
                pos[k], vel[k], acc[k] = sp.position, sp.velocity, sp.acceleration
                status[k], seg[k] = sp.status, sp.segment
                m = 1
            k += m
            if len(self._events) > events or not self.busy:
                break
        return SetpointBatch(pos[:k], vel[:k], acc[:k], status[:k], seg[:k])

    def _step(self) -> Setpoint:
        if self.status in (InterpStatus.ESTOP, InterpStatus.ERROR):
            return self._run_brake(-1)
        if self.status == InterpStatus.JOGGING:
            return self._step_jog()
        while True:
            if self._active is None:
                if not self._blocks:
                    self._hold()
                    self._paused = self._stopping = False
                    self.status = InterpStatus.IDLE
                    self._end_q = self.q.copy()
                    return self._setpoint(-1)
                if self._stopping:
                    self._retire(queue=True)
                    continue
                self._active = self._blocks.popleft()
                if not self._activate(self._active):
                    self._active = None
                    continue
            blk = self._active
            if isinstance(blk, _EventBlock):
                self._events.append(FiredEvent(blk.segment, blk.event, self.time))
                self._active = None
                continue
            if isinstance(blk, _WaitBlock):
                if not blk.fired:
                    blk.fired = True
                    self._events.append(FiredEvent(blk.segment, blk.event, self.time))
                if not self.hold_at_waits or (blk.released and not self._held_still()):
                    self._active = None
                    continue
                return self._step_wait(blk)
            if isinstance(blk, _DwellBlock):
                return self._step_dwell(blk)
            if isinstance(blk, _PtpBlock):
                return self._step_ptp(blk)
            return self._step_cp(blk)

    def _retire(self, queue: bool = False) -> None:
        """Drop the active block (and the queue when ``queue``) without freeing it here.

        Freeing a CP block's tables (some 10^5 Python floats) takes milliseconds: a cycle
        must not, so they wait in ``_retired`` for :meth:`_release`.
        """
        if self._active is not None:
            self._drop_windows(self._active)
            self._retired.append(self._active)
            self._active = None
        if queue and self._blocks:
            for blk in self._blocks:
                self._drop_windows(blk)
            self._retired.extend(self._blocks)
            self._blocks.clear()

    def _drop_windows(self, blk: _Block) -> None:
        """A retired CP block's windows and feed go now (through ``free``), not with the
        block: the blocks of a long program pile up until it ends."""
        if isinstance(blk, _CpBlock):
            held = [w for w in (blk.window, blk.first, blk.gen) if w is not None]
            held = list({id(w): w for w in held}.values())  # the window may be window 0
            blk.window = blk.first = blk.gen = None
            if held and self._free is not None:
                self._free(held)

    def _release(self, at_rest: bool | None = None) -> None:
        """Free the retired blocks (through ``free``) from a command at rest (``at_rest``
        None: when not busy).

        They are freed anyway once more than 64 piled up (a queue fed while it runs).
        """
        rest = not self.busy if at_rest is None else at_rest
        if self._retired and (rest or len(self._retired) > 64):
            retired, self._retired = self._retired, []
            if self._free is not None:
                self._free(retired)

    def release(self) -> None:
        """Free the blocks that ran, once at rest (nothing while busy): a caller calls it when
        a motion ends, so that the next one starts without them."""
        self._release()

    def _prepare(self, blocks: Sequence[_Block]) -> None:
        """Make the CP blocks' feed generators now, not in the cycle that starts them."""
        for blk in blocks:
            if isinstance(blk, _CpBlock) and blk.gen is None and blk.first is not None:
                blk.window = blk.first
                blk.gen = FeedrateGenerator(blk.first.table, self.dt)

    def _activate(self, blk: _Block) -> bool:
        """Prepare a block when it starts; False when there is nothing to do."""
        if isinstance(blk, _PtpBlock):
            blk.t = 0.0
            blk.traj = None
            blk.planned_override = -1.0
            return True
        if isinstance(blk, _CpBlock):
            self._start_cp(blk)
            return True
        if isinstance(blk, _WaitBlock):
            blk.fired = blk.released = False
        return True

    # PTP ---------------------------------------------------------------------------------------

    def _plan_ptp(self, blk: _PtpBlock) -> None:
        k = self.override
        vmax = self.p.max_velocity * blk.speed * max(k, 1e-3)
        tv = ta = None
        if blk.fly is not None and self._fly_window(blk.fly) is None:
            blk.fly.entry_s = 0.0  # not planned yet: an exact stop where the block starts
            blk.fly = None
        if blk.fly is not None:
            tab = blk.fly.table
            s_e = blk.fly.entry_s
            i = tab.node(s_e)
            v_e = 0.8 * k * min(float(tab.brake[i]), float(tab.vel_lim[i]))
            _, q_e, q1, q2 = tab.evaluate(s_e)
            tv, ta = q1 * v_e, q2 * v_e * v_e
            try:
                blk.traj = plan_ptp(self.q, q_e, self.p, self.qd, self.qdd, tv, ta, blk.speed,
                                    blk.synchronization, vmax, self.dt)
                blk.fly.entry_v = v_e
                blk.target = q_e
            except PlanningError:
                blk.fly.entry_s = 0.0
                blk.fly.entry_v = 0.0
                blk.target = blk.fly.q_start.copy()
                blk.fly = None
                blk.traj = plan_ptp(self.q, blk.target, self.p, self.qd, self.qdd,
                                    speed=blk.speed, synchronization=blk.synchronization,
                                    max_velocity=vmax, dt=self.dt)
        else:
            blk.traj = plan_ptp(self.q, blk.target, self.p, self.qd, self.qdd, speed=blk.speed,
                                synchronization=blk.synchronization, max_velocity=vmax,
                                dt=self.dt)
        blk.t = 0.0
        blk.planned_override = k
        blk.braking = False

    def _fly_window(self, fly: _CpBlock) -> Window | None:
        """Window 0 of the CP block a PTP flies into; None while it is not planned (or when
        it cannot be: the block reports why when it starts)."""
        try:
            return self._first_window(fly)
        except PlanningError:
            return None

    def _step_ptp(self, blk: _PtpBlock) -> Setpoint:
        hold = self._paused or self._stopping or self.override <= 0.0
        if hold:
            if not blk.braking:
                blk.traj = plan_velocity(self.q, self.qd, self.qdd, np.zeros(7), self.p, "time",
                                         self.p.max_acceleration * blk.speed**2,
                                         self.p.max_jerk * blk.speed**3)
                blk.t = 0.0
                blk.braking = True
        elif blk.braking or blk.traj is None or abs(self.override - blk.planned_override) > 1e-9:
            self._plan_ptp(blk)
        assert blk.traj is not None
        blk.t += self.dt
        if blk.t >= blk.traj.duration - 1e-9:
            if blk.braking:
                self._hold()
                self.q = blk.traj.at_time(blk.traj.duration)[0]
                return self._held(blk.segment)
            self.q = blk.target.copy()
            if blk.fly is not None:
                self.qd = blk.traj.target_velocity.copy()
                _, _, self.qdd = blk.traj.at_time(blk.traj.duration)
            else:
                self._hold()
            self._block_done()
            return self._setpoint(blk.segment)
        self.q, self.qd, self.qdd = blk.traj.at_time(blk.t)
        self.status = InterpStatus.STOPPING if self._stopping else InterpStatus.MOVING
        return self._setpoint(blk.segment)

    def _clock_before(self, t: float, end: float, most: int) -> list[float]:
        """A block's times after each of up to ``most`` cycles from its time ``t``, while
        they stay under ``end`` [s] (``t + dt`` a cycle, the same additions as :meth:`step`'s);
        :attr:`time` advances by as many cycles."""
        dt = self.dt
        clock = self.time
        times = []
        for _ in range(most):
            t += dt
            if t >= end:
                break
            clock += dt
            times.append(t)
        self.time = clock
        return times

    def _ptp_run(self, blk: _PtpBlock, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                 status: np.ndarray, seg: np.ndarray) -> int:
        """Cycles of :meth:`_step_ptp` that only read the planned trajectory (no hold, no
        new plan, not its last cycle) into the rows, at once; returns how many (0: none)."""
        traj = blk.traj
        if (traj is None or blk.braking or self._paused or self._stopping
                or self.override <= 0.0 or abs(self.override - blk.planned_override) > 1e-9):
            return 0
        times = self._clock_before(blk.t, traj.duration - 1e-9, pos.shape[0])
        m = len(times)
        if not m:
            return 0
        q, qd, qdd = traj.sample(np.array(times))
        pos[:m], vel[:m], acc[:m] = q, qd, qdd
        blk.t = times[-1]
        self.q, self.qd, self.qdd = q[-1].copy(), qd[-1].copy(), qdd[-1].copy()
        self.status = InterpStatus.MOVING
        status[:m] = self.status
        seg[:m] = blk.segment
        return m

    def _dwell_run(self, blk: _DwellBlock, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                   status: np.ndarray, seg: np.ndarray) -> int:
        """Cycles of :meth:`_step_dwell` before its last (not paused or stopping) into the
        rows, at once; returns how many (0: none). Velocity and acceleration rows are 0."""
        if self._stopping or self._paused or self.override <= 0.0:
            return 0
        times = self._clock_before(blk.t, blk.duration - 1e-12, pos.shape[0])
        m = len(times)
        if not m:
            return 0
        self._hold()
        blk.t = times[-1]
        self.status = InterpStatus.MOVING
        pos[:m] = self.q
        vel[:m] = 0.0
        acc[:m] = 0.0
        status[:m] = self.status
        seg[:m] = blk.segment
        return m

    def _block_done(self) -> None:
        self._retire(queue=self._stopping and not np.any(self.qd))
        if not self._blocks and not np.any(self.qd):
            self._paused = self._stopping = False
            self.status = InterpStatus.IDLE
            self._end_q = self.q.copy()
        else:
            self.status = InterpStatus.STOPPING if self._stopping else InterpStatus.MOVING

    def _held(self, segment: int) -> Setpoint:
        """At rest inside a block: either the stop is done or we are paused."""
        if self._stopping:
            self._retire(queue=True)
            self._stopping = False
            self._paused = False
            self.status = InterpStatus.IDLE
            self._end_q = self.q.copy()
        else:
            self.status = InterpStatus.PAUSED
        return self._setpoint(segment)

    # CP ----------------------------------------------------------------------------------------

    def _feed(self, blk: _CpBlock) -> FeedrateGenerator:
        """The block's feed, set for this cycle: the entry state of a flown-into block (on
        its first cycle), the next window once past the handover, the override and whether
        to brake."""
        gen = blk.gen
        win = blk.window
        assert gen is not None and win is not None
        if (gen.s == 0.0 and gen.v == 0.0 and blk.entry_s > 0.0 and win.index == 0
                and gen.status == FeedStatus.MOVING):
            gen.s, gen.v, gen.a = blk.entry_s, blk.entry_v, 0.0
        if not win.last and not blk.failed and blk.s >= win.handover:
            gen = self._next_window(blk, win, gen)
        gen.override = self.override
        gen.stopping = self._paused or self._stopping
        return gen

    def _first_window(self, blk: _CpBlock) -> Window | None:
        """The block's window 0, from the window source when it is not planned yet (None:
        not yet)."""
        if blk.first is None:
            blk.first = self._windows(blk, 0)
        return blk.first

    def _start_cp(self, blk: _CpBlock) -> bool:
        """Make the block's feed when its window 0 is there; False while it is not."""
        if blk.gen is None:
            first = self._first_window(blk)
            if first is None:
                return False
            blk.window = first
            blk.gen = FeedrateGenerator(first.table, self.dt)
        return True

    def _next_window(self, blk: _CpBlock, win: Window, gen: FeedrateGenerator
                     ) -> FeedrateGenerator:
        """Go on in the block's next window from the feed's state, when it is there; the
        window it leaves is freed through ``free``."""
        try:
            nxt = self._windows(blk, win.index + 1)
        except PlanningError as exc:  # the feed comes to rest at this window's end first
            blk.failed = f"{exc}"
            return gen
        if nxt is None:
            return gen
        new = FeedrateGenerator(nxt.table, self.dt, blk.s - nxt.offset, gen.v, gen.a)
        blk.window, blk.gen = nxt, new
        if self._free is not None:
            self._free([win, gen])
        return new

    def _step_cp(self, blk: _CpBlock) -> Setpoint:
        if not self._start_cp(blk):  # at rest where the block starts, until window 0 comes
            self._hold()
            if self._stopping:
                return self._held(blk.segment)
            self.status = InterpStatus.PAUSED if self._held_still() else InterpStatus.MOVING
            return self._setpoint(blk.segment)
        gen = self._feed(blk)
        s_before = blk.s
        try:
            status = gen.step()
        except PlanningError as exc:  # a stall: name the segment (the cycle reports it)
            raise PlanningError(_where_on(blk, exc)) from None
        tab = blk.table
        x, q_tab, self.qd, self.qdd = _cp_state(tab, gen.s, gen.v, gen.a)
        xs = x.tolist()
        self.q = q_tab
        if _all_finite(xs):
            theta, code = _ik_scalar(xs, self.p, tab.elbow)
            if code == 0:
                self.q = np.array(theta)
        self.x = x
        seg = self._cp_passed(blk, s_before)
        self._cp_after(blk, status, seg)
        return self._setpoint(seg)

    def _cp_passed(self, blk: _CpBlock, s_before: float) -> int:
        """Fire the block's events that the feed passed since ``s_before`` [m]; returns the
        program segment at the feed's ``s``."""
        s = blk.s
        for s_mark, ev_seg, ev in blk.events:
            if s_before < s_mark <= s:
                self._events.append(FiredEvent(ev_seg, ev, self.time))
        return blk.segment_at(s)

    @staticmethod
    def _next_mark(blk: _CpBlock, s: float) -> float:
        """Block parameter [m] of the next event or handover past ``s`` (inf when none is
        left)."""
        win = blk.window
        handover = math.inf if win is None or win.last else win.handover
        return min(min((mark for mark, _, _ in blk.events if mark > s), default=math.inf),
                   handover)

    def _cp_after(self, blk: _CpBlock, feed: FeedStatus, segment: int) -> None:
        """The state after a CP cycle whose feed says ``feed`` (``q`` is already set): the
        block done, held (a pause, a stop or override 0) or still moving."""
        if feed == FeedStatus.DONE and not blk.window.last:  # type: ignore[union-attr]
            # at rest at a window's end: a stop or a pause may end there; otherwise the next
            # window did not come (a planner behind the feed, or one that failed)
            self._hold()
            if self._paused or self._stopping:
                self._held(segment)
            else:
                self._fail(f"{blk.path.where(blk.s)}: the motion stopped on its path: "
                           + (blk.failed or "the look-ahead ran dry (the next stretch of the "
                              "path was not planned in time)"))
        elif feed == FeedStatus.DONE:
            self.q = blk.table.q_nodes[-1].copy()
            self.x = blk.table.x_nodes[-1].copy()
            self._hold()
            self._block_done()
        elif feed == FeedStatus.HOLD:
            self._hold()
            if self._paused or self._stopping:
                self._held(segment)
            else:
                self.status = InterpStatus.PAUSED  # override 0
        else:
            self.status = InterpStatus.STOPPING if self._stopping else InterpStatus.MOVING

    def _cp_run(self, blk: _CpBlock, pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                status: np.ndarray, seg: np.ndarray) -> int:
        """Cycles of :meth:`_step_cp` into the rows of the arrays, up to their length or the
        first cycle that ends the run (the feed not moving, an event, a failure); returns
        how many."""
        gen = self._feed(blk)
        rows = pos.shape[0]
        path = np.empty((3, rows))
        s_start = blk.s
        offset = blk.offset
        failure = ""
        try:
            m = gen.run(path[0], path[1], path[2], self._next_mark(blk, s_start) - offset)
        except PlanningError as exc:  # (raised by the first cycle of a call only)
            failure = f"PlanningError: {_where_on(blk, exc)}"
            m = 0
        except Exception as exc:  # as step(): report instead of raising
            failure = f"{type(exc).__name__}: {exc}"
            m = 0
        if m == 0 and not failure:  # the feed was done already: it stays at its end
            path[:, 0] = gen.s, gen.v, gen.a
            m = 1
        for _ in range(m + (1 if failure else 0)):  # one addition a cycle: the same clock
            self.time += self.dt
        feed = gen.status
        if m:  # (a failure is the first cycle of a run: m = 0 then)
            seg[:m] = blk.segments_at(path[0, :m] + offset)
            # the run ends at the first cycle that passes an event: its events fire then
            self._cp_passed(blk, float(path[0, m - 2]) + offset if m > 1 else s_start)
            path_s, path_v, path_a = path[0, :m], path[1, :m], path[2, :m]
            tab = blk.table
            x, q_tab, qd, qdd = _cp_states(tab, path_s, path_v, path_a)
            theta, code = _ik_array(x, self.p, tab.elbow)
            solved = (code == 0) & np.all(np.isfinite(x), axis=1)
            pos[:m] = np.where(solved[:, None], theta, q_tab)
            vel[:m] = qd
            acc[:m] = qdd
            self.status = InterpStatus.STOPPING if self._stopping else InterpStatus.MOVING
            status[:m] = self.status
            self.q, self.qd, self.qdd, self.x = pos[m - 1].copy(), qd[-1], qdd[-1], x[-1]
        if failure:
            sp = self._fail(failure)
            pos[m], vel[m], acc[m], status[m], seg[m] = (sp.position, sp.velocity,
                                                         sp.acceleration, sp.status, sp.segment)
            return m + 1
        self._cp_after(blk, feed, int(seg[m - 1]))
        if feed != FeedStatus.MOVING:
            pos[m - 1], vel[m - 1], acc[m - 1], status[m - 1] = (self.q, self.qd, self.qdd,
                                                                 self.status)
        return m

    # dwell and jog -----------------------------------------------------------------------------

    def _step_dwell(self, blk: _DwellBlock) -> Setpoint:
        self._hold()
        if self._stopping:
            return self._held(blk.segment)
        if self._paused or self.override <= 0.0:
            self.status = InterpStatus.PAUSED
            return self._setpoint(blk.segment)
        blk.t += self.dt
        self.status = InterpStatus.MOVING
        if blk.t >= blk.duration - 1e-12:
            self._block_done()
        return self._setpoint(blk.segment)

    def _held_still(self) -> bool:
        """A pause, a stop or override 0 holds the motion where it is."""
        return self._paused or self._stopping or self.override <= 0.0

    def _step_wait(self, blk: _WaitBlock) -> Setpoint:
        """A cycle standing at a wait: standstill setpoints (the drives keep receiving
        them); a stop ends the program here, a pause shows as PAUSED."""
        self._hold()
        if self._stopping:
            return self._held(blk.segment)
        self.status = InterpStatus.PAUSED if self._held_still() else InterpStatus.MOVING
        return self._setpoint(blk.segment)

    def _step_jog(self) -> Setpoint:
        target = self._jog_target if self._jog_target is not None else np.zeros(7)
        wanted = jog_velocity(self.q, self.qd, target, self.p)
        step = plan_velocity(self.q, self.qd, self.qdd, wanted, self.p, "none")
        q1, v1, a1 = step.at_time(self.dt)
        # an axis whose stop from the next state would leave its range brakes now instead
        stop = plan_velocity(q1, v1, a1, np.zeros(7), self.p, "none")
        end = stop.at_time(stop.duration)[0]
        out = (end > self.p.max_position) | (end < self.p.min_position)
        if np.any(out):
            brake = plan_velocity(self.q, self.qd, self.qdd, np.zeros(7), self.p, "none")
            bq, bv, ba = brake.at_time(self.dt)
            q1, v1, a1 = np.where(out, bq, q1), np.where(out, bv, v1), np.where(out, ba, a1)
        self.q, self.qd, self.qdd = q1, v1, a1
        if not np.any(target) and np.all(np.abs(self.qd) < 1e-9) and np.all(
                np.abs(self.qdd) < 1e-9):
            self._hold()
            self._jog_target = None
            self.status = InterpStatus.IDLE
            self._end_q = self.q.copy()
        return self._setpoint(-1)


@dataclass(frozen=True)
class ProgramSamples:
    """A whole program sampled at the interpolator cycle."""

    t: np.ndarray
    """[s], (n,)."""
    position: np.ndarray
    """(n, 7) [m, rad]."""
    velocity: np.ndarray
    """(n, 7)."""
    acceleration: np.ndarray
    """(n, 7)."""
    segment: np.ndarray
    """(n,) segment index per sample."""
    status: np.ndarray
    """(n,) InterpStatus per sample."""


def copy_blocks(blocks: Sequence[_Block]) -> list[_Block]:
    """Planned blocks (``compile_program``'s) copied to run apart from the originals: a run
    keeps its state on its blocks (feed generators, PTP trajectories, fly entries)."""
    copies = {id(blk): replace(blk) for blk in blocks}
    for blk in copies.values():
        if isinstance(blk, _PtpBlock) and blk.fly is not None:
            blk.fly = copies.get(id(blk.fly), blk.fly)  # type: ignore[assignment]
            blk.traj = None
        elif isinstance(blk, _CpBlock):
            blk.gen = None
            blk.window = None
            blk.failed = ""
    return [copies[id(blk)] for blk in blocks]


def sample_blocks(blocks: Sequence[_Block], end: np.ndarray, start: np.ndarray,
                  p: RobotParams = DEFAULT_PARAMS, dt: float = 0.0005, max_time: float = 600.0,
                  margins: FeedMargins = DEFAULT_MARGINS,
                  tcp_velocity_limit: float | None = None) -> ProgramSamples:
    """Run planned blocks (copies of them) from ``start`` [m, rad] to their end, collecting
    every setpoint; the first sample is the start.

    Raises:
        PlanningError: when the run fails or does not finish within ``max_time`` [s].
    """
    ip = Interpolator(p, dt, start, margins, tcp_velocity_limit)
    ip.load_compiled(copy_blocks(blocks), end, start)
    rows = [SetpointBatch(ip.q.copy()[None], ip.qd.copy()[None], ip.qdd.copy()[None],
                          np.array([int(ip.status)]), np.array([-1]))]
    limit = int(max_time / dt)
    cycles = 0
    while cycles < limit:
        rows.append(ip.step_many(min(SAMPLE_BATCH, limit - cycles)))
        cycles += rows[-1].cycles
        if ip.status == InterpStatus.ERROR:
            raise PlanningError(f"the program failed while running: {ip.error}")
        if not ip.busy and ip.status == InterpStatus.IDLE:
            break
    else:
        raise PlanningError(f"the program did not finish within {max_time} s")
    position = np.concatenate([r.position for r in rows])
    return ProgramSamples(
        t=np.arange(position.shape[0]) * dt,
        position=position,
        velocity=np.concatenate([r.velocity for r in rows]),
        acceleration=np.concatenate([r.acceleration for r in rows]),
        segment=np.concatenate([r.segment for r in rows]),
        status=np.concatenate([r.status for r in rows]),
    )


def sample_program(program: MotionProgram | Sequence[Segment], start: np.ndarray,
                   p: RobotParams = DEFAULT_PARAMS, dt: float = 0.0005,
                   max_time: float = 600.0, margins: FeedMargins = DEFAULT_MARGINS,
                   tcp_velocity_limit: float | None = None) -> ProgramSamples:
    """Plan a program from ``start`` [m, rad] and run it to its end, collecting every setpoint
    (:func:`sample_blocks`).

    Raises PlanningError for bad input (as :meth:`Interpolator.load`) or when the program does
    not finish within ``max_time``.
    """
    blocks, end = compile_program(program, np.asarray(start, dtype=float), p, margins,
                                  tcp_velocity_limit)
    return sample_blocks(blocks, end, start, p, dt, max_time, margins, tcp_velocity_limit)


__all__ = [
    "FiredEvent",
    "InterpStatus",
    "Interpolator",
    "ProgramSamples",
    "Progress",
    "Setpoint",
    "SetpointBatch",
    "compile_program",
    "copy_blocks",
    "sample_blocks",
    "sample_program",
]

