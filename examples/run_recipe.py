"""Upload a recipe, show its check report, run it and follow its progress."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import connect

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "rinse-dry.yaml"

robot, args = connect(__doc__ or "", lambda p: p.add_argument(
    "--recipe", type=Path, default=RECIPE, help=f"recipe YAML (default {RECIPE.name})"))
with robot:
    report = robot.upload_recipe(args.recipe.read_text())
    check = report["check"]
    print(f"recipe {report['name']}: check {'passed' if check['ok'] else 'FAILED'}, "
          f"cycle time {check.get('cycle_time_s')} s")
    for issue in check["errors"][:5]:
        print(f"  line {issue.get('line')}: {issue['message']}")
    if not check["ok"]:
        sys.exit(1)
    robot.acquire()
    if robot.state()["state"] in ("estop", "error_stop"):
        robot.reset()
    if robot.state()["state"] == "disabled":
        robot.enable()
    run = robot.run_recipe(report["name"], timeout=300.0)["run"]  # planning takes seconds
    while True:
        latest = next(r for r in robot.recipe_runs() if r["id"] == run)
        if latest["outcome"] != "running":
            break
        program = robot.state().get("program") or {}
        print(f"  step {program.get('step')}/{program.get('steps')} {program.get('chamber')} "
              f"{100 * (program.get('progress') or 0):.0f} %")
        time.sleep(1.0)
    print(f"run {run}: {latest['outcome']}, cycle time {latest.get('cycle_time_s')} s")
    sys.exit(0 if latest["outcome"] == "completed" else 1)
