"""The README's first run, again and again: a fresh real-time cell, then
``examples/run_recipe.py`` (the stored rinse-dry, ~115 s) as the README gives it
(docs/benchmarks.md).

Each try starts a new cell in a new data folder, as ``make run`` does, waits for the example
recipes' check and runs the script. The value is how many tries completed; the row also has
each try's time from the script's start (enable and planning included) until the state says
moving
and the alarms raised. ``AGEBOT_FIRST_RUNS`` sets the number of tries (default 20, about an
hour; e.g. 3 for a quick look).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cellproc import ROOT, Cell, wait_for

TRIES = 20
"""Default number of fresh starts."""
SCRIPT = ROOT / "examples" / "run_recipe.py"


def _one_try(tmp: Path) -> dict[str, Any]:
    """One fresh cell and one README run; what happened."""
    cell = Cell(tmp, examples=True)
    try:
        robot = cell.wait_ready(90.0)
        robot.timeout = 30.0
        alarms: list[str] = []
        moving_at: list[float] = []
        lock = threading.Lock()

        def on_state(state: dict[str, Any]) -> None:
            with lock:
                if state["state"] == "moving" and not moving_at:
                    moving_at.append(time.monotonic())

        def on_event(event: dict[str, Any]) -> None:
            if event.get("kind") == "alarm":
                alarms.append(str(event.get("code")))

        subs = [robot.subscribe_state(on_state), robot.subscribe_events(on_event)]
        checked = wait_for(lambda: robot.call("recipes/get", name="rinse-dry")["recipe"][
            "check"] is not None, 180.0, period=0.5)
        if not checked:
            return {"completed": False, "why": "rinse-dry not checked after 180 s"}
        t0 = time.monotonic()
        out = subprocess.run([sys.executable, str(SCRIPT), "--connect", cell.endpoint,
                              "--robot-id", cell.robot_id], cwd=ROOT, capture_output=True,
                             text=True, timeout=600)
        last = (out.stdout.strip().splitlines() or [""])[-1]
        for sub in subs:
            sub.close()
        robot.close()
        completed = out.returncode == 0 and ": completed," in last
        result: dict[str, Any] = {"completed": completed, "alarms": alarms}
        if moving_at:
            result["moving_after_s"] = round(moving_at[0] - t0, 2)
        if not completed:
            result["why"] = (last or out.stderr.strip()[-200:])[:200]
        return result
    finally:
        cell.stop()


def run() -> list[dict[str, Any]]:
    tries = int(os.environ.get("AGEBOT_FIRST_RUNS", TRIES))
    results = []
    for _ in range(tries):
        with tempfile.TemporaryDirectory(prefix="agebot-first-run-") as tmp:
            results.append(_one_try(Path(tmp)))
    completed = sum(r["completed"] for r in results)
    alarms = sorted({a for r in results for a in r.get("alarms", [])})
    return [{"name": "readme_first_run", "value": completed, "unit": "fresh starts whose "
             "first run_recipe.py completed", "tries": tries, "target": f"{tries} of {tries}",
             "alarms": alarms, "failures": [r["why"] for r in results if "why" in r][:3],
             "script_to_moving_s": [r.get("moving_after_s") for r in results],
             "load_avg_1min": os.getloadavg()[0]}]
