"""A recipe's check keeps its plan in the worker process; a run from the same joints takes it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agebot_core.planning import Interpolator, compile_program
from agebot_core.recipe.compiler import compile_recipe
from server.api import recipes as service
from server.api.plan_transfer import pack_blocks, read_plan, write_plan
from server.bus.config import load_cell_config, load_robot_config
from server.recipes.loader import load_recipe_located

PARAMS, _ = load_robot_config()
CELL = load_cell_config()
HOME = np.array([0.6, 0.0, np.radians(60.0), np.radians(30.0), 0.063639, 0.063639, 0.063639])
TEXT = """\
recipe: short-lin
tool: {z: 120}
defaults: {speed: 50%, cp_speed: 200, blend: 0}
points:
  above_load: {frame: MCS, X: [-1300, 1050, 600, 90, 0, 0, 0]}
  pick: {frame: MCS, X: [-1300, 750, 600, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_load, speed: 60%}
  - lin: {to: pick, speed: 150}
  - lin: {to: above_load, speed: 250}
"""


def _program(start: np.ndarray) -> tuple[object, object]:
    loaded = load_recipe_located(TEXT, "short-lin")
    compiled = compile_recipe(loaded.recipe, CELL, PARAMS, {}, start)
    return compiled.program(), compiled.params


def _tables(blocks: list[object]) -> list[np.ndarray]:
    return [b.table.q_nodes for b in blocks if hasattr(b, "table")]


def test_a_run_after_its_check_takes_the_plan_the_check_made(monkeypatch) -> None:
    report = service.check_in_worker(TEXT, "short-lin", PARAMS, CELL, {}, HOME.tolist())
    assert report["ok"], report
    assert len(service._KEPT_PLAN) == 1
    program, params = _program(HOME)

    def not_again(*_args: object) -> None:
        raise AssertionError("planned again")

    monkeypatch.setattr(service, "compile_program", not_again)
    plan = service.plan_in_worker(program, HOME.copy(), params)  # type: ignore[arg-type]
    blocks = read_plan(plan)
    # and it is the plan a fresh compile makes (the check ran copies, not the kept bytes)
    fresh, end = compile_program(program, HOME, params)  # type: ignore[arg-type]
    assert np.array_equal(plan.end, end)
    assert len(blocks) == len(fresh)
    for a, b in zip(_tables(blocks), _tables(fresh), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_run_from_other_joints_is_planned_afresh() -> None:
    service.check_in_worker(TEXT, "short-lin", PARAMS, CELL, {}, HOME.tolist())
    moved = HOME.copy()
    moved[0] += 0.05  # the robot was jogged 50 mm along the belt after the check
    program, params = _program(moved)
    plan = service.plan_in_worker(program, moved, params)  # type: ignore[arg-type]
    _, end = compile_program(program, moved, params)  # type: ignore[arg-type]
    assert np.array_equal(plan.end, end)
    assert len(_tables(read_plan(plan))) == 2


def test_a_plan_read_back_runs_as_the_plan_written() -> None:
    program, params = _program(HOME)
    blocks, end = compile_program(program, HOME, params)  # type: ignore[arg-type]
    plan = write_plan(pack_blocks(blocks), end)
    back = read_plan(plan)
    assert not Path(plan.path).exists()  # read once, then deleted
    a, b = Interpolator(params, position=HOME), Interpolator(params, position=HOME)
    a.load_compiled(blocks, end, HOME)
    b.load_compiled(back, plan.end, HOME)
    ours, theirs = a.step_many(100_000), b.step_many(100_000)
    assert ours.cycles == theirs.cycles > 1000
    np.testing.assert_array_equal(ours.position, theirs.position)
