"""The IO tab in headless chromium against the real cell (``agebot serve --headless``): an
engineer with control forces a signal and releases it, a viewer sees the signals without the
force controls and a forged force from it is refused; the part is drawn where the line has it
(on the load station, at the gripper once picked), a forced spray while it is on.

One cell serves the module; the store holds an engineer ``eng``, so a browser that is not
logged in is a viewer.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import (
    choose,
    click,
    engineer_cell,
    engineer_client,
    login_as_engineer,
    open_tab,
    running_hmi,
    wait_for,
)
from forged_client import ForgedClient

from server.hmi.app import HmiApp
from server.hmi.devcell import DevCell


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DevCell]:
    yield from engineer_cell(tmp_path_factory, "cell")


@pytest.fixture(scope="module")
def hmi(cell: DevCell) -> Iterator[HmiApp]:
    yield from running_hmi(cell.endpoint, cell.robot_id)


@pytest.fixture(scope="module")
def robot(cell: DevCell) -> Iterator[Any]:
    """An engineer's API client that watches the cell and releases what a test left forced."""
    yield from engineer_client(cell, "test-observer")


@pytest.fixture
def url(hmi: HmiApp, robot: Any) -> Iterator[str]:
    yield f"http://127.0.0.1:{hmi.port}"
    forced = list(robot.state().get("io_forced") or [])
    if forced:
        wait_for(lambda: not (robot.state().get("control") or {}).get("holder"),
                 what="the browser to give control back")
        robot.acquire("test-cleanup")
        try:
            for name in forced:
                robot.io_release(name)
        finally:
            robot.release()


def _signals(robot: Any) -> dict[str, dict[str, Any]]:
    return {s["name"]: s for s in robot.io_list()}


def _row(page: Any, signal: str, **attrs: str) -> Any:
    extra = "".join(f'[data-{k}="{v}"]' for k, v in attrs.items())
    return page.locator(f'tr[data-signal="{signal}"]{extra}')


def test_an_engineer_forces_a_signal_and_releases_it(url: str, robot: Any, hmi: HmiApp,
                                                     open_page: Any) -> None:
    before = _signals(robot)
    assert before["part_present"]["direction"] == "input"
    assert not any(s["forced"] for s in before.values())
    page = open_page(url)
    login_as_engineer(page)
    click(page, "Take control")
    page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])')
    open_tab(page, "IO")
    present = "true" if before["part_present"]["state"] else "false"
    _row(page, "part_present", direction="input", forced="false", state=present).wait_for()
    assert _row(page, "spray.washing", direction="output").count() == 1
    # the status bar counts the line's cycles; the 3D view has the waiting part on its station
    page.wait_for_selector('.ag-cycle[data-cycles="0"]')
    wait_for(lambda: hmi.scene.part.place == robot.state()["line"]["part"],
             what="the part drawn where the line has it")
    # force the input against the simulation, and a spray on
    choose(page, "Signal", "part_present")
    click(page, "Force off")
    _row(page, "part_present", forced="true", state="false", source="forced").wait_for()
    assert _signals(robot)["part_present"] == {
        "name": "part_present", "direction": "input", "state": False, "forced": True,
        "source": "forced"}
    choose(page, "Signal", "spray.washing")
    click(page, "Force on")
    _row(page, "spray.washing", forced="true", state="true").wait_for()
    wait_for(lambda: hmi.scene.cells._media[("spray", "washing")].visible,
             what="the washing chamber's spray drawn")
    assert sorted(robot.state()["io_forced"]) == ["part_present", "spray.washing"]
    # release both: the simulation and the program have them again
    click(page, "Release")
    _row(page, "spray.washing", forced="false", state="false").wait_for()
    wait_for(lambda: not hmi.scene.cells._media[("spray", "washing")].visible,
             what="the spray gone")
    choose(page, "Signal", "part_present")
    click(page, "Release")
    _row(page, "part_present", forced="false", source="simulated").wait_for()
    after = _signals(robot)
    assert not any(s["forced"] for s in after.values())
    assert after["part_present"]["state"] == before["part_present"]["state"]
    click(page, "Release control")
    wait_for(lambda: not (robot.state().get("control") or {}).get("holder"),
             what="control given back")


def test_a_viewer_sees_the_signals_but_cannot_force_them(url: str, robot: Any,
                                                          open_page: Any) -> None:
    page = open_page(url)
    open_tab(page, "IO")
    _row(page, "part_present", direction="input", forced="false").wait_for()
    assert _row(page, "gripper", direction="output").count() == 1
    for label in ("Force on", "Force off", "Release"):
        assert page.get_by_role("button", name=label, exact=True).filter(
            visible=True).count() == 0
    assert "engineer role and control" in page.locator(".ag-io-note").first.inner_text()
    # a hand-made client sends the click that no viewer's page offers: refused, nothing forced
    forged = ForgedClient(url)
    try:
        forged.send({"type": "GuiUpdateMessage", "uuid": forged.button_uuid("Force on"),
                     "updates": {"value": True}})
        wait_for(lambda: any("refused: the viewer role may not do this" in str(m)
                             for m in list(forged.messages)), what="the refusal notice")
    finally:
        forged.close()
    assert robot.state()["io_forced"] == []
    assert not any(s["forced"] for s in _signals(robot).values())



HOME = (600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639)
"""The example recipes' home [mm, deg]: the wrist over the load station."""


def _enable(robot: Any) -> None:
    """Reset and enable through the API until the cell stands enabled (the drives may report
    late on a busy machine, or alarms of the start may be active)."""
    deadline = time.monotonic() + 90.0
    while robot.state()["state"] != "standby":
        if time.monotonic() > deadline:
            pytest.fail(f"the cell does not reach standby: {robot.state()['alarms'][-3:]}")
        with contextlib.suppress(Exception):
            if robot.state()["state"] != "disabled" or robot.state()["alarms"]:
                robot.reset()
            robot.enable()
        with contextlib.suppress(pytest.fail.Exception):
            wait_for(lambda: robot.state()["state"] == "standby", timeout=10.0, what="standby")


def test_the_part_is_drawn_where_the_line_has_it(url: str, robot: Any, hmi: HmiApp,
                                                  open_page: Any) -> None:
    page = open_page(url)
    page.wait_for_selector('.ag-cycle[data-part="load"]')
    wait_for(lambda: hmi.scene.part.placed.visible and not hmi.scene.robot.part.visible,
             what="the waiting part drawn on the load station")
    robot.acquire("test-part")
    try:
        _enable(robot)
        robot.move_ptp(HOME, speed=0.5)  # over the load station
        # closing the gripper there picks the part: drawn at the gripper, moving with it
        robot.io_force("gripper", True)
        page.wait_for_selector('.ag-cycle[data-part="gripper"]')
        wait_for(lambda: hmi.scene.robot.part.visible and not hmi.scene.part.placed.visible,
                 what="the part drawn at the gripper")
        # opening it there puts the part back on the station
        robot.io_release("gripper")
        page.wait_for_selector('.ag-cycle[data-part="load"][data-cycles="0"]')
        wait_for(lambda: hmi.scene.part.placed.visible and not hmi.scene.robot.part.visible,
                 what="the part drawn on the load station again")
    finally:
        with contextlib.suppress(Exception):
            robot.io_release("gripper")
        robot.release()
