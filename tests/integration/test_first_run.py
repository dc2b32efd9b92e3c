"""The README's first run: right after a fresh start, the stored rinse-dry runs as
``examples/run_recipe.py`` runs it (the anonymous operator of a local cell), and its motion
goes on without an alarm.

Handing a recipe's plan (~100 MB of feed tables) to the controller once stalled its 2 kHz loop
for 200-270 ms: every drive was lost 0.2 s into the run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cellproc import Cell, wait_for

MOTION_S = 10.0
"""How long the run is watched once it moves [s] (its whole cycle is ~115 s)."""


def test_the_first_run_after_a_fresh_start_moves_without_an_alarm(tmp_path: Path) -> None:
    cell = Cell(tmp_path, examples=True)
    try:
        with cell.wait_ready(60.0) as robot:  # the script's order: the check, then control
            assert wait_for(lambda: robot.call("recipes/get", name="rinse-dry")["recipe"][
                "check"] is not None, 180.0, period=0.5)
        with cell.operator("readme-run") as robot:
            robot.timeout = 120.0
            alarms: list[dict[str, Any]] = []
            events = robot.subscribe_events(
                lambda e: alarms.append(e) if e.get("kind") == "alarm" else None)
            run = robot.run_recipe("rinse-dry")["run"]
            assert wait_for(lambda: robot.state()["state"] == "moving" or bool(alarms), 30.0)
            ended = wait_for(lambda: robot.state()["state"] != "moving" or bool(alarms),
                             MOTION_S, period=0.1)
            state = robot.state()
            events.close()
            assert not alarms, [a.get("text") for a in alarms]
            assert not ended and state["state"] == "moving", state["state"]
            assert state["program"]["recipe"] == "rinse-dry"
            assert state["program"]["progress"] > 0
            robot.abort()
            assert wait_for(lambda: next(r for r in robot.recipe_runs()
                                         if r["id"] == run)["outcome"] == "aborted", 30.0)
    finally:
        cell.stop()
