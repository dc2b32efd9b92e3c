"""``agebot check``: exit 0 when clean, 1 with a readable report, 2 on usage errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from server.cli import recipe_cmd
from server.recipes import RECIPES_DIR

ROOT = Path(__file__).resolve().parents[1]
SMALL = """\
recipe: small
tool: {z: 120}
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash, speed: 60%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: 200}
        - dwell: 1.0
        - lin: {to: above_wash, speed: 200}
  - ptp: {to: home}
"""


@pytest.fixture()
def small(tmp_path: Path) -> Path:
    path = tmp_path / "small.yaml"
    path.write_text(SMALL, encoding="utf-8")
    return path


def test_a_clean_recipe_exits_0_with_the_cycle_time(small: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert recipe_cmd.main([str(small)]) == 0
    out = capsys.readouterr().out
    assert "check passed" in out and "estimated cycle time" in out and "washing" in out


def test_json_output_is_the_api_report(small: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert recipe_cmd.main([str(small), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] is True and report["chambers"]["washing"] > 1.0
    assert report["cycle_time_s"] > report["chambers"]["washing"]


def test_a_collision_exits_1_and_names_file_line_and_path(
        capsys: pytest.CaptureFixture[str]) -> None:
    path = RECIPES_DIR / "broken" / "check" / "wall-collision.yaml"
    assert recipe_cmd.main([str(path), "--quiet"]) == 1
    out = capsys.readouterr().out
    assert f"{path}:14:" in out and "steps[1].chamber.steps[0].lin" in out
    assert "collision" in out and "check FAILED" in out


def test_a_model_error_exits_1_with_its_line(capsys: pytest.CaptureFixture[str]) -> None:
    path = RECIPES_DIR / "broken" / "negative-cp-speed.yaml"
    assert recipe_cmd.main([str(path)]) == 1
    out = capsys.readouterr().out
    assert f"{path}:12:" in out and "steps[1].chamber.steps[0].lin.speed" in out


def test_taught_points_come_from_a_json_file(tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    recipe = tmp_path / "taught.yaml"
    recipe.write_text("recipe: taught\nsteps:\n  - ptp: {to: park}\n", encoding="utf-8")
    assert recipe_cmd.main([str(recipe)]) == 1
    assert "neither a point of the recipe nor a taught point" in capsys.readouterr().out
    points = tmp_path / "points.json"
    points.write_text(json.dumps({"park": {"frame": "ACS", "pcs": None, "elbow": 1,
                                           "values": [900, 0, 60, 30, 63.639, 63.639, 63.639]}}))
    assert recipe_cmd.main([str(recipe), "--points", str(points)]) == 0


@pytest.mark.parametrize("argv", [["no-such-file.yaml"], [], ["--bogus", "x.yaml"],
                                  ["{small}", "--start", "1,2,3"],
                                  ["{small}", "--points", "missing.json"],
                                  ["{small}", "--cell", "missing-cell.yaml"]])
def test_usage_errors_exit_2(argv: list[str], small: Path,
                             capsys: pytest.CaptureFixture[str]) -> None:
    argv = [a.replace("{small}", str(small)) for a in argv]
    assert recipe_cmd.main(argv) == 2
    assert capsys.readouterr().err.strip()


def test_the_agebot_command_runs_the_check(small: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "server.cli", "check", str(small),
                          "--start", "600,0,60,30,63.639,63.639,63.639"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "check passed" in out.stdout
