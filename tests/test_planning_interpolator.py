"""Interpolator: CP and PTP programs at 2 kHz, override, pause, stop, E-stop, blends, errors.

Every property samples the setpoints the controller would get and checks, by finite
differences of the 2 kHz positions, that no axis exceeds its velocity, acceleration or jerk
limit (1 % tolerance), that CP samples stay on the geometry (10 µm) and that the ends are exact.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from agebot_core.errors import PlanningError
from agebot_core.frames import Frame
from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS as P
from agebot_core.planning import (
    Circ,
    Dwell,
    Interpolator,
    InterpStatus,
    IoEvent,
    Lin,
    Nurbs,
    Ptp,
    sample_program,
)
from agebot_core.planning.paths import circle_through, line_path, nurbs_path

DT = 0.0005
TOL = 1.01
X0 = np.array([-1.2, 0.85, 2.5, math.pi / 2, 0.0, 0.0, 0.0])
SETTINGS = settings(max_examples=12, deadline=None,
                    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow])


def _run(ip: Interpolator, max_steps: int = 40000, actions: dict[int, object] | None = None
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[InterpStatus], list[int]]:
    """Step until idle (or max_steps); ``actions[k]`` is called before step k."""
    pos = [ip.q.copy()]
    vel = [ip.qd.copy()]
    acc = [ip.qdd.copy()]
    status: list[InterpStatus] = []
    segs: list[int] = []
    for k in range(max_steps):
        if actions and k in actions:
            actions[k]()  # type: ignore[operator]
        sp = ip.step()
        pos.append(sp.position)
        vel.append(sp.velocity)
        acc.append(sp.acceleration)
        status.append(sp.status)
        segs.append(sp.segment)
        if not ip.busy and (not actions or k > max(actions)):
            break
    return np.array(pos), np.array(vel), np.array(acc), status, segs


def _assert_limits(pos: np.ndarray, vel: np.ndarray | None = None,
                   acc: np.ndarray | None = None) -> None:
    assert np.all(np.isfinite(pos))
    v = np.diff(pos, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    worst = (np.abs(v).max(axis=0) / P.max_velocity, np.abs(a).max(axis=0) / P.max_acceleration,
             np.abs(j).max(axis=0) / P.max_jerk)
    assert worst[0].max() <= TOL, f"velocity {worst[0]}"
    assert worst[1].max() <= TOL, f"acceleration {worst[1]}"
    assert worst[2].max() <= TOL, f"jerk {worst[2]}"
    if vel is not None:
        assert np.all(np.isfinite(vel)) and np.all(np.abs(vel) <= TOL * P.max_velocity)
    if acc is not None:
        assert np.all(np.isfinite(acc)) and np.all(np.abs(acc) <= TOL * P.max_acceleration)


def _tcp(pos: np.ndarray) -> np.ndarray:
    return forward_kinematics(pos)[:, :3]


def _path_error(tcp: np.ndarray, geo: object) -> float:
    """Largest distance [m] of the samples from the exact geometry.

    The distance to the polyline through 40,001 points of the geometry (its two segments at
    the nearest point): a chord of 1/40,000 of a path up to 1 m long lies within 0.1 µm of a
    curve of 1 mm radius, the tightest the feed follows.
    """
    length = geo.length  # type: ignore[attr-defined]
    pts = geo.tcp(np.linspace(0.0, length, 40001))  # type: ignore[attr-defined]
    _, idx = cKDTree(pts).query(tcp)
    best = np.full(tcp.shape[0], np.inf)
    for first in (idx - 1, idx):
        lo = np.clip(first, 0, pts.shape[0] - 2)
        a, ab = pts[lo], pts[lo + 1] - pts[lo]
        t = np.einsum("ij,ij->i", tcp - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab),
                                                              1e-300)
        foot = a + np.clip(t, 0.0, 1.0)[:, None] * ab
        best = np.minimum(best, np.linalg.norm(tcp - foot, axis=1))
    return float(best.max())


def _start(ip_x: np.ndarray = X0) -> Interpolator:
    return Interpolator(P, DT, inverse_kinematics(ip_x))


offset = st.floats(-0.25, 0.25)
ori = st.floats(-0.15, 0.15)


@st.composite
def cp_segments(draw: st.DrawFn) -> tuple[object, object]:
    """A random LIN, CIRC or NURBS from X0 with the exact geometry to compare against."""
    kind = draw(st.sampled_from(["lin", "circ", "nurbs"]))
    speed = draw(st.floats(0.1, 1.0))
    d = np.array([draw(offset), draw(offset), draw(offset)])
    assume(np.linalg.norm(d) > 0.05)
    end = X0 + np.concatenate([d, [draw(ori), draw(ori), draw(ori), draw(ori)]])
    if kind == "lin":
        return Lin(tuple(end), speed=speed), line_path(X0, end)
    if kind == "circ":
        mid = X0[:3] + 0.5 * d + np.array([draw(offset), draw(offset), draw(offset)]) * 0.5
        try:
            arc = circle_through(X0, mid, end)
        except PlanningError:
            assume(False)
        assume(arc.radius < 1.0)
        return Circ(tuple(end), via=tuple(mid), speed=speed), arc
    # 2..4 inner points and the end; the start is put in front of them (nurbs_path), so every
    # point keeps 20 mm from the one before it (a first point on the start would count as the
    # start and leave a cubic with too few points)
    pts = [tuple(X0[:3] + np.array([draw(offset), draw(offset), draw(offset)]))
           for _ in range(draw(st.integers(2, 4)))]
    pts.append(tuple(end[:3]))
    chain = np.array([X0[:3], *pts])
    legs = np.diff(chain, axis=0)
    assume(np.linalg.norm(legs, axis=1).min() > 0.02)
    # a control polygon may double back: its near-cusps are refused (_load_or_skip)
    geo = nurbs_path(X0, np.array(pts), degree=3, end_orientation=end[3:])
    return Nurbs(tuple(pts), orientation=tuple(end[3:]), speed=speed), geo


def _load_or_skip(ip: Interpolator, program: list) -> None:
    """Load, or drop the example when the planner refuses it for a legitimate reason.

    Random geometry may leave the workspace, and a NURBS whose control polygon doubles back
    may turn tighter than MIN_TURN_RADIUS (refused before any motion, by design).
    """
    try:
        ip.load(program)
    except PlanningError as exc:
        text = str(exc)
        assert (any(w in text for w in ("unreachable", "outside", "singular", "jump"))
                or re.search(r"the TCP path turns with a radius of .* below the smallest turn "
                             r"radius the feed can follow", text)), text
        assume(False)


@SETTINGS
@given(cp_segments())
def test_cp_path_limits_geometry_and_exact_end(case: tuple[object, object]) -> None:
    seg, geo = case
    ip = _start()
    _load_or_skip(ip, [seg])
    pos, vel, acc, status, _ = _run(ip)
    assert status[-1] == InterpStatus.IDLE
    _assert_limits(pos, vel, acc)
    assert _path_error(_tcp(pos), geo) <= 10e-6
    target = inverse_kinematics(geo.end_x)  # type: ignore[attr-defined]
    assert np.abs(pos[-1] - target).max() < 1e-9
    assert np.all(vel[-1] == 0.0) and np.all(acc[-1] == 0.0)


def test_a_fast_nurbs_comes_to_rest_at_its_end_within_the_limits() -> None:
    """Its end's brake curve rises above U 130 mm before the end, where no entry into it is
    valid: the nodes before must still be able to stop by the end (with B at U there, 0.99 m/s,
    the feed reaches the end at 0.36 m/s)."""
    seg = Nurbs(((-1.2, 1.1, 2.5), (-0.95, 0.85, 2.5), (-1.2, 0.6, 2.75)),
                orientation=(math.pi / 2, 0.0, 0.0, 0.0), speed=1.0)
    ip = _start()
    ip.load([seg])
    pos, vel, acc, status, _ = _run(ip)
    assert status[-1] == InterpStatus.IDLE
    _assert_limits(pos, vel, acc)


@SETTINGS
@given(cp_segments(), st.lists(st.tuples(st.integers(1, 4000), st.floats(0.0, 1.0)),
                               min_size=1, max_size=5),
       st.one_of(st.none(), st.integers(1, 5000)))
def test_override_and_stop_never_breach_a_limit(case: tuple[object, object],
                                                changes: list[tuple[int, float]],
                                                stop_at: int | None) -> None:
    seg, geo = case
    ip = _start()
    _load_or_skip(ip, [seg])
    actions: dict[int, object] = {k: (lambda f=f: ip.set_override(f)) for k, f in changes}
    if stop_at is not None:
        actions[stop_at] = ip.stop
    actions[max(actions) + 1] = lambda: ip.set_override(1.0)
    pos, vel, acc, status, _ = _run(ip, 60000, actions)
    _assert_limits(pos, vel, acc)
    assert _path_error(_tcp(pos), geo) <= 10e-6
    assert not ip.busy and status[-1] == InterpStatus.IDLE
    if stop_at is None:
        assert np.abs(pos[-1] - inverse_kinematics(geo.end_x)).max() < 1e-9  # type: ignore


SHORT_END = X0 + np.array([0.0, 0.0, 0.07, 0.0, 0.0, 0.0, 0.0])
"""End of a 70 mm line, so short that the feed is still speeding up when it is stopped."""


def _edge_cycle(brake: Callable[[Interpolator], None]) -> int:
    """The first cycle at which ``brake`` (a stop or an override of 0), asked while speeding up
    on the short line, brings the robot to rest on the line's end and not short of it: the
    fastest brake from there ends right at the end (bisection over the cycle)."""
    target = inverse_kinematics(SHORT_END)

    def rests_on_end(k: int) -> bool:
        ip = _start()
        ip.load([Lin(tuple(SHORT_END), speed=1.0)])
        pos, *_ = _run(ip, 3000, {k: lambda: brake(ip), 2999: lambda: None})
        return bool(np.abs(pos[-1] - target).max() < 1e-9)

    lo, hi = 1, 1000
    assert not rests_on_end(lo) and rests_on_end(hi)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if rests_on_end(mid) else (mid, hi)
    return hi


def test_a_stop_whose_brake_ends_at_the_end_of_the_path_lands_on_it() -> None:
    """A stop asked while speeding up on a short line: the fastest brake ends right at the end.

    B holds on its grid only, so such a brake ended 76 µm past the end, where the path stops
    short: a 389 % acceleration spike on d1 (found by the property below in CI). The stop now
    lands on the end exactly, in limits. The cycle of that stop depends on the feed's profile,
    so it is searched for.
    """
    k = _edge_cycle(lambda ip: ip.stop())
    ip = _start()
    ip.load([Lin(tuple(SHORT_END), speed=1.0)])
    pos, vel, acc, status, _ = _run(ip, 4000, {k: ip.stop})
    assert InterpStatus.STOPPING in status and status[-1] == InterpStatus.IDLE
    _assert_limits(pos, vel, acc)
    assert np.abs(pos[-1] - inverse_kinematics(SHORT_END)).max() < 1e-9
    assert _path_error(_tcp(pos), line_path(X0, SHORT_END)) <= 10e-6


def test_a_hold_by_override_0_whose_brake_ends_at_the_end_of_the_path_lands_on_it() -> None:
    """The same short line, held by override 0 while speeding up: its brake too ends right at
    the end. Only stops landed there, so this brake left B's grid and ended 75 µm past the
    end (a 389 % acceleration spike on d1, found by the property below in CI).
    """
    k = _edge_cycle(lambda ip: ip.set_override(0.0))
    ip = _start()
    ip.load([Lin(tuple(SHORT_END), speed=1.0)])
    pos, vel, acc, status, _ = _run(ip, 4000, {k: lambda: ip.set_override(0.0),
                                               k + 800: lambda: ip.set_override(1.0)})
    assert status[-1] == InterpStatus.IDLE
    _assert_limits(pos, vel, acc)
    assert np.abs(pos[-1] - inverse_kinematics(SHORT_END)).max() < 1e-9
    assert _path_error(_tcp(pos), line_path(X0, SHORT_END)) <= 10e-6


def test_pause_holds_on_the_path_and_resume_reaches_the_target() -> None:
    end = X0 + np.array([0.2, 0.1, 0.4, 0.1, 0.1, 0.0, 0.0])
    ip = _start()
    ip.load([Lin(tuple(end), speed=0.8)])
    pos, vel, acc, status, _ = _run(ip, 20000, {300: ip.pause, 1500: ip.resume})
    assert InterpStatus.PAUSED in status
    held = [k for k, s in enumerate(status) if s == InterpStatus.PAUSED]
    assert np.ptp(pos[held[0] + 1: held[-1] + 1], axis=0).max() == 0.0
    assert np.all(vel[held[-1]] == 0.0)
    _assert_limits(pos, vel, acc)
    assert np.abs(pos[-1] - inverse_kinematics(end)).max() < 1e-9
    assert _path_error(_tcp(pos), line_path(X0, end)) <= 10e-6


def test_the_blocks_that_ran_go_to_the_free_hook_their_windows_first() -> None:
    freed: list[list[object]] = []
    ip = Interpolator(P, DT, position=inverse_kinematics(X0), free=freed.append)
    ip.load([Lin(tuple(X0 + np.array([0.1, 0.0, 0.0, 0, 0, 0, 0])), speed=0.5)])
    ip.step()
    ip.release()  # busy: nothing goes
    assert freed == []
    while ip.busy:
        ip.step()
    # the block's window and feed go when it ends, the block itself once at rest
    assert len(freed) == 1 and [type(x).__name__ for x in freed[0]] == ["Window",
                                                                      "FeedrateGenerator"]
    ip.release()
    assert len(freed) == 2 and len(freed[1]) == 1  # the LIN's block, handed over
    assert getattr(freed[1][0], "plan", None) is not None
    ip.release()  # nothing more to hand over
    assert len(freed) == 2


def test_estop_is_the_fastest_stop_in_limits_and_latches() -> None:
    end = X0 + np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    ip = _start()
    ip.load([Lin(tuple(end), speed=1.0)])
    pos, vel, acc, status, _ = _run(ip, 4000, {1500: ip.estop})
    k = 1500
    assert np.abs(vel[k]).max() > 0.5  # it was moving fast
    _assert_limits(pos[k - 2:], vel[k:], acc[k:])
    assert status[-1] == InterpStatus.ESTOP and np.all(vel[-1] == 0.0)
    # d1 at 1 m/s stops as fast as its 3 m/s^2 and 30 m/s^3 allow: about 0.43 s
    still = int(np.flatnonzero(np.abs(vel[:, 0]) > 1e-9)[-1])
    assert (still - k) * DT < 0.5
    with pytest.raises(PlanningError, match="E-stop is latched"):
        ip.load([Lin(tuple(X0))])
    ip.reset()
    assert ip.status == InterpStatus.IDLE


def test_blend_flies_through_the_zone_and_zero_zone_stops_exactly() -> None:
    a = X0 + np.array([0.0, 0.0, 0.4, 0, 0, 0, 0])
    b = a + np.array([0.3, 0.0, 0.0, 0, 0, 0, 0])
    for zone in (0.0, 0.04):
        ip = _start()
        ip.load([Lin(tuple(a), speed=0.8, blend=zone), Lin(tuple(b), speed=0.8)])
        pos, vel, acc, _, _ = _run(ip)
        _assert_limits(pos, vel, acc)
        tcp = _tcp(pos)
        near = np.linalg.norm(tcp - a[:3], axis=1)
        k = int(np.argmin(near))
        speed = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / DT
        if zone == 0.0:
            assert near[k] < 10e-6 and np.all(vel[k] == 0.0)  # at rest on the corner
        else:
            assert 0.001 < near[k] <= 0.5 * zone
            assert speed[k - 1] > 0.1  # no stop at the corner
        assert np.abs(pos[-1] - inverse_kinematics(b)).max() < 1e-9


def test_ptp_flies_into_a_cp_segment_and_events_fire_once() -> None:
    a = X0 + np.array([0.1, 0.0, 0.3, 0, 0, 0, 0])
    b = a + np.array([0.0, 0.0, 0.3, 0, 0, 0, 0])
    c = b + np.array([0.2, 0.0, 0.0, 0, 0, 0, 0])
    ip = Interpolator(P, DT, inverse_kinematics(X0 + np.array([0, 0.1, -0.4, 0, 0, 0, 0])))
    ip.load([Ptp(tuple(a), "MCS", blend=0.03), Lin(tuple(b), speed=0.5, blend=0.03),
             IoEvent("spray", True), Lin(tuple(c), speed=0.5), Dwell(0.1),
             IoEvent("spray", False)])
    pos, vel, acc, _, segs = _run(ip)
    _assert_limits(pos, vel, acc)
    events = ip.pop_events()
    assert [(e.segment, e.event.value) for e in events] == [(2, True), (5, False)]
    # the PTP does not stop at the LIN's start: joint speed stays up around the hand-over
    hand = segs.index(1)
    assert np.abs(vel[hand]).max() > 0.05
    running = [s for s in segs if s >= 0]
    assert running == sorted(running)


def test_progress_reports_segment_fraction_and_remaining_time() -> None:
    a = X0 + np.array([0.0, 0.0, 0.3, 0, 0, 0, 0])
    b = a + np.array([0.2, 0.0, 0.0, 0, 0, 0, 0])
    ip = _start()
    ip.load([Lin(tuple(a), speed=0.5), Dwell(0.2), Lin(tuple(b), speed=0.5)])
    first = ip.progress.remaining_time
    seen = []
    while ip.busy:
        ip.step()
        pr = ip.progress
        seen.append((pr.segment, pr.fraction, pr.remaining_time))
    segs = [s for s, _, _ in seen if s >= 0]
    assert segs == sorted(segs) and set(segs) == {0, 1, 2}
    assert all(0.0 <= f <= 1.0 for _, f, _ in seen)
    assert seen[-1][2] == 0.0
    total = len(seen) * DT
    assert 0.6 * total < first < 1.6 * total


def test_replace_starts_a_ptp_from_the_moving_state() -> None:
    end = X0 + np.array([0.0, 0.0, 1.0, 0, 0, 0, 0])
    ip = _start()
    ip.load([Lin(tuple(end), speed=1.0)])
    goal = inverse_kinematics(X0 + np.array([0.1, 0.2, 0.3, 0, 0.1, 0, 0]))
    with pytest.raises(PlanningError, match="must begin with a PTP"):
        for _ in range(600):
            ip.step()
        ip.replace([Lin(tuple(X0))])
    pos, vel, acc, _, _ = _run(ip, 20000, {0: lambda: ip.replace([Ptp(tuple(goal))])})
    assert np.abs(vel[0]).max() > 0.3
    _assert_limits(pos, vel, acc)
    assert np.abs(pos[-1] - goal).max() < 1e-12


def test_jog_stays_inside_the_joint_range_and_ramps_to_rest() -> None:
    q = inverse_kinematics(X0)
    q[0] = P.max_position[0] - 0.05
    ip = Interpolator(P, DT, q)
    ip.jog(np.array([1.0, 0, 0, 0, 0, 0, 0]))
    pos, vel, acc, _, _ = _run(ip, 3000, {2000: lambda: ip.jog(np.zeros(7))})
    assert pos[:, 0].max() <= P.max_position[0]
    _assert_limits(pos, vel, acc)
    assert ip.status == InterpStatus.IDLE and np.all(vel[-1] == 0.0)
    ip.load([Lin(tuple(X0 + np.array([0, 0, -0.1, 0, 0, 0, 0])))])
    with pytest.raises(PlanningError, match="cannot jog while a program runs"):
        ip.jog(np.zeros(7))


@pytest.mark.parametrize(("program", "message"), [
    (lambda: [Lin((-3.0, 0.85, 2.5, math.pi / 2, 0, 0, 0))],
     r"segment 0 \(LIN\) at .* mm along the path: X = .* is unreachable"),
    (lambda: [Lin(tuple(X0 + np.array([0, 0, 3.8, 0, 0, 0, 0])))],
     r"segment 0 \(LIN\) at 350\d\.\d mm along the path: X = .* needs d1 = 600\d\.\d mm is "
     r"outside 0\.\.6000 mm"),
    (lambda: [Ptp((1.0, 0.0, 3.0, 0.0, 0.06, 0.06, 0.06))],
     r"segment 0 \(PTP\): target: th2 = 171\.9 deg is outside -150\.\.150 deg"),
    (lambda: [Lin(tuple(X0 + np.array([0, 0, 0.1, 0, 0, 0, 0]))),
              Ptp((-3.0, 0.85, 2.5, 0, 0, 0, 0), "MCS")],
     r"segment 1 \(PTP\): target X = \[-3000, .* is unreachable"),
    (lambda: [Circ(tuple(X0 + np.array([0, 0, 0.4, 0, 0, 0, 0])),
                   via=tuple(X0[:3] + np.array([0, 0, 0.2])))],
     r"segment 0 \(CIRC\): via = \(-1200\.000, 850\.000, 2700\.000\) mm is collinear"),
    (lambda: [Lin(tuple(X0 + np.array([0, 0, 0.1, 0, 0, 0, 0])), speed=1.5)],
     r"segment 0 \(LIN\): speed = 1500 mm/s is above the TCP limit 1000 mm/s"),
    (lambda: [Nurbs(((-1.0, 0.85, 2.5), (-1.0, 0.9, 2.6), (-1.1, 0.9, 2.7)),
                    knots=(0, 0, 0, 1, 1, 1), degree=2)],
     r"segment 0 \(NURBS\): control_points\[0\] = .* mm from the start"),
    (lambda: [Ptp(tuple(X0), "PCS", Frame("w", (-1.0, 0.0, 0.0)))],
     r"segment 0 \(PTP\): target X = .* is unreachable"),
])
def test_bad_programs_are_refused_before_any_motion(program: object, message: str) -> None:
    ip = _start()
    q_before = ip.q.copy()
    with pytest.raises(PlanningError, match=message):
        ip.load(program())  # type: ignore[operator]
    assert not ip.busy and ip.status == InterpStatus.IDLE
    ip.step()
    assert np.array_equal(ip.q, q_before)


def test_sample_program_runs_a_recipe_like_sequence() -> None:
    frame = Frame("washing", (-1.3, 0.9, 1.7))
    down = (0.0, -0.15, 0.0, math.pi / 2, 0.0, 0.0, 0.0)
    program = [
        Ptp((0.0, 0.1, 0.0, math.pi / 2, 0.0, 0.0, 0.0), "PCS", frame, speed=0.8, blend=0.05),
        Lin(down, "PCS", frame, speed=0.4, blend=0.02),
        Lin((0.2, -0.15, 0.2, math.pi / 2, 0.15, 0.0, 0.0), "PCS", frame, speed=0.6, blend=0.02),
        Circ((0.0, -0.15, 0.4, math.pi / 2, 0.0, 0.0, 0.0), via=(-0.1, -0.15, 0.2), frame="PCS",
             pcs=frame, speed=0.5, blend=0.02),
        Lin((0.0, 0.1, 0.4, math.pi / 2, 0.0, 0.0, 0.0), "PCS", frame, speed=0.8),
    ]
    samples = sample_program(program, inverse_kinematics(X0))  # type: ignore[arg-type]
    _assert_limits(samples.position, samples.velocity, samples.acceleration)
    assert samples.segment.max() == 4
    assert samples.t[-1] > 1.0


def test_a_stalling_feed_is_reported_not_run_forever(broken_envelope: None) -> None:
    """A planner defect on purpose (B = 0 everywhere: no step is ever safe, the feed cannot
    get going) is reported as a stall of the segment, not run forever."""
    from agebot_core.planning.feedrate import STALL_TIME

    end = X0 + np.array([0.0, 0.0, 0.2, 0, 0, 0, 0])
    ip = _start()
    ip.load([Lin(tuple(end), speed=0.5)])
    _, _, _, status, _ = _run(ip, int(2 * STALL_TIME / DT))
    assert status[-1] == InterpStatus.ERROR and not ip.busy
    assert re.search(r"segment 0 \(LIN\) at .* mm along the path: the feed stalls", ip.error)
    with pytest.raises(PlanningError, match="the feed stalls"):
        sample_program([Lin(tuple(end), speed=0.5)], inverse_kinematics(X0))


NEAR_CUSP = ((-1.0527920833589404, 0.85, 2.5), (-1.2, 0.85, 2.5), (-1.0527920833589404, 0.85, 2.5),
             (-1.2, 0.85, 2.5), (-1.2, 0.6922202504622765, 2.5))
"""Control points (found by the CP property test) whose polygon doubles back: near-cusps."""


def test_a_near_cusp_nurbs_is_refused_before_any_motion() -> None:
    from agebot_core.planning.feedrate import MIN_TURN_RADIUS

    ip = _start()
    q_before = ip.q.copy()
    with pytest.raises(PlanningError) as info:
        ip.load([Nurbs(NEAR_CUSP, orientation=(math.pi / 2, 0.0, 0.0, 0.0), speed=0.5)])
    m = re.fullmatch(r"segment 0 \(NURBS\) at (\d+\.\d) mm along the path: the TCP path turns "
                     r"with a radius of less than 0\.001 mm, below the smallest turn radius the "
                     r"feed can follow, (\d\.\d{3}) mm: move the control points apart \(a "
                     r"control polygon that doubles back makes a near-cusp\), use a larger blend "
                     r"zone or an exact stop \(blend 0\) there", str(info.value))
    assert m, str(info.value)
    assert 0.0 < float(m[1]) < 352.0  # inside the path (352 mm long)
    assert float(m[2]) == MIN_TURN_RADIUS * 1e3
    assert not ip.busy and ip.status == InterpStatus.IDLE
    ip.step()
    assert np.array_equal(ip.q, q_before)


@pytest.mark.parametrize("zone", [0.05e-3, 0.4e-3])
def test_a_tiny_blend_zone_at_a_corner_is_refused_naming_the_blend(zone: float) -> None:
    a = X0 + np.array([0.0, 0.0, 0.1, 0, 0, 0, 0])
    b = a + np.array([0.1, 0.0, 0.0, 0, 0, 0, 0])
    ip = _start()
    with pytest.raises(PlanningError) as info:
        ip.load([Lin(tuple(a), speed=0.8, blend=zone), Lin(tuple(b), speed=0.8)])
    m = re.fullmatch(r"segment [01] \(LIN\) at (\d+\.\d) mm along the path: the TCP path "
                     r"turns with a radius of (\d\.\d{3}) mm, below the smallest turn radius "
                     r"the feed can follow, 1\.000 mm: the blend of segment 0 \(LIN\) into "
                     r"segment 1 \(LIN\) \(zone "
                     rf"{zone * 1e3:.3f} mm\) is too tight: use a larger blend zone or an exact "
                     r"stop \(blend 0\) there", str(info.value))
    assert m, str(info.value)
    assert abs(float(m[1]) - 100.0) <= zone * 1e3  # at the corner
    # a right-angle blend's tightest radius is about 0.77 of its zone
    assert 0.6 * zone <= float(m[2]) * 1e-3 <= 0.9 * zone
    assert not ip.busy


def test_a_small_blend_zone_above_the_radius_limit_keeps_the_axis_limits() -> None:
    a = X0 + np.array([0.0, 0.0, 0.1, 0, 0, 0, 0])
    b = a + np.array([0.1, 0.0, 0.0, 0, 0, 0, 0])
    ip = _start()
    ip.load([Lin(tuple(a), speed=0.8, blend=0.0015), Lin(tuple(b), speed=0.8)])
    pos, vel, acc, status, _ = _run(ip)
    assert status[-1] == InterpStatus.IDLE
    _assert_limits(pos, vel, acc)
    near = np.linalg.norm(_tcp(pos) - a[:3], axis=1).min()
    assert 0.0002 < near <= 0.00075  # it flew through the zone
    assert np.abs(pos[-1] - inverse_kinematics(b)).max() < 1e-9
