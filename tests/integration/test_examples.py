"""The scripts in examples/ run as they stand against a real cell (smoke tests)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest
from cellproc import ROOT, Cell, wait_for


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    # as `make run` starts it: the example recipes go into the store and are checked
    c = Cell(tmp_path_factory.mktemp("examples"), examples=True)
    try:
        c.wait_ready(60.0).close()
        yield c
    finally:
        c.stop()


def run_example(cell: Cell, name: str, *args: str, timeout: float = 120.0,
                password: str = "") -> str:
    out = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--connect",
                          cell.endpoint, "--robot-id", cell.robot_id, *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout,
                         env={**os.environ, "AGEBOT_PASSWORD": password})
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_the_example_recipes_are_in_a_fresh_cells_store_checked(cell: Cell) -> None:
    with cell.client("recipe-lister") as robot:
        assert wait_for(lambda: all(r["check"] is not None for r in robot.list_recipes()),
                        180.0)
        recipes = {r["name"]: r for r in robot.list_recipes()}
    assert set(recipes) == {"degrease-housing", "paint-strip", "rinse-dry"}
    for recipe in recipes.values():
        assert recipe["example"] and recipe["who"] == "examples"
        assert recipe["check"]["ok"], recipe["check"]["errors"][:1]


def test_query_state(cell: Cell) -> None:
    out = run_example(cell, "query_state.py")
    assert "state disabled" in out or "state standby" in out
    assert "state messages in 0.3 s" in out


def test_jog_axis(cell: Cell) -> None:
    out = run_example(cell, "jog_axis.py")
    moved = float(out.split("d1 moved ")[1].split(" mm")[0])
    forward = float(out.split("d1 moved forward ")[1].split(" mm")[0])
    assert moved < -50.0  # back towards the belt's start (home is d1 = 100 mm)
    assert forward > 50.0
    # it ends near its start (the two holds last as long; their timing differs by some ms)
    assert abs(moved + forward) < 0.2 * forward


def test_teach_points_needs_an_engineer(cell: Cell) -> None:
    out = subprocess.run([sys.executable, str(ROOT / "examples" / "teach_points.py"),
                          "--connect", cell.endpoint, "--robot-id", cell.robot_id], cwd=ROOT,
                         capture_output=True, text=True, timeout=60.0)
    assert out.returncode != 0
    assert "points/save refused: needs the engineer role" in out.stderr
    cell.add_user("anna", "engineer", "anna-password")  # as an admin does on the host
    out_text = run_example(cell, "teach_points.py", "--user", "anna", password="anna-password")
    assert "logged in as anna (engineer)" in out_text
    assert "taught example_start ACS" in out_text
    assert "in PCS washing" in out_text
    assert "example_along" in out_text.splitlines()[-1]


def test_run_recipe(cell: Cell) -> None:
    short = ROOT / "tests" / "browser" / "recipes" / "hmi-short.yaml"  # ~10 s, not 2 min
    # from where the examples before left the robot, as a user running them in README order
    # (the check plans from there); uploading needs the engineer
    out = run_example(cell, "run_recipe.py", "--recipe", str(short), "--user", "anna",
                      timeout=300.0, password="anna-password")
    assert "check passed" in out
    steps = [line.strip() for line in out.splitlines() if line.strip().startswith("step ")]
    assert steps, out  # progress was followed while it ran: "step 2 of 5, washing, 40 %"
    for line in steps:
        assert re.fullmatch(r"step \d+ of \d+, [\w ]+, \d+ %", line), line
    assert out.splitlines()[-1].startswith("run ") and ": completed," in out.splitlines()[-1]
