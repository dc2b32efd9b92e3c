"""The scripts in examples/ run as they stand against a real cell (smoke tests)."""

from __future__ import annotations

import subprocess
import sys

import pytest
from cellproc import ROOT, Cell, running_cell


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    yield from running_cell(tmp_path_factory.mktemp("examples"))


def run_example(cell: Cell, name: str, *args: str, timeout: float = 120.0) -> str:
    out = subprocess.run([sys.executable, str(ROOT / "examples" / name), "--connect",
                          cell.endpoint, "--robot-id", cell.robot_id, *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_query_state(cell: Cell) -> None:
    out = run_example(cell, "query_state.py")
    assert "state disabled" in out or "state standby" in out
    assert "state messages in 0.3 s" in out


def test_jog_axis(cell: Cell) -> None:
    out = run_example(cell, "jog_axis.py")
    moved = float(out.split("d1 moved ")[1].split(" mm")[0])
    back = float(out.split("d1 moved back ")[1].split(" mm")[0])
    assert moved > 50.0
    assert back < -50.0
    # it ends near its start (the two holds last as long; their timing differs by some ms)
    assert abs(moved + back) < 0.2 * moved


def test_teach_points(cell: Cell) -> None:
    out = run_example(cell, "teach_points.py")
    assert "taught example_start ACS" in out
    assert "in PCS washing" in out
    assert "example_along" in out.splitlines()[-1]


def test_run_recipe(cell: Cell) -> None:
    short = ROOT / "tests" / "browser" / "recipes" / "hmi-short.yaml"  # ~10 s, not 2 min
    # from where the examples before left the robot, as a user running them in README order
    # (the check plans from there)
    out = run_example(cell, "run_recipe.py", "--recipe", str(short), timeout=300.0)
    assert "check passed" in out
    assert any(line.strip().startswith("step ") and line.endswith(" %")
               for line in out.splitlines())  # progress was followed while it ran
    assert out.splitlines()[-1].startswith("run ") and ": completed," in out.splitlines()[-1]
