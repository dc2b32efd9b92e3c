"""Real-time factor of the degreasing example in virtual time (docs/benchmarks.md).

``recipe_rtf_zenoh``: controller process plus seven drive processes over Zenoh (target >= 10);
``recipe_rtf_inproc``: the same with the seven drive models in one process (target >= 50).
Each runs ``agebot simulate`` on ``recipes/degrease-housing.yaml`` and reads its report.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "degrease-housing.yaml"
TARGETS = {"recipe_rtf_zenoh": 10.0, "recipe_rtf_inproc": 50.0}


def _run(name: str, inproc: bool) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="agebot-bench-") as d:
        report_path = Path(d) / "report.json"
        argv = [sys.executable, "-m", "server.cli", "simulate", str(RECIPE), "--no-progress",
                "--report", str(report_path), "--timeout", "900"]
        if inproc:
            argv.append("--inproc-drives")
        proc = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=1200)
        if not report_path.exists():
            tail = (proc.stderr or proc.stdout).strip().splitlines()[-3:]
            return {"name": name, "value": None, "unit": "x", "target": TARGETS[name],
                    "error": f"simulate exited {proc.returncode}: " + " | ".join(tail)}
        report = json.loads(report_path.read_text(encoding="utf-8"))
    return {"name": name, "value": report["real_time_factor"], "unit": "x",
            "target": TARGETS[name], "cycle_time_s": report["cycle_time_s"],
            "wall_time_s": report["wall_time_s"], "virtual_span_s": report["virtual_span_s"],
            "planning_wall_s": report["planning_wall_s"],
            "recording_wall_s": report["recording_wall_s"],
            "real_time_factor_with_planning": report["real_time_factor_with_planning"],
            "limit_violations": report["limit_violations"], "drives": report["drives"]}


def run() -> list[dict[str, Any]]:
    """Both benchmarks, one dict each."""
    return [_run("recipe_rtf_zenoh", inproc=False), _run("recipe_rtf_inproc", inproc=True)]


if __name__ == "__main__":
    for row in run():
        print(json.dumps(row))
