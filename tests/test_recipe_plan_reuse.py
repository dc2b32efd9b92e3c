"""A recipe's check keeps its plan in the worker process; a run from the same joints takes it."""

from __future__ import annotations

import pickle

import numpy as np

from agebot_core.planning import compile_program
from agebot_core.recipe.compiler import compile_recipe
from server.api import recipes as service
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


def _tables(chunks: list[bytes]) -> list[np.ndarray]:
    blocks = [pickle.loads(c) for c in chunks]
    return [b.table.q_nodes for b in blocks if hasattr(b, "table")]


def test_a_run_after_its_check_takes_the_plan_the_check_made() -> None:
    report = service.check_in_worker(TEXT, "short-lin", PARAMS, CELL, {}, HOME.tolist())
    assert report["ok"], report
    assert len(service._KEPT_PLAN) == 1
    kept = next(iter(service._KEPT_PLAN.values()))
    program, params = _program(HOME)
    planned = service.plan_in_worker(program, HOME.copy(), params)  # type: ignore[arg-type]
    assert planned is kept  # not planned again
    # and it is the plan a fresh compile makes (the check ran copies, not the kept bytes)
    blocks, end = compile_program(program, HOME, params)  # type: ignore[arg-type]
    fresh = [pickle.dumps(b, protocol=pickle.HIGHEST_PROTOCOL) for b in blocks]
    assert np.array_equal(planned[1], end)
    for a, b in zip(_tables(planned[0]), _tables(fresh), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_run_from_other_joints_is_planned_afresh() -> None:
    service.check_in_worker(TEXT, "short-lin", PARAMS, CELL, {}, HOME.tolist())
    kept = next(iter(service._KEPT_PLAN.values()))
    moved = HOME.copy()
    moved[0] += 0.05  # the robot was jogged 50 mm along the belt after the check
    program, params = _program(moved)
    planned = service.plan_in_worker(program, moved, params)  # type: ignore[arg-type]
    assert planned is not kept
    _, end = compile_program(program, moved, params)  # type: ignore[arg-type]
    assert np.array_equal(planned[1], end)
    assert len(_tables(planned[0])) == 2
