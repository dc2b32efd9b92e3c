"""Cell benchmarks through real processes: rt_loop, sim_rtf, api_rtt (docs/benchmarks.md)."""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cellproc import CLEAR_POSE, Cell

TARGETS = ([600.0, -10.0, 65.0, 25.0, 63.6387, 63.6387, 63.6387],
           [2500.0, 10.0, 55.0, 35.0, 63.6387, 63.6387, 63.6387])
"""PTP targets [mm, deg] high over the chambers: the moves from the clear pose to the first and
between them keep the gripper and its part clear of every wall."""


def _rt_loop(seconds: float = 10.0) -> list[dict]:
    with tempfile.TemporaryDirectory() as tmp:
        cell = Cell(Path(tmp))
        try:
            robot = cell.wait_ready(90.0)
            time.sleep(1.0)
            robot.acquire()
            robot.enable()
            ts = []
            for _ in range(300):
                t0 = time.perf_counter()
                robot.call("state")
                ts.append(time.perf_counter() - t0)
            rtt = np.array(ts) * 1e3
            robot.move_ptp(CLEAR_POSE, speed=0.5)  # d1 runs the belt clear of the walls
            time.sleep(0.3)  # settled
            # jog latency: press to the first measured motion in the state publications
            first: list[float] = []
            sub = robot.subscribe_state(lambda s: first.append(time.perf_counter())
                                        if abs(s["joint_velocities"][0]) > 1.0 else None)
            robot.set_mode("t1")  # jogging is a T1 function
            t_press = time.perf_counter()
            with robot.jog("d1", 0.5):
                time.sleep(0.4)
            sub.close()
            latency_ms = (first[0] - t_press) * 1e3 if first else None
            time.sleep(0.6)
            robot.set_mode("auto")  # the moves below at their programmed speed
            s0 = robot.state()
            misses0 = s0["deadline_misses"]
            samples0 = s0["loop"]["samples"]
            t_end = time.monotonic() + seconds
            k = 0
            while time.monotonic() < t_end:
                robot.move_ptp(TARGETS[k % 2], speed=0.6)
                k += 1
            s1 = robot.state()
            samples = (s1["loop"]["samples"] - samples0) * 7
            misses = s1["deadline_misses"] - misses0
            robot.close()
        finally:
            cell.stop()
    return [
        {"name": "rt_loop", "value": 100.0 * misses / max(samples, 1), "unit": "%",
         "deadline_misses": misses, "samples": samples, "moves": k,
         "jitter_p50_us": s1["loop"]["jitter_p50_us"], "jitter_p99_us": s1["loop"]["jitter_p99_us"],
         "latency_ms": latency_ms, "target": "<= 0.1 % and jitter p99 <= 200 us"},
        {"name": "api_rtt", "value": float(np.percentile(rtt, 50)), "unit": "ms",
         "p99": float(np.percentile(rtt, 99)), "calls": len(rtt), "target": "p50 <= 1 ms"},
    ]


def _sim_rtf(program_s: float = 60.0) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cell = Cell(Path(tmp), virtual_time=True)
        try:
            robot = cell.wait_ready(90.0)
            robot.acquire()
            robot.enable()
            sim = 0.0
            wall0 = time.perf_counter()
            k = 0
            while sim < program_s:
                sim += robot.move_ptp(TARGETS[k % 2], speed=0.6)["duration_s"]
                k += 1
            wall = time.perf_counter() - wall0
            robot.close()
        finally:
            cell.stop()
    return {"name": "sim_rtf", "value": sim / wall, "unit": "x", "simulated_s": sim,
            "wall_s": wall, "moves": k, "target": ">= 10"}


def run() -> list[dict]:
    return [*_rt_loop(), _sim_rtf()]
