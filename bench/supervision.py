"""Run-time supervision benchmarks: ``supervision_us``, one row per check.

- ``check: "t1_speed"``: µs the loop spends per frame of 8 setpoints (4 ms at 2 kHz) on the T1
  speed supervision (``speed_bound`` of the frame's joint speeds against the running motion's
  gains, and the comparison); p99 over 20,000 frames. Target: the loop's cycle budget,
  ``cycle_time`` p99 + this / 8 <= 100 µs.
- ``check: "jog_reach"``: µs of one jog renewal's scan in the API thread (``jog_reach`` with the
  T1 speed limit: IK along the line ahead for a Cartesian jog, the collision contacts, the
  speed gains), for an ACS d1 jog towards a wall and an MCS y jog down onto one; p50 and p99
  over 200 scans each. It runs at each renewal (10-20 Hz), never in the loop; its horizon
  (0.3 s of travel plus the brake) covers the interval between renewals.
- ``check: "move_path"``: µs per second of motion for the check of a planned move in the API
  thread (the interpolator's samples against the cell every 1 ms, and the T1 gains every
  10 ms); a 1.2 m PTP along the belt.

The recipe pre-flight checks its samples with the same collision model and contacts
(``agebot_core.checks.collision``).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from agebot_core.checks.collision import CollisionModel
from agebot_core.checks.supervision import (
    jog_reach,
    motion_gains,
    path_collision,
    point_gains,
    speed_bound,
)
from agebot_core.kinematics import forward_kinematics, inverse_kinematics
from agebot_core.planning import Ptp, compile_program, sample_blocks
from agebot_core.units import joints_from_display
from server.bus.config import load_cell_config, load_robot_config

LOW = (100.0, 0.0, 90.0, 0.0, 63.6387, 63.6387, 63.6387)
"""Joints [mm, deg]: the part at the gripper 40 mm before the load station's entry wall."""
FRAME = 8
"""Setpoints per frame of the real-time loop (``FRAME_SAMPLES_RT``)."""


def _percentiles(us: list[float]) -> dict[str, float]:
    values = np.asarray(us)
    return {"p50": round(float(np.percentile(values, 50)), 2),
            "p99": round(float(np.percentile(values, 99)), 2)}


def run() -> list[dict[str, Any]]:
    p, _ = load_robot_config()
    model = CollisionModel.for_cell(load_cell_config(), p)
    limit = p.manual_tcp_velocity
    rows: list[dict[str, Any]] = []

    low = joints_from_display(np.array(LOW))
    gains = point_gains(p, low[None])[0]
    rng = np.random.default_rng(0)
    frames = rng.normal(0.0, 0.05, (20000, FRAME, 7))
    us = []
    for velocities in frames:
        t0 = time.perf_counter_ns()
        _ = float(speed_bound(gains, velocities).max()) > limit
        us.append((time.perf_counter_ns() - t0) / 1e3)
    rows.append({"name": "supervision_us", "check": "t1_speed", "value": _percentiles(us)["p99"],
                 "unit": "us per frame of 8 cycles", **_percentiles(us),
                 "target": "cycle_time p99 + value / 8 <= 100"})

    x = forward_kinematics(np.array(p.home), p)
    x[1], x[2] = 1.3, 0.21  # the wrist over the load station's entry wall
    above = inverse_kinematics(x, p)
    for label, theta, frame, axis, direction, horizon in (
            ("ACS d1 towards a wall", low, "ACS", 0, 1.0, 0.13),
            ("MCS y down onto a wall", above, "MCS", 1, -1.0, 0.13)):
        us = []
        for _ in range(200):
            t0 = time.perf_counter_ns()
            jog_reach(model, theta, frame, axis, direction, horizon, speed_limit=limit)
            us.append((time.perf_counter_ns() - t0) / 1e3)
        rows.append({"name": "supervision_us", "check": "jog_reach", "jog": label,
                     "value": _percentiles(us)["p99"], "unit": "us per renewal",
                     **_percentiles(us), "target": "<= 50000 (a renewal every 50-100 ms)"})

    target = np.array(p.home)
    target[0] += 1.2
    blocks, end = compile_program([Ptp(tuple(target), speed=1.0)], np.array(p.home), p)
    samples = sample_blocks(blocks, end, np.array(p.home), p)
    seconds = float(samples.t[-1])
    us = []
    for _ in range(5):
        t0 = time.perf_counter_ns()
        path_collision(model, samples)
        motion_gains(p, samples)
        us.append((time.perf_counter_ns() - t0) / 1e3 / seconds)
    rows.append({"name": "supervision_us", "check": "move_path", "value": round(min(us), 1),
                 "unit": "us per second of motion", "motion_s": round(seconds, 3),
                 "target": "<= 50000 (20x the motion's time)"})
    return rows
