"""The HMI in headless chromium in front of an in-process fake cell (fast logic tests).

The same behaviour is shown against the real cell (``agebot serve``) in ``test_hmi_cell.py``.
"""

from __future__ import annotations

import time
from typing import Any

import imageio.v3 as iio
import numpy as np
from conftest import click, wait_for
from forged_client import ForgedClient

from server.hmi.jog import HOLD_HZ


def _colour_pixels(canvas: Any, rgb: tuple[int, int, int], tol: int = 45) -> int:
    """Number of pixels of the canvas within ``tol`` of ``rgb`` (shading changes them)."""
    img = iio.imread(canvas.screenshot())[..., :3].astype(int)
    return int((np.abs(img - np.array(rgb)).max(axis=-1) < tol).sum())


def _take_control_and_enable(page: Any, cell: Any) -> None:
    click(page, "Take control")
    wait_for(lambda: cell.holder is not None, what="the lease")
    page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])')
    click(page, "Enable")
    wait_for(lambda: cell.state == "standby", what="standby")
    page.wait_for_selector('.ag-status[data-state="standby"]')


def test_page_loads_and_renders_the_scene(fake_hmi: Any, open_page: Any) -> None:
    app, _cell, url = fake_hmi
    page = open_page(url)
    page.wait_for_selector('.ag-status[data-connected="true"]')
    canvas = page.locator("canvas").first
    canvas.wait_for()
    wait_for(lambda: app.scene.updates > 5, what="robot pose updates")
    # the robot is orange, the washing chamber blue: both must be on screen
    wait_for(lambda: _colour_pixels(canvas, (240, 125, 25)) > 200, timeout=20.0,
             what="the orange robot in the 3D view")
    assert _colour_pixels(canvas, (60, 120, 200), tol=60) > 200, "no washing chamber drawn"
    assert page.locator("[data-axis=d1]").first.inner_text() == "600.0"


def test_hold_d1_plus_moves_the_belt_axis_and_release_stops_it(fake_hmi: Any,
                                                                open_page: Any) -> None:
    _app, cell, url = fake_hmi
    page = open_page(url)
    _take_control_and_enable(page, cell)
    start = cell.joints[0]
    page.get_by_role("button", name="d1 +", exact=True).hover()
    page.mouse.down()
    wait_for(lambda: cell.joints[0] > start + 20.0, what="d1 to move")
    assert cell.jog is not None and cell.jog[0] == 0 and cell.jog[1] > 0
    page.mouse.up()
    wait_for(lambda: cell.jog is None, what="the jog to stop")
    stopped_at = cell.joints[0]
    time.sleep(0.3)
    assert cell.joints[0] == stopped_at
    verbs = [entry[1:] for entry in cell.log if entry[1] == "jog"]
    assert verbs[-1][1].get("stop") is True, "the release must send an explicit jog stop"
    watchdog = [e for e in cell.log if e[1] == "watchdog"]
    assert watchdog == [], "the jog must not rely on the cell's renewal watchdog"


def test_closing_the_tab_mid_jog_stops_the_robot(fake_hmi: Any, open_page: Any) -> None:
    app, cell, url = fake_hmi
    page = open_page(url)
    _take_control_and_enable(page, cell)
    page.get_by_role("button", name="d1 +", exact=True).hover()
    page.mouse.down()
    wait_for(lambda: cell.jog is not None, what="the jog to start")
    page.close()
    wait_for(lambda: cell.jog is None, what="the jog to stop after the tab closed")
    wait_for(lambda: cell.holder is None, what="the lease to be given back")
    assert not app.clients


def test_a_viewer_cannot_jog_even_with_a_forged_message(fake_hmi: Any, open_page: Any) -> None:
    app, cell, url = fake_hmi
    page = open_page(url)
    button = page.get_by_role("button", name="d1 +", exact=True)
    assert button.is_disabled()
    start = list(cell.joints)
    button.hover(force=True)
    page.mouse.down()
    time.sleep(0.3)
    page.mouse.up()
    # a hand-made client sends the hold messages the disabled button would not
    forged = ForgedClient(url)
    try:
        uuid = forged.button_uuid("d1 +")
        for _ in range(10):
            forged.send({"type": "GuiButtonHoldMessage", "uuid": uuid, "frequency": HOLD_HZ})
            time.sleep(0.05)
        forged.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": True}})
        wait_for(lambda: any("jog refused: the viewer role" in str(m)
                             for m in list(forged.messages)), what="the refusal notice")
    finally:
        forged.close()
    assert cell.joints == start
    assert not [e for e in cell.log if e[1] == "jog"]
    assert all(ui.session.role == "viewer" for ui in app.clients.values())
