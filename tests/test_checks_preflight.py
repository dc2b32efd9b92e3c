"""Pre-flight check: the examples pass, broken recipes are refused at their line and path."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from agebot_core.checks.preflight import PATH_POINTS, CheckReport, Samples, check_recipe
from agebot_core.recipe import RecipeError
from agebot_core.recipe._program import reference_samples
from agebot_core.recipe.compiler import CompiledRecipe
from server.bus.config import load_cell_config, load_robot_config
from server.recipes import RECIPES_DIR, example_recipes, load_recipe, load_recipe_file

PARAMS, _ = load_robot_config()
CELL = load_cell_config()
CHECK_BROKEN = sorted((RECIPES_DIR / "broken" / "check").glob("*.yaml"))
_EXPECT = re.compile(r"# expect: line=(\d+) path=(\S*) message=(.*)$")


@pytest.fixture(scope="module")
def example_reports() -> dict[str, CheckReport]:
    """The examples checked on the reference sampler (exact stops, conservative feed)."""
    return {name: check_recipe(load_recipe_file(path), PARAMS, CELL, sampler=reference_samples)
            for name, path in example_recipes().items()}


@pytest.mark.parametrize("name", sorted(example_recipes()))
def test_every_example_passes_on_the_interpolator(name: str) -> None:
    report = check_recipe(load_recipe_file(example_recipes()[name]), PARAMS, CELL)
    assert report.ok, report.text()
    assert report.limit_violations == 0


@pytest.mark.parametrize("name", sorted(example_recipes()))
def test_every_example_passes_with_zero_limit_violations(
        example_reports: dict[str, CheckReport], name: str) -> None:
    report = example_reports[name]
    assert report.ok, report.text()
    assert report.limit_violations == 0 and report.errors == []
    assert report.samples > 10_000 and report.motions > 10
    assert report.min_clearance_mm is not None and report.min_clearance_mm > 10.0
    assert report.cycle_time_s is not None and 30.0 < report.cycle_time_s < 300.0
    assert report.chambers and all(0 < t < report.cycle_time_s for t in report.chambers.values())
    assert sum(report.chambers.values()) < report.cycle_time_s
    assert 100 <= len(report.path_mm) <= PATH_POINTS


def test_the_degreasing_example_spends_time_in_all_three_chambers(
        example_reports: dict[str, CheckReport]) -> None:
    report = example_reports["degrease-housing"]
    assert list(report.chambers) == ["washing", "rinsing", "drying"]
    # the path goes down into the chambers: the TCP dips below the chamber tops (y = 900 mm)
    path = np.array(report.path_mm)
    assert path[:, 1].min() < 800 and path[:, 2].min() < 1000 and path[:, 2].max() > 4000


def test_the_report_is_json_ready(example_reports: dict[str, CheckReport]) -> None:
    d = example_reports["paint-strip"].as_dict()
    text = json.dumps(d, allow_nan=False)
    back = json.loads(text)
    assert back["ok"] is True and back["units"] == {"length": "mm", "time": "s"}
    assert set(back) >= {"errors", "warnings", "cycle_time_s", "chambers", "path_mm"}
    for w in back["warnings"]:
        assert set(w) == {"path", "line", "column", "value", "message"}


@pytest.mark.parametrize("path", CHECK_BROKEN, ids=lambda p: p.stem)
def test_broken_recipe_is_refused_by_the_check_at_the_expected_line_and_path(path: Path) -> None:
    text = path.read_text(encoding="utf-8")
    expected = [m for m in (_EXPECT.match(line) for line in text.splitlines()) if m]
    assert expected, f"{path.name} needs a '# expect: line=N path=P message=REGEX' comment"
    loaded = load_recipe_file(path)  # the loader accepts it: only the check can refuse it
    report = check_recipe(loaded, PARAMS, CELL, sampler=reference_samples)
    assert not report.ok
    shown = report.text()
    for m in expected:
        line, where, pattern = int(m[1]), m[2], m[3]
        hits = [e for e in report.errors
                if e.line == line and e.path == where and re.search(pattern, e.message)]
        assert hits, f"{path.name}: expected line {line} {where!r} ~ {pattern!r}, got:\n{shown}"
        assert f"{path}:{line}:" in shown


def test_a_recipe_without_text_positions_still_names_the_paths() -> None:
    recipe = load_recipe_file(RECIPES_DIR / "broken" / "check" / "out-of-reach.yaml").recipe
    report = check_recipe(recipe, PARAMS, CELL)
    assert [(e.path, e.line) for e in report.errors] == [("steps[1].ptp.to", None)]
    assert "unreachable" in report.errors[0].message


def test_the_check_runs_what_the_sampler_gives_it() -> None:
    loaded = load_recipe_located_small()
    calls: list[CompiledRecipe] = []

    def too_fast(compiled: CompiledRecipe, dt: float) -> list[Samples]:
        calls.append(compiled)
        n = 400
        t = np.arange(n) * dt
        pos = np.tile(np.array(compiled.start.joints), (n, 1))
        pos[:, 0] += 2.0 * t  # d1 at 2 m/s: over its 1.5 m/s
        vel = np.zeros((n, 7))
        vel[:, 0] = 2.0
        return [Samples(pos, vel, np.zeros((n, 7)), np.zeros(n, dtype=int), dt)]

    report = check_recipe(loaded, PARAMS, CELL, sampler=too_fast)
    assert len(calls) == 1 and not report.ok
    assert report.limit_violations == 1
    err = report.errors[0]
    assert err.path == "steps[0].ptp" and err.line == 5
    assert err.message.startswith("d1 velocity = 2000 mm/s is above the limit 1500 mm/s")


def load_recipe_located_small() -> object:
    from server.recipes import load_recipe_located

    return load_recipe_located(
        "recipe: small\n"
        "points:\n"
        "  a: {frame: ACS, joints: [1600, 0, 60, 30, 63.639, 63.639, 63.639]}\n"
        "steps:\n"
        "  - ptp: {to: a, speed: 50%}\n", "small.yaml")


def test_a_loader_error_becomes_a_failed_report() -> None:
    with pytest.raises(RecipeError) as info:
        load_recipe("recipe: x\nsteps:\n  - lin: {to: a, speed: -5}\n", "x.yaml")
    report = CheckReport.from_recipe_error(info.value)
    assert not report.ok and report.cycle_time_s is None
    assert report.errors[0].line == 3 and report.errors[0].path == "steps[0].lin.speed"
    assert "x.yaml:3:" in report.text()
