"""The Alarms and Audit tabs in headless chromium against a real cell (``agebot serve
--headless``, seven drive processes, the store), the HMI as its API client.

An engineer ``eng`` presses E-STOP and Reset in the HMI; the Alarms tab then lists the
E-stop alarm acknowledged by ``eng``, the Audit tab shows the reset to the engineer and
nothing to a viewer.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from typing import Any

import pytest
from conftest import (
    click,
    engineer_cell,
    engineer_client,
    login_as_engineer,
    open_tab,
    running_hmi,
    wait_for,
)

from server.hmi.app import HmiApp
from server.hmi.devcell import DevCell


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DevCell]:
    yield from engineer_cell(tmp_path_factory, "history-cell")


@pytest.fixture(scope="module")
def hmi(cell: DevCell) -> Iterator[HmiApp]:
    yield from running_hmi(cell.endpoint, cell.robot_id)


@pytest.fixture(scope="module")
def robot(cell: DevCell) -> Iterator[Any]:
    """An API client that watches: the engineer's login."""
    yield from engineer_client(cell, "test-observer")


def test_the_alarms_tab_shows_an_estop_acknowledged_by_who_reset(
        hmi: HmiApp, robot: Any, open_page: Any) -> None:
    url = f"http://127.0.0.1:{hmi.port}"
    page = open_page(url)
    login_as_engineer(page)
    click(page, "Take control")
    page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])')
    try:
        click(page, "E-STOP")
        page.wait_for_selector('.ag-status[data-estop="true"]')
        open_tab(page, "Alarms")
        # the active alarm is listed as it comes, before any reset
        page.wait_for_selector('.ag-alarm-history tr[data-code="estop"][data-active="true"]')
        click(page, "Reset")
        page.wait_for_selector('.ag-status[data-estop="false"]')
        row = page.locator('.ag-alarm-history tr[data-code="estop"][data-acknowledged-by="eng"]')
        row.first.wait_for()
        assert "E-stop pressed by" in row.first.inner_text()
        assert page.locator('.ag-alarm-history tr[data-active="true"]').count() == 0
        history = robot.alarm_history()
        assert history[0]["code"] == "estop" and history[0]["acknowledged_by"] == "eng"
        # the engineer reads the audit log: the reset is there
        open_tab(page, "Audit")
        page.wait_for_selector('.ag-audit tr[data-action="reset"]')
        assert not page.locator(".ag-audit-locked").first.is_visible()
    finally:
        with contextlib.suppress(Exception):
            click(page, "Release control")
        if robot.state()["estop"]:
            robot.acquire("test-cleanup")
            robot.reset()
            robot.release()


def test_a_viewer_sees_the_alarm_history_but_not_the_audit_log(
        hmi: HmiApp, robot: Any, open_page: Any) -> None:
    robot.acquire("test-setup")  # an E-stop and its reset, by the API's engineer
    try:
        robot.estop()
        robot.reset()
    finally:
        robot.release()
    page = open_page(f"http://127.0.0.1:{hmi.port}")  # not logged in: a viewer
    open_tab(page, "Alarms")
    page.wait_for_selector('.ag-alarm-history tr[data-code="estop"][data-acknowledged-by="eng"]')
    open_tab(page, "Audit")
    wait_for(lambda: page.locator(".ag-audit-locked").first.is_visible(),
             what="the audit log's note for a viewer")
    assert page.locator(".ag-audit tr[data-action]").count() == 0
