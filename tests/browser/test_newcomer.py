"""A new operator's first hour, in headless chromium, on ``agebot serve`` started as ``make run``
starts it: the HMI process beside the cell, an empty data directory, nothing set up by hand.

The operator takes control (the local pendant: no users, no login), enables, jogs the belt
axis hold-to-run, picks an example recipe from the cell's store, runs it, watches its progress
and aborts it.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from cellproc import Cell
from conftest import choose, click, enable_in_hmi, field, open_tab, set_mode_in_hmi, wait_for

EXAMPLE = "paint-strip"
"""The example the operator runs (the shortest of the three, 81 s; aborted on the way)."""


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    data: Path = tmp_path_factory.mktemp("newcomer")
    c = Cell(data, headless=False, examples=True)  # `agebot serve`, HMI and all, as make run
    try:
        c.wait_ready(90.0).close()
        yield c
    finally:
        c.stop()


def _state(robot: Any) -> dict[str, Any]:
    return dict(robot.state())


def _run_diag(robot: Any) -> str:
    s = _state(robot)
    return f"runs {robot.recipe_runs()[:1]}, state {s['state']}, alarms {s['alarms'][-3:]}"


def test_a_new_operator_takes_control_jogs_and_runs_an_example(cell: Cell,
                                                               open_page: Any) -> None:
    robot = cell.client("newcomer-observer")
    try:
        page = open_page(f"http://127.0.0.1:{cell.http_port}")
        page.wait_for_selector('.ag-status[data-connected="true"]', timeout=90_000)
        # take control: the local pendant gives the operator role without a login
        click(page, "Take control")
        page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])',
                               timeout=30_000)
        assert "operator" in page.locator(".ag-status").first.inner_text()
        enable_in_hmi(page, robot)
        # jog d1 hold-to-run in T1: it moves while held and stops on release
        open_tab(page, "Jog")
        page.get_by_text("AUTO: jogging needs T1").first.wait_for()  # the cell starts in AUTO
        set_mode_in_hmi(page, "T1")
        page.get_by_text("T1: every point of the robot at or under 250 mm/s").first.wait_for()
        start = _state(robot)["joints"][0]
        page.get_by_role("button", name="d1 +", exact=True).hover()
        page.mouse.down()
        try:
            wait_for(lambda: abs(_state(robot)["joint_velocities"][0]) > 1.0, timeout=20.0,
                     what="d1 to move while held")
            time.sleep(0.5)
        finally:
            page.mouse.up()
        wait_for(lambda: max(abs(v) for v in _state(robot)["joint_velocities"]) < 1e-3,
                 timeout=20.0, what="standstill after the release")
        assert _state(robot)["joints"][0] > start + 5.0
        # the examples are in the store, checked; pick one and see its report; it runs in AUTO
        set_mode_in_hmi(page, "AUTO")
        open_tab(page, "Recipes")
        wait_for(lambda: all(r["check"] is not None for r in robot.list_recipes())
                 and len(robot.list_recipes()) == 3, timeout=240.0,
                 what="the example recipes to be checked")
        wait_for(lambda: field(page, "Recipe").is_visible(), what="the recipe list")
        choose(page, "Recipe", EXAMPLE)
        report = page.locator(f'.ag-check[data-ok="true"]:has-text("{EXAMPLE} (example '
                              'recipe)")').first
        report.wait_for(timeout=30_000)
        assert "estimated cycle time" in report.inner_text()
        # run it, see it progress, abort it
        click(page, "Run")
        page.wait_for_selector('.ag-progress[data-running="true"]', timeout=180_000)
        seen: list[float] = []

        def progressed() -> bool:
            el = page.locator(".ag-progress").first
            if el.get_attribute("data-running") == "true":
                seen.append(float(el.get_attribute("data-progress") or 0.0))
            return bool(seen) and max(seen) > 0.0

        wait_for(progressed, timeout=60.0,
                 what=lambda: f"progress above 0 % (seen {seen[-3:]}, {_run_diag(robot)})")
        text = page.locator(".ag-progress").first.inner_text()
        assert f"recipe {EXAMPLE}" in text and " of " in text, text
        # the event itself: a busy software-rendered page can keep a click "scrolling into
        # view" for longer than the run lasts
        page.get_by_role("button", name="Abort", exact=True).dispatch_event("click")
        wait_for(lambda: robot.recipe_runs()[0]["outcome"] != "running", timeout=60.0,
                 what=lambda: f"the run to end ({_run_diag(robot)})")
        run = robot.recipe_runs()[0]
        assert run["recipe_name"] == EXAMPLE and run["outcome"] == "aborted", _run_diag(robot)
        wait_for(lambda: _state(robot)["state"] == "standby", timeout=20.0,
                 what=lambda: f"standby after the abort ({_run_diag(robot)})")
        assert not _state(robot)["alarms"], _run_diag(robot)
    finally:
        robot.close()


def test_the_first_admin_comes_from_the_host_and_adds_users_in_the_hmi(
        cell: Cell, open_page: Any) -> None:
    cell.add_user("root", "admin", "root-password")  # agebot users add root --role admin
    page = open_page(f"http://127.0.0.1:{cell.http_port}")
    page.wait_for_selector('.ag-status[data-connected="true"]', timeout=90_000)
    open_tab(page, "Login")
    field(page, "User").fill("root")
    field(page, "Password").fill("root-password")
    click(page, "Log in")
    page.wait_for_selector(".ag-login[data-role=admin]")
    page.get_by_text("Users (admin)").first.wait_for()  # shown to admins, open
    field(page, "User name").fill("anna")
    choose(page, "Role", "engineer")
    field(page, "New password").fill("anna-password")
    click(page, "Add")
    page.locator('.ag-users td:text-is("anna")').first.wait_for(timeout=30_000)
    with cell.client("anna-script") as anna:
        assert anna.login("anna", "anna-password")["role"] == "engineer"
        anna.save_point("taught_by_anna", frame="ACS")
    # the cell has users now: a browser that is not logged in is a viewer (one page at a
    # time: two software-rendered scenes are twice the load)
    page.close()
    other = open_page(f"http://127.0.0.1:{cell.http_port}")
    other.wait_for_selector('.ag-status[data-connected="true"]', timeout=90_000)
    click(other, "Take control")
    other.get_by_text("needs the operator role, this browser has viewer").first.wait_for(
        timeout=30_000)
