"""The Runs view against the real cell: a short recipe runs, its stored 2 kHz trace comes back
through ``recipes/trace``, the HMI plots it and replays it with a ghost robot on a time slider.

One cell (``agebot serve --headless`` in a subprocess) and one HMI serve the module; the store
holds an engineer ``eng``, who uploads and runs the recipe through the API.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from conftest import (
    HERE,
    choose,
    click,
    engineer_cell,
    engineer_client,
    open_tab,
    running_hmi,
    session_of,
    wait_for,
)

from server.client import AgebotApiError
from server.hmi.app import HmiApp
from server.hmi.devcell import DevCell
from server.hmi.runs import REPLAY_POINTS, run_label, run_trace

RECIPE = HERE / "recipes" / "hmi-short.yaml"
HOME = (600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639)
"""hmi-short's home [mm, deg], clear of every wall."""


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DevCell]:
    yield from engineer_cell(tmp_path_factory, "runs")


@pytest.fixture(scope="module")
def robot(cell: DevCell) -> Iterator[Any]:
    yield from engineer_client(cell, "test-runs")


@pytest.fixture(scope="module")
def run(robot: Any) -> dict[str, Any]:
    """hmi-short uploaded and run to its end through the API; its run record."""
    robot.upload_recipe(RECIPE.read_text(encoding="utf-8"))
    robot.acquire()
    try:
        if robot.state()["state"] in ("estop", "error_stop"):
            robot.reset()
        wait_for(lambda: robot.state()["state"] == "disabled" or robot.state()["state"]
                 == "standby", timeout=30.0, what="the cell to stand")
        if robot.state()["state"] == "disabled":
            robot.enable()
        robot.move_ptp(HOME, speed=0.5)
        reply = robot.run_recipe("hmi-short", wait=True, timeout=300.0)
    finally:
        robot.release()
    assert reply["outcome"] == "completed", reply
    return next(r for r in robot.recipe_runs() if r["id"] == reply["run"])


@pytest.fixture(scope="module")
def hmi(cell: DevCell) -> Iterator[HmiApp]:
    yield from running_hmi(cell.endpoint, cell.robot_id)


def test_a_past_runs_trace_comes_back_with_feed_and_programmed_speed(robot: Any,
                                                                     run: dict[str, Any]
                                                                     ) -> None:
    assert run["version"] == 1 and run["trace_path"]
    reply = robot.run_trace(run["id"], points=REPLAY_POINTS)  # as the HMI asks
    assert reply["run"]["id"] == run["id"] and reply["run"]["version"] == 1
    assert len(reply["rows"]) <= REPLAY_POINTS and reply["samples"] > 4000  # seconds at 2 kHz
    assert reply["every"] == -(-(reply["samples"] - 1) // (REPLAY_POINTS - 1))
    columns = reply["columns"]
    assert {"t_s", "d1_act_mm", "segment", "prog_speed_mm_s", "tcp_z_act_mm"} <= set(columns)
    trace = run_trace(reply)
    prog = trace.feed[:, 2]
    # the recipe's LIN moves are programmed at 250 mm/s, its PTPs have no TCP speed
    assert set(np.unique(prog[np.isfinite(prog)])) == {250.0}
    assert np.isnan(prog).any()
    # on the LINs the commanded TCP feed reaches the programmed speed and stays below it; the
    # measured feed follows it (taken from the measured X, which changes once per actual)
    lin = np.isfinite(prog)
    commanded, measured = trace.feed[lin, 1], trace.feed[lin, 0]
    assert 0.95 * 250.0 < commanded.max() < 1.01 * 250.0, commanded
    cruise = commanded > 0.9 * 250.0
    assert np.median(measured[cruise]) == pytest.approx(250.0, rel=0.15), measured[cruise]


def test_a_bad_run_is_refused_with_the_field_and_value(robot: Any, run: dict[str, Any]) -> None:
    with pytest.raises(AgebotApiError, match=r"run = 999999 is not a recorded run"):
        robot.run_trace(999999)
    with pytest.raises(AgebotApiError, match=r"run = 'first' must be a number"):
        robot.call("recipes/trace", run="first")
    with pytest.raises(AgebotApiError, match=r"run = 1.5 must be a whole run id"):
        robot.call("recipes/trace", run=1.5)
    with pytest.raises(AgebotApiError, match=r"points = 1 is outside 2..5000"):
        robot.run_trace(run["id"], points=1)
    with pytest.raises(AgebotApiError, match=r"run is missing"):
        robot.call("recipes/trace")


def _replay(page: Any) -> dict[str, float]:
    """The ghost's time and joints as the page shows them."""
    el = page.locator(".ag-replay").first
    return {key: float(el.get_attribute(f"data-{key}") or "nan")
            for key in ("t", "d1", "th1", "th2", "th3", "l1", "l2", "l3")}


def test_the_runs_view_plots_a_run_and_replays_it_with_a_ghost(
        robot: Any, run: dict[str, Any], hmi: HmiApp, open_page: Any) -> None:
    page = open_page(f"http://127.0.0.1:{hmi.port}")  # a viewer: reading runs needs no more
    open_tab(page, "Runs")
    page.locator(f'.ag-run-list tr[data-run="{run["id"]}"]').wait_for(timeout=60_000)
    choose(page, "Run", run_label(run))
    info = page.locator(f'.ag-run-trace[data-run="{run["id"]}"]')
    info.wait_for(timeout=60_000)
    duration = float(info.get_attribute("data-duration") or 0.0)
    assert duration > 2.0 and int(info.get_attribute("data-rows") or 0) > 100
    ui = session_of(hmi).runs
    # the charts carry the run: position of d1 (measured, commanded), the feed
    position = ui.charts["position"].data
    assert len(position) == 3 and len(position[0]) > 100
    assert position[0][-1] == pytest.approx(duration, abs=0.01)
    assert max(ui.charts["feed"].data[3]) == pytest.approx(250.0)
    assert page.locator(".uplot").filter(visible=True).count() >= 4
    # the ghost stands at the run's first measured joints
    page.wait_for_selector('.ag-replay[data-t="0.000"]')
    start = _replay(page)
    assert start["d1"] == pytest.approx(HOME[0], abs=1.0)
    live = hmi.scene.robot.carriage.position.copy()
    # a click in the middle of the slider moves the ghost to the middle of the run
    slider = page.locator("div:has(> div > p > label:text-is('Replay time [s]')) "
                          ".mantine-Slider-root").filter(visible=True).first
    box = slider.bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    wait_for(lambda: abs(_replay(page)["t"] - duration / 2) < 0.2 * duration,
             timeout=30.0, what=lambda: f"the ghost at mid-run (page: {_replay(page)})")
    middle = _replay(page)
    moved = max(abs(middle[k] - start[k]) for k in ("d1", "th1", "th2", "th3"))
    assert moved > 1.0, (start, middle)
    assert ui.ghost is not None and ui.ghost_theta is not None
    assert ui.ghost_theta[0] == pytest.approx(middle["d1"], abs=1e-3)
    assert float(ui.ghost.carriage.position[2]) == pytest.approx(middle["d1"] / 1e3, abs=1e-6)
    # the live robot keeps its real pose (it stands at home)
    np.testing.assert_allclose(hmi.scene.robot.carriage.position, live, atol=1e-6)
    # play advances the slider in real time; pause stops it
    click(page, "Play")
    wait_for(lambda: _replay(page)["t"] > middle["t"] + 0.3, timeout=30.0,
             what=lambda: f"the replay to play on (page: {_replay(page)})")
    click(page, "Pause")
    wait_for(lambda: not ui.playing, timeout=10.0, what="the replay to pause")
