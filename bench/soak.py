"""Soak: a real-time cell runs a recipe over and over for 10 minutes (docs/benchmarks.md).

Figures: recipe runs completed (the value), the drives' missed setpoint samples (in all and
while the robot moves: at rest a missed sample loses nothing), the largest
following error seen in the state publications [mm or deg], the resident memory growth of
every cell process from the first run to the end [MiB], the alarms raised and the runs that
did not complete. ``AGEBOT_SOAK_S`` shortens the run (e.g. 60 for a quick look); the 10-minute
run is not part of ``make test``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cellproc import ROOT, Cell

SOAK_S = 600.0
"""Default duration [s]."""
RECIPE = ROOT / "recipes" / "rinse-dry.yaml"
MAX_FAILED_RUNS = 5
"""The soak gives up after this many failed runs (the row says so)."""


def _rss_mib(pids: dict[str, int]) -> dict[str, float]:
    """Resident memory [MiB] of each named process (absent ones are left out)."""
    out: dict[str, float] = {}
    for name, pid in pids.items():
        try:
            with open(f"/proc/{pid}/status") as f:
                for line in f:
                    if line.startswith("VmRSS:"):
                        out[name] = int(line.split()[1]) / 1024.0
        except OSError:
            continue
    return out


def _cell_pids(cell: Cell) -> dict[str, int]:
    pids = {"serve": cell.process.pid, "controller": cell.controller_pid()}
    for axis in ("d1", "th1", "th2", "th3", "l1", "l2", "l3"):
        pids[axis] = cell.drive_pid(axis)
    return pids


def soak(seconds: float) -> dict[str, Any]:
    """Run the soak for ``seconds`` and return its row."""
    with tempfile.TemporaryDirectory() as tmp:
        cell = Cell(Path(tmp))
        try:
            cell.wait_ready(90.0).close()
            robot = cell.engineer("soak")  # uploads the recipe
            robot.timeout = 120.0
            report = robot.upload_recipe(RECIPE.read_text())
            if not report["check"]["ok"]:
                raise RuntimeError(f"{RECIPE.name} does not pass its check: "
                                   f"{report['check']['errors'][:1]}")
            name = report["name"]
            robot.acquire()
            robot.enable()
            pids = _cell_pids(cell)
            worst = {"following_error": 0.0}
            misses_moving: dict[str, int] = {"last": -1, "moving": 0}
            alarms: dict[str, str] = {}
            lock = threading.Lock()

            def on_state(state: dict[str, Any]) -> None:
                with lock:
                    for d in state["drives"]:
                        if d["following_error"] is not None:
                            worst["following_error"] = max(worst["following_error"],
                                                           abs(d["following_error"]))
                    for a in state["alarms"]:
                        alarms.setdefault(a["code"], a["text"])
                    # misses while the robot moves (at rest a missed sample loses nothing:
                    # the drive holds its last one)
                    last, now = misses_moving["last"], int(state["deadline_misses"])
                    if last >= 0 and state["state"] in ("moving", "stopping"):
                        misses_moving["moving"] += max(0, now - last)
                    misses_moving["last"] = now

            sub = robot.subscribe_state(on_state)
            misses0 = robot.state()["deadline_misses"]
            completed = failed = 0
            failures: list[str] = []
            rss0: dict[str, float] = {}
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                try:
                    robot.run_recipe(name, wait=True, timeout=600.0)
                    completed += 1
                except Exception as exc:  # the row reports it; the soak goes on
                    failed += 1
                    failures.append(str(exc)[:200])
                    if failed > MAX_FAILED_RUNS:
                        break
                    robot.acquire()  # a run that failed may have lost the lease too
                    if robot.state()["state"] in ("error_stop", "estop"):
                        robot.reset()
                    if robot.state()["state"] == "disabled":
                        robot.enable()
                if not rss0:
                    rss0 = _rss_mib(pids)  # after the first run: caches and pools are warm
            misses = robot.state()["deadline_misses"] - misses0
            rss1 = _rss_mib(pids)
            sub.close()
            robot.close()
        finally:
            cell.stop()
    growth = {k: round(rss1[k] - rss0[k], 2) for k in rss1 if k in rss0}
    return {"name": "soak", "value": completed, "unit": "recipe runs completed",
            "seconds": seconds, "recipe": RECIPE.name, "failed_runs": failed,
            "failures": failures[:3], "deadline_misses": misses,
            "deadline_misses_moving": misses_moving["moving"],
            "max_following_error": round(worst["following_error"], 4),
            "rss_growth_mb": max(growth.values()) if growth else None,
            "rss_growth_by_process_mb": growth, "alarms": alarms, "target": "no alarms",
            "load_avg_1min": os.getloadavg()[0]}


def run() -> list[dict[str, Any]]:
    seconds = float(os.environ.get("AGEBOT_SOAK_S", SOAK_S))
    return [soak(seconds)]

