"""Run a recipe and follow its progress: step i of n, chamber, percent.

By default it runs the example ``rinse-dry``, which the cell keeps in its store, checked
(the operator role: anonymous on a local cell without users). ``--recipe FILE`` uploads a
recipe first, which needs the engineer role (``--user``). A recipe runs in AUTO, the mode the
cell starts in; the script switches to it in case an operator left the cell in T1.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _common import connect

robot, args = connect(__doc__ or "", lambda p: (
    p.add_argument("--name", default="rinse-dry", help="stored recipe to run (default "
                   "%(default)s)"),
    p.add_argument("--recipe", type=Path, default=None,
                   help="upload this recipe YAML first (engineer role)")))
with robot:
    name = args.name
    if args.recipe is not None:
        report = robot.upload_recipe(args.recipe.read_text())
        name = report["name"]
        check = report["check"]
    else:
        deadline = time.monotonic() + 120.0  # a fresh cell checks its examples as it starts
        while (check := robot.call("recipes/get", name=name)["recipe"]["check"]) is None:
            if time.monotonic() > deadline:
                sys.exit(f"recipe {name}: still not checked after 120 s")
            time.sleep(0.5)
    print(f"recipe {name}: check {'passed' if check['ok'] else 'FAILED'}, "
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
    robot.set_mode("auto")
    run = robot.run_recipe(name, timeout=300.0)["run"]  # planning takes seconds
    shown = None
    while True:
        latest = next(r for r in robot.recipe_runs() if r["id"] == run)
        if latest["outcome"] != "running":
            break
        program = robot.state().get("program") or {}
        if program.get("recipe") == name:
            line = (f"  step {program['step'] + 1} of {program['steps']}, "
                    f"{program.get('chamber') or 'between chambers'}, "
                    f"{100 * program['progress']:.0f} %")
        else:  # planned before it moves; the run's record is written after its motion
            line = shown or "  planning"
        if line != shown:
            print(line, flush=True)
            shown = line
        time.sleep(0.5)
    print(f"run {run}: {latest['outcome']}, cycle time {latest.get('cycle_time_s')} s")
    sys.exit(0 if latest["outcome"] == "completed" else 1)
