"""Planning benchmarks: ptp_plan, cp_duration, cp_path_error, limit_violations, cycle_time.

- ``ptp_plan``: µs per 7-DoF PTP plan with an MCS target (IK, checks, ruckig); peer: the raw
  ruckig call (fresh input and trajectory objects, the same joint start and target, numpy
  inputs, no position limits). Extra: ``peer_lists_value``, the same call fed Python lists and
  the position limits (the cheapest raw call for what the planner does), and its ratio.
- ``cp_duration``: total duration [s] of the reference CP paths at 100 % with our jerk-limited
  feed; peer: TOPP-RA (time-optimal, no jerk limit) on the same joint path with the same
  velocity and acceleration limits (axes, TCP speed and tangential acceleration, TCP normal
  acceleration). Extra: ``jerk_optimum_s``, a near-time-optimal law that also keeps the jerk
  limits (bench/_jerk_optimum.py, at ``JERK_SHARE`` of them), its ratio over TOPP-RA and ours
  over it: how much of the gap the jerk limits themselves cost.
- ``cp_path_error``: largest distance [µm] of the 2 kHz TCP samples (forward kinematics of the
  joint setpoints) from the exact geometry at the same path parameter.
- ``limit_violations``: samples (per axis and kind) above a velocity, acceleration or jerk limit
  by more than 1 %, by finite differences of the 2 kHz positions, over every benchmark motion
  (reference paths, random PTPs, override and stop changes).
- ``cycle_time``: µs of one ``Interpolator.step()`` (feed, path evaluation, IK of all axes)
  over the reference programs; p99 as value, p50 as an extra field.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from ruckig import InputParameter, Ruckig, Trajectory

from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.params import DEFAULT_PARAMS, RobotParams
from agebot_core.planning import (
    Circ,
    Interpolator,
    Lin,
    MotionProgram,
    Nurbs,
    Ptp,
    plan_ptp,
    plan_ptp_to,
    sample_blocks,
    simulate,
)
from agebot_core.planning.feedrate import PathTable, build_table
from agebot_core.planning.interpolator import _CpBlock, compile_program
from agebot_core.planning.paths import ORIENTATION_RADIUS
from bench._jerk_optimum import JERK_SHARE, jerk_optimum

P = DEFAULT_PARAMS
DT = 0.0005
HALF_PI = math.pi / 2


def _per_call_us(fn: Callable[[], object], number: int, repeat: int = 5) -> float:
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return float(np.median(runs))


def reference_programs() -> dict[str, tuple[np.ndarray, list]]:
    """The CP reference set: name -> (start joints, program)."""
    up = HALF_PI
    line_start = np.array([-1.3, 0.9, 0.8, up, 0.0, 0.0, 0.0])
    line = [Lin((-1.3, 0.9, 5.2, up, 0.1, -0.05, 0.2), speed=1.0)]
    circ_start = np.array([-1.25, 0.95, 2.5, up, 0.0, 0.0, 0.0])
    circle = [Circ(centre=(-1.0, 0.95, 2.5), angle=2 * math.pi, speed=1.0)]
    nurbs_start = np.array([-1.2, 0.8, 2.0, up, 0.0, 0.0, 0.0])
    pts = ((-1.1, 0.95, 2.15), (-0.9, 0.85, 2.2), (-1.05, 0.7, 2.35), (-1.25, 0.9, 2.4),
           (-1.1, 1.05, 2.6), (-0.9, 0.9, 2.55), (-1.0, 0.75, 2.8))
    nurbs = [Nurbs(pts, weights=(1, 1.5, 1, 2, 1, 1.5, 1), orientation=(up, 0.1, 0.1, -0.2),
                   speed=1.0)]
    # recipe-like: into the washing chamber, a cleaning pass with blended corners, an arc,
    # out again (MCS; the chamber's top centre is (-1.3, 0.9, 1.7))
    recipe_start = np.array([-1.3, 1.05, 1.3, up, 0.0, 0.0, 0.0])
    recipe = [
        Lin((-1.3, 0.75, 1.35, up, 0.0, 0.0, 0.0), speed=0.6, blend=0.03),
        Lin((-1.1, 0.75, 1.5, up, 0.15, 0.0, 0.0), speed=0.8, blend=0.03),
        Lin((-1.1, 0.75, 1.9, up, 0.15, 0.0, 0.0), speed=0.8, blend=0.03),
        Lin((-1.4, 0.75, 1.9, up, -0.15, 0.0, 0.0), speed=0.8, blend=0.03),
        Lin((-1.4, 0.75, 1.5, up, -0.15, 0.0, 0.0), speed=0.8, blend=0.03),
        Circ((-1.25, 0.75, 2.1, up, 0.0, 0.0, 0.1), via=(-1.5, 0.75, 1.85), speed=0.6,
             blend=0.03),
        Lin((-1.25, 1.05, 2.1, up, 0.0, 0.0, 0.0), speed=0.8),
    ]
    return {"line": (inverse_kinematics(line_start), line),
            "circle": (inverse_kinematics(circ_start), circle),
            "nurbs": (inverse_kinematics(nurbs_start), nurbs),
            "recipe": (inverse_kinematics(recipe_start), recipe)}


def _cp_tables(start: np.ndarray, program: list, p: RobotParams = P
               ) -> list[tuple[_CpBlock, PathTable]]:
    """The program's CP blocks, each with one feed table over its whole path (the peers'
    sampling of the block; the interpolator runs it window by window)."""
    blocks, _ = compile_program(MotionProgram.of(program), start, p)
    return [(b, build_table(b.path, p, b.plan.elbow)) for b in blocks if isinstance(b, _CpBlock)]


def _block_duration(block: _CpBlock, p: RobotParams = P) -> float:
    """Our feed's duration [s] of a CP block, run by the interpolator (its windows)."""
    q_start, _, q_end = block.plan.reach()
    return float(sample_blocks([block], q_end, q_start, p, DT).t[-1])


def _toppra_duration(block: _CpBlock, tab: PathTable, p: RobotParams = P) -> float:
    import toppra as ta
    import toppra.algorithm as algo
    import toppra.constraint as constraint

    logging.getLogger("toppra").setLevel(logging.ERROR)
    n = tab.nodes
    s = np.linspace(0.0, tab.length, n + 1)
    x, tcp = block.path.evaluate(s)
    sigma = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tcp, axis=0), axis=1))])
    path = ta.SplineInterpolator(s, np.column_stack([tab.q_nodes, sigma]))
    d1 = np.gradient(tcp, s, axis=0)
    d2 = np.gradient(d1, s, axis=0)
    sp = np.linalg.norm(d1, axis=1)
    tang = d1 / np.maximum(sp, 1e-12)[:, None]
    normal = np.linalg.norm(d2 - np.sum(d2 * tang, axis=1)[:, None] * tang, axis=1)
    u_normal = np.sqrt(p.tcp_max_acceleration / np.maximum(normal, 1e-12))
    ori = np.maximum(np.abs(np.gradient(x[:, 3], s)),
                     np.linalg.norm(np.gradient(x[:, 4:], s, axis=0), axis=1))
    speed = np.minimum(block.path.speed_at(s), p.tcp_max_velocity)
    # s-velocity limit from the programmed speed (TCP and turning) and the normal acceleration
    u_s = np.minimum(speed / np.maximum(np.maximum(sp, ORIENTATION_RADIUS * ori), 1e-12),
                     u_normal)

    def vlim(ss: np.ndarray) -> np.ndarray:
        ss = np.atleast_1d(ss)
        out = np.zeros((ss.size, 8, 2))
        out[:, :7, 0] = -p.max_velocity
        out[:, :7, 1] = p.max_velocity
        lim = np.interp(ss, s, u_s) * np.interp(ss, s, sp)  # on sigma = arc length
        lim = np.maximum(lim, 1e-6)
        out[:, 7, 0] = -lim
        out[:, 7, 1] = lim
        return out if out.shape[0] > 1 else out[0]

    alim = np.concatenate([p.max_acceleration, [p.tcp_max_acceleration]])
    cons = [constraint.JointVelocityConstraintVarying(vlim),
            constraint.JointAccelerationConstraint(np.column_stack([-alim, alim]))]
    grid = np.linspace(0.0, tab.length, min(3000, n + 1))
    inst = algo.TOPPRA(cons, path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(0, 0)
    if traj is None:  # pragma: no cover - TOPP-RA failed
        raise RuntimeError("TOPP-RA found no parametrization")
    return float(traj.duration)


def _violations(pos: np.ndarray, p: RobotParams = P) -> int:
    v = np.diff(pos, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    return int(np.sum(np.abs(v) > 1.01 * p.max_velocity)
               + np.sum(np.abs(a) > 1.01 * p.max_acceleration)
               + np.sum(np.abs(j) > 1.01 * p.max_jerk))


def _run_program(start: np.ndarray, program: list, actions: dict[int, Callable] | None = None,
                 timing: list[float] | None = None) -> tuple[np.ndarray, float]:
    """Step a program; returns the 2 kHz positions and the largest path error [m].

    The timed cycles run back to back, as the controller runs those of a frame; the path
    error of the CP samples is checked after the run (forward kinematics and the exact
    geometry between the timed cycles had put the bench's own work into their caches).
    """
    blocks, end = compile_program(MotionProgram.of(program), start, P)
    # every window planned before the run, as the controller's window planner has them
    # ready: a cycle is timed without the planning of a window in it
    ready = {(id(b), k): b.plan.window(k, b.first) for b in blocks if isinstance(b, _CpBlock)
             for k in range(1, b.plan.count)}
    ip = Interpolator(P, DT, start, windows=lambda b, k: ready[(id(b), k)])
    ip.load_compiled(blocks, end, start)
    pos = [ip.q.copy()]
    on_path: dict[_CpBlock, tuple[list[float], list[int]]] = {}
    k = 0
    while ip.busy:
        if actions and k in actions:
            actions[k](ip)
        t0 = time.perf_counter()
        sp = ip.step()
        if timing is not None:
            timing.append(time.perf_counter() - t0)
        pos.append(sp.position)
        blk = ip._active
        if isinstance(blk, _CpBlock) and blk.gen is not None:
            s_list, rows = on_path.setdefault(blk, ([], []))
            s_list.append(blk.s)
            rows.append(len(pos) - 1)
        k += 1
    positions = np.array(pos)
    err = 0.0
    for blk, (s_list, rows) in on_path.items():
        _, tcp = blk.path.evaluate(np.array(s_list))
        x = forward_kinematics(positions[rows])
        err = max(err, float(np.max(np.linalg.norm(x[:, :3] - tcp, axis=1))))
    return positions, err


def _ptp_bench() -> dict:
    rng = np.random.default_rng(7)
    n = 2000
    xs = np.column_stack([rng.uniform(-1.5, -0.6, n), rng.uniform(0.4, 1.3, n),
                          rng.uniform(0.5, 5.5, n), np.full(n, HALF_PI),
                          rng.uniform(-0.2, 0.2, n), rng.uniform(-0.2, 0.2, n),
                          rng.uniform(-0.3, 0.3, n)])
    q0 = inverse_kinematics(np.array([-1.3, 0.7, 2.0, HALF_PI, 0.0, 0.0, 0.0]))
    targets = [x for x in xs if _reachable(x)][:500]
    goals = [inverse_kinematics(x) for x in targets]
    otg = Ruckig(7)
    vmax, amax, jmax = P.max_velocity, P.max_acceleration, P.max_jerk
    it = iter(range(10**9))

    def ours() -> object:
        return plan_ptp_to(q0, targets[next(it) % len(targets)], "MCS")

    def raw() -> object:
        inp = InputParameter(7)
        inp.current_position = q0
        inp.target_position = goals[next(it) % len(goals)]
        inp.max_velocity = vmax
        inp.max_acceleration = amax
        inp.max_jerk = jmax
        traj = Trajectory(7)
        otg.calculate(inp, traj)
        return traj

    # the same call fed Python lists (ruckig converts them much faster than numpy arrays) and
    # with the position limits our planner must pass: the cheapest raw call for our inputs
    q0_l, goals_l = q0.tolist(), [g.tolist() for g in goals]
    lims = [a.tolist() for a in (vmax, amax, jmax, P.min_position, P.max_position)]

    def raw_lists() -> object:
        inp = InputParameter(7)
        inp.current_position = q0_l
        inp.target_position = goals_l[next(it) % len(goals_l)]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = lims[0], lims[1], lims[2]
        inp.min_position, inp.max_position = lims[3], lims[4]
        traj = Trajectory(7)
        otg.calculate(inp, traj)
        return traj

    ours_us, raw_us, lists_us = [], [], []
    for _ in range(5):  # interleaved, so all see the same machine load
        ours_us.append(_per_call_us(ours, 500, 1))
        raw_us.append(_per_call_us(raw, 500, 1))
        lists_us.append(_per_call_us(raw_lists, 500, 1))
    v, pv = float(np.median(ours_us)), float(np.median(raw_us))
    lv = float(np.median(lists_us))
    return {"name": "ptp_plan", "value": round(v, 2), "unit": "us", "peer": "ruckig raw call",
            "peer_value": round(pv, 2), "ratio": round(v / pv, 3), "target": "ratio <= 2",
            "targets": len(targets), "peer_lists_value": round(lv, 2),
            "ratio_lists": round(v / lv, 3)}


class Durations(NamedTuple):
    """Durations of one reference program [s], and how well its jerk optimum keeps the jerk."""

    ours: float
    """Our feed's."""
    toppra: float
    """TOPP-RA's (no jerk limit)."""
    jerk_optimum: float
    """The jerk-limited near-optimum's (bench/_jerk_optimum.py)."""
    optimum_peak_jerk: float
    """Largest jerk over its limit of the optimum's 2 kHz resampling [-]."""
    optimum_over_share: float
    """Share of its 2 kHz samples more than 1 % over a jerk limit [-]."""


def _durations(refs: dict[str, tuple[np.ndarray, list]], p: RobotParams = P,
               jerk_share: float = JERK_SHARE) -> dict[str, Durations]:
    """Per reference program: our feed's, TOPP-RA's and the jerk optimum's durations under the
    limits of ``p`` (the optimum's at ``jerk_share`` of the jerk limits)."""
    per = {}
    for name, (start, program) in refs.items():
        ours = topp = best = peak = over = 0.0
        for block, table in _cp_tables(start, program, p):
            law = simulate(table, DT)
            ours += _block_duration(block, p)
            topp += _toppra_duration(block, table, p)
            t_opt, peak_b, over_b = jerk_optimum(block, table, law, p, jerk_share)
            best += t_opt
            peak = max(peak, peak_b)
            over = max(over, over_b)
        per[name] = Durations(ours, topp, best, peak, over)
    return per


def _totals(per: dict[str, Durations]) -> Durations:
    """Sums of :func:`_durations` over the reference programs [s] (the worst jerk figures)."""
    return Durations(*(sum(getattr(d, f) for d in per.values()) for f in Durations._fields[:3]),
                     max(d.optimum_peak_jerk for d in per.values()),
                     max(d.optimum_over_share for d in per.values()))


def _duration_fields(total: Durations, per: dict[str, Durations],
                     jerk_share: float = JERK_SHARE) -> dict[str, float]:
    """The jerk optimum's and the per-program figures of a ``cp_duration`` row."""
    row = {"jerk_optimum_s": round(total.jerk_optimum, 4), "jerk_optimum_share": jerk_share,
           "jerk_optimum_ratio": round(total.jerk_optimum / total.toppra, 4),
           "ratio_to_jerk_optimum": round(total.ours / total.jerk_optimum, 4),
           "jerk_optimum_peak_jerk": round(total.optimum_peak_jerk, 2),
           "jerk_optimum_over_share": round(total.optimum_over_share, 4)}
    for name, d in per.items():
        row[f"{name}_s"] = round(d.ours, 4)
        row[f"{name}_toppra_s"] = round(d.toppra, 4)
        row[f"{name}_jerk_optimum_s"] = round(d.jerk_optimum, 4)
        row[f"{name}_ratio"] = round(d.ours / d.toppra, 3)
    return row


def jerk_scaling(factors: list[float]) -> list[dict]:
    """``cp_duration`` with every axis jerk limit and the TCP jerk limit times each factor
    (docs/planning.md: how much of the gap to TOPP-RA the jerk limits cost); not part of
    ``make bench``: ``python -m bench.planning --jerk-scaling 1 3 10``."""
    rows = []
    refs = reference_programs()
    for k in factors:
        axes = tuple(dataclasses.replace(ax, max_jerk=ax.max_jerk * k) for ax in P.axes)
        p = dataclasses.replace(P, axes=axes, tcp_max_jerk=P.tcp_max_jerk * k)
        per = _durations(refs, p)
        total = _totals(per)
        rows.append({"name": "cp_duration_jerk_scaled", "jerk_factor": k,
                     "value": round(total.ours, 4), "unit": "s",
                     "peer_value": round(total.toppra, 4),
                     "ratio": round(total.ours / total.toppra, 4),
                     **_duration_fields(total, per)})
    return rows


def jerk_shares(shares: list[float]) -> list[dict]:
    """``cp_duration`` with the jerk optimum at each share of the jerk limits (docs/planning.md:
    the bracket of what the limits allow); not part of ``make bench``:
    ``python -m bench.planning --jerk-share 1 0.8``."""
    refs = reference_programs()
    rows = []
    for share in shares:
        per = _durations(refs, P, share)
        total = _totals(per)
        rows.append({"name": "cp_duration", "value": round(total.ours, 4), "unit": "s",
                     "peer_value": round(total.toppra, 4),
                     "ratio": round(total.ours / total.toppra, 4),
                     **_duration_fields(total, per, share)})
    return rows


def _reachable(x: np.ndarray) -> bool:
    try:
        inverse_kinematics(x)
    except ValueError:
        return False
    return True


def run() -> list[dict]:
    """All planning benchmarks (docs/benchmarks.md)."""
    rows = [_ptp_bench()]
    refs = reference_programs()
    per = _durations(refs)
    total = _totals(per)
    row = {"name": "cp_duration", "value": round(total.ours, 4), "unit": "s",
           "peer": "toppra (no jerk limit)", "peer_value": round(total.toppra, 4),
           "ratio": round(total.ours / total.toppra, 4), "target": "ratio <= 1.15",
           **_duration_fields(total, per)}
    rows.append(row)

    # the reference programs at 2 kHz: path error, limits, cycle time
    timing: list[float] = []
    violations = 0
    worst_err = 0.0
    samples = 0
    gc.collect()
    for start, program in refs.values():
        pos, err = _run_program(start, program, timing=timing)
        violations += _violations(pos)
        worst_err = max(worst_err, err)
        samples += len(pos)
    # a recipe-like program with PTPs, override changes, a pause and a stop
    start, program = refs["recipe"]
    home = inverse_kinematics(np.array([-1.3, 1.05, 1.3, HALF_PI, 0.0, 0.0, 0.0]))
    mixed = [Ptp(tuple(forward_kinematics(start)), "MCS", speed=0.8, blend=0.05), *program,
             Ptp(tuple(home), speed=1.0)]
    far = inverse_kinematics(np.array([-1.0, 0.9, 3.5, HALF_PI, 0.1, 0.0, 0.0]))
    actions: dict[int, Callable] = {
        1500: lambda ip: ip.set_override(0.3), 2500: lambda ip: ip.set_override(1.0),
        4000: lambda ip: ip.pause(), 5000: lambda ip: ip.resume(),
        7000: lambda ip: ip.set_override(0.6), 7600: lambda ip: ip.set_override(1.0)}
    pos, err = _run_program(far, mixed, actions, timing)
    violations += _violations(pos)
    samples += len(pos)
    stop_run, _ = _run_program(start, program, {3000: lambda ip: ip.stop()})
    violations += _violations(stop_run)
    samples += len(stop_run)
    # random PTPs from rest and from a moving state
    rng = np.random.default_rng(11)
    lo = P.min_position + np.array([0.1, 0.3, 0.3, 0.3, 0.03, 0.03, 0.03])
    hi = P.max_position - np.array([0.1, 0.3, 0.3, 0.3, 0.03, 0.03, 0.03])
    for _ in range(30):
        q0, q1 = rng.uniform(lo, hi), rng.uniform(lo, hi)
        traj = plan_ptp(q0, q1, P, dt=DT)
        times = np.minimum(np.arange(int(traj.duration / DT) + 2) * DT, traj.duration)
        violations += _violations(traj.sample(times)[0])
        samples += times.size
    rows.append({"name": "cp_path_error", "value": round(worst_err * 1e6, 4), "unit": "um",
                 "target": "<= 10"})
    rows.append({"name": "limit_violations", "value": violations, "unit": "count",
                 "samples": samples, "target": "== 0"})
    us = np.asarray(timing) * 1e6
    rows.append({"name": "cycle_time", "value": round(float(np.percentile(us, 99)), 2),
                 "unit": "us", "p50": round(float(np.percentile(us, 50)), 2),
                 "p999": round(float(np.percentile(us, 99.9)), 2),
                 "max": round(float(us.max()), 1), "cycles": int(us.size),
                 "target": "p99 <= 100"})
    return rows


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys

    if sys.argv[1:2] == ["--jerk-scaling"]:
        for r in jerk_scaling([float(a) for a in sys.argv[2:]] or [1.0, 3.0, 10.0]):
            print(json.dumps(r))
    elif sys.argv[1:2] == ["--jerk-share"]:
        for r in jerk_shares([float(a) for a in sys.argv[2:]] or [1.0, JERK_SHARE]):
            print(json.dumps(r))
    else:
        for r in run():
            print(json.dumps(r))
