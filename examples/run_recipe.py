"""Upload a recipe, show its check report, run it and follow its progress."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import connect

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "rinse-dry.yaml"

robot, _ = connect(__doc__ or "")
with robot:
    report = robot.upload_recipe(RECIPE.read_text())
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
    robot.run_recipe(report["name"])
    while robot.state()["state"] == "moving":
        program = robot.state()["program"]
        print(f"  step {program.get('step')}/{program.get('steps')} {program.get('chamber')} "
              f"{100 * program.get('progress', 0):.0f} %")
        time.sleep(1.0)
    print("last run:", robot.recipe_runs()[0])
