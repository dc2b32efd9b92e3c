"""The HMI in headless chromium against the real cell: ``agebot serve --headless`` (controller,
seven drive processes, Zenoh API, store) in a subprocess, and the HMI as its API client.

One cell serves the whole module (it takes seconds to start); each test leaves it standing,
enabled or not, with no jog and no lease held. The store holds an engineer ``eng``.
"""

from __future__ import annotations

import contextlib
import functools
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import (
    HERE,
    choose,
    click,
    enable_in_hmi,
    engineer_cell,
    engineer_client,
    field,
    login_as_engineer,
    open_tab,
    running_hmi,
    set_mode_in_hmi,
    wait_for,
)
from forged_client import ForgedClient

from server.hmi.app import HmiApp
from server.hmi.devcell import DevCell
from server.hmi.jog import HOLD_HZ

RECIPES = HERE / "recipes"


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[DevCell]:
    yield from engineer_cell(tmp_path_factory, "cell")


@pytest.fixture(scope="module")
def hmi(cell: DevCell) -> Iterator[HmiApp]:
    yield from running_hmi(cell.endpoint, cell.robot_id)


@pytest.fixture(scope="module")
def robot(cell: DevCell) -> Iterator[Any]:
    """An API client that watches and cleans up between tests: the engineer's login (the
    cell has a user, so it is no local pendant)."""
    yield from engineer_client(cell)


@pytest.fixture
def url(hmi: HmiApp, robot: Any) -> Iterator[str]:
    yield f"http://127.0.0.1:{hmi.port}"
    # leave the cell as the next test expects it: nobody holds control, no E-stop latched
    with contextlib.suppress(Exception):
        state = robot.state()
        if state["estop"] or state["state"] == "error_stop":
            robot.acquire("test-cleanup")
            robot.reset()
            robot.release()


LEASE_UNDER_LOAD = pytest.mark.xfail(
    strict=False, reason="a recipe run beside a software-rendered chromium on a loaded 2-core "
    "machine: once in a fresh-clone run the HMI's control lease (renewed every 0.25 s, 1 s to "
    "live) expired 2 s into the run and stopped it (lease_expired); which process held up the "
    "renewal is not known yet. The run itself is tested without a browser in "
    "tests/integration/test_examples.py and test_first_run.py")


def _no_holder(robot: Any) -> bool:
    return not (robot.state().get("control") or {}).get("holder")


def _state(robot: Any) -> dict[str, Any]:
    return dict(robot.state())


def _operate(page: Any, robot: Any, mode: str = "T1") -> None:
    """Log in as engineer, take control, acknowledge alarms, enable; wait for standby; set
    the operating ``mode`` (``T1`` to jog, ``AUTO`` to run a recipe)."""
    login_as_engineer(page)
    click(page, "Take control")
    page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])')
    _ready(page, robot)
    set_mode_in_hmi(page, mode)
    open_tab(page, "Jog")


def _ready(page: Any, robot: Any) -> None:
    """Reset and enable through the HMI until the cell stands enabled (standby)."""
    enable_in_hmi(page, robot)


def _start_jog(page: Any, robot: Any, hmi: HmiApp, label: str) -> None:
    """Make the cell ready (standby), then hold ``label`` until the cell jogs."""
    _ready(page, robot)
    _hold(page, label, hmi)
    wait_for(lambda: _jogging(robot), timeout=10.0,
             what=lambda: f"the jog ({_diag(hmi, robot)})")


def _hold(page: Any, label: str, hmi: HmiApp) -> None:
    """Press and keep pressing ``label``; make sure the HMI received the press."""
    button = page.get_by_role("button", name=label, exact=True)

    def pressed_since(t: float) -> bool:
        return any(ui.jog.worker.last_hold > t for ui in list(hmi.clients.values()))

    for _ in range(3):
        button.hover()
        t = time.monotonic()
        page.mouse.down()
        with contextlib.suppress(pytest.fail.Exception):
            wait_for(functools.partial(pressed_since, t), timeout=5.0,
                     what="the press to reach the HMI")
            return
        page.mouse.up()
    pytest.fail(f"pressing {label!r} never reached the HMI")


def _release(page: Any, hmi: HmiApp) -> None:
    """Release the mouse and wait until the HMI has processed the release (the click)."""
    t = time.monotonic()
    page.mouse.up()
    wait_for(lambda: any(ui.jog.worker.released_at > t for ui in list(hmi.clients.values())),
             timeout=20.0, what="the HMI to see the release")


def _diag(hmi: HmiApp, robot: Any) -> str:
    """What the HMI sent and what the cell says, for failure messages."""
    sent = [(round(t - time.monotonic(), 2), w) for ui in list(hmi.clients.values())
            for t, w in ui.jog.worker.sent[-8:]]
    with contextlib.suppress(Exception):
        s = robot.state()
        return (f"HMI sent {sent}; cell {s['state']}, program {s['program']}, "
                f"alarms {s['alarms'][-3:]}")
    return f"HMI sent {sent}; cell does not answer"


def _run_diag(robot: Any) -> str:
    """The last run, the alarms, the loop's lateness and each drive's late samples."""
    s = _state(robot)
    late = {d["axis"]: (d["late"], d["underruns"]) for d in s["drives"]}
    return (f"last run {robot.recipe_runs()[:1]}, alarms {s['alarms'][-2:]}, loop "
            f"{s['loop']}, drives (late, underruns) {late}")


def _jogging(robot: Any) -> bool:
    s = _state(robot)
    return s["program"]["kind"] == "jog" and abs(s["joint_velocities"][0]) > 1.0


def _standing(robot: Any) -> bool:
    s = _state(robot)
    return s["state"] in ("standby", "disabled") and s["program"]["kind"] != "jog" and max(
        abs(v) for v in s["joint_velocities"]) < 1e-3


def test_page_loads_renders_the_cell_and_a_viewer_cannot_jog(url: str, hmi: HmiApp,
                                                              robot: Any,
                                                              open_page: Any) -> None:
    page = open_page(url)
    page.wait_for_selector('.ag-status[data-connected="true"]')
    page.locator("canvas").first.wait_for()
    wait_for(lambda: hmi.scene.updates > 0, what="a robot pose from the state publication")
    d1 = float(page.locator("[data-axis=d1]").first.inner_text())
    assert d1 == pytest.approx(_state(robot)["joints"][0], abs=0.1)
    # this browser is a viewer: its jog buttons are disabled, and a hand-made client that
    # sends the hold messages anyway moves nothing
    button = page.get_by_role("button", name="d1 +", exact=True)
    assert button.is_disabled()
    before = _state(robot)["joints"]
    forged = ForgedClient(url)
    try:
        uuid = forged.button_uuid("d1 +")
        for _ in range(15):
            forged.send({"type": "GuiButtonHoldMessage", "uuid": uuid, "frequency": HOLD_HZ})
            time.sleep(0.05)
        wait_for(lambda: any("jog refused: the viewer role" in str(m)
                             for m in list(forged.messages)), what="the refusal notice")
    finally:
        forged.close()
    state = _state(robot)
    assert state["program"]["kind"] != "jog"
    assert max(abs(a - b) for a, b in zip(state["joints"], before, strict=True)) < 0.05


LOW = (100.0, 0.0, 90.0, 0.0, 63.6387, 63.6387, 63.6387)
"""139 mm under the drives' home [mm, deg]: the part at the gripper hangs below the walls'
tops, 40 mm before the load station's entry wall."""


def test_a_jog_towards_a_wall_halts_before_it_and_the_pendant_says_why(
        url: str, robot: Any, hmi: HmiApp, open_page: Any) -> None:
    _move_to(robot, LOW)
    page = open_page(url)
    _operate(page, robot)
    _start_jog(page, robot, hmi, "d1 +")
    halt = page.locator('.ag-jog-halt[data-halted="true"]')
    halt.wait_for(timeout=20000)
    assert halt.inner_text() == "jog halted 10 mm before load entry wall: part"
    # the 3D view marks the nearest pair: the part's surface and the wall, 10 mm apart
    wait_for(lambda: hmi.scene.halt.shown is not None, what="the halt's mark in 3D")
    body, wall = (np.array(p) for p in hmi.scene.halt.shown)
    assert 200.0 <= wall[2] <= 220.0 and 9.0 <= float(np.linalg.norm(wall - body)) <= 15.0
    _release(page, hmi)
    wait_for(lambda: _standing(robot), timeout=5.0, what="the robot to stand")
    assert _state(robot)["joints"][0] < 140.0  # 28 mm from LOW, not on through the wall


def test_hold_to_run_and_estop(url: str, robot: Any, hmi: HmiApp, open_page: Any) -> None:
    wait_for(lambda: _no_holder(robot), timeout=20.0, what="the last page to give control back")
    _home(robot)  # clear of every wall: d1 runs the belt
    page = open_page(url)
    _operate(page, robot)
    # holding d1 + moves the belt axis; releasing stops it
    start = _state(robot)["joints"][0]
    _start_jog(page, robot, hmi, "d1 +")
    wait_for(lambda: _state(robot)["joints"][0] > start + 5.0, timeout=10.0,
             what=lambda: f"d1 to move ({_diag(hmi, robot)})")
    assert _state(robot)["program"]["kind"] == "jog"
    _release(page, hmi)
    wait_for(lambda: _standing(robot), timeout=5.0, what="the robot to stand")
    stopped = _state(robot)["joints"][0]
    time.sleep(0.4)
    assert abs(_state(robot)["joints"][0] - stopped) < 0.05
    assert stopped > start + 5.0
    # E-STOP works from any browser and any role: a viewer's pendant presses it mid-jog
    _start_jog(page, robot, hmi, "d1 +")
    other = open_page(url)
    click(other, "E-STOP")
    other.wait_for_selector('.ag-status[data-estop="true"]')
    wait_for(lambda: max(abs(v) for v in _state(robot)["joint_velocities"]) < 1e-3,
             timeout=5.0, what="standstill after the E-stop")
    assert _state(robot)["state"] == "estop"
    _release(page, hmi)
    page.wait_for_selector('.ag-status[data-estop="true"]')
    # it latches: enabling is refused until a reset
    click(page, "Enable")
    page.get_by_text("enable failed").first.wait_for()
    time.sleep(0.3)
    assert _state(robot)["estop"] and _state(robot)["state"] == "estop"
    click(page, "Reset")
    page.wait_for_selector('.ag-status[data-estop="false"]')
    wait_for(lambda: _state(robot)["state"] == "disabled", timeout=20.0,
             what="disabled after reset")


def test_closing_the_tab_mid_jog_stops_the_robot(url: str, robot: Any, hmi: HmiApp,
                                                 open_page: Any) -> None:
    page = open_page(url)
    _operate(page, robot)
    _start_jog(page, robot, hmi, "d1 -")
    page.close()
    wait_for(lambda: _standing(robot), timeout=5.0, what="the robot to stop")
    wait_for(lambda: _no_holder(robot), timeout=5.0, what="the lease to be given back")
    alarms = [a.get("code") for a in _state(robot)["alarms"]]
    assert "lease_expired" not in alarms, "the HMI must give control back, not let it expire"


def _upload(page: Any, path: Path) -> None:
    with page.expect_file_chooser() as chooser:
        click(page, "Upload recipe (YAML)")
    chooser.value.set_files(str(path))


def test_a_malformed_recipe_shows_its_line_and_changes_nothing(url: str, robot: Any,
                                                              open_page: Any) -> None:
    page = open_page(url)
    login_as_engineer(page)
    open_tab(page, "Recipes")
    before = robot.list_recipes()
    _upload(page, RECIPES / "hmi-broken.yaml")
    report = page.locator('.ag-check[data-ok="false"]')
    report.wait_for(timeout=180_000)  # the cell checks in a worker process: slow when busy
    assert report.locator('.ag-err[data-line="12"]').count() == 1
    assert "speed" in report.inner_text()
    assert "nothing was stored" in report.inner_text()
    assert robot.list_recipes() == before


HOME = (600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639)
"""hmi-short's home [mm, deg], clear of every wall."""


DRIVES_HOME = (100.0, 0.0, 80.0, 10.0, 63.6387, 63.6387, 63.6387)
"""Where the drives start [mm, deg]: the part at the gripper clears every wall along the belt."""


def _home(robot: Any) -> None:
    """PTP to :data:`HOME` by the drives' home, then give control back: the jog tests before
    leave the robot where their holds ended, a straight PTP from beside the load station's
    entry wall would pass through it (and is refused)."""
    _move_to(robot, DRIVES_HOME)
    _move_to(robot, HOME)


def _move_to(robot: Any, joints: tuple[float, ...]) -> None:
    """PTP to ``joints`` [mm, deg] through the API, then give control back."""
    robot.acquire()
    try:
        if _state(robot)["state"] in ("estop", "error_stop"):
            robot.reset()
        if _state(robot)["state"] == "disabled":
            robot.enable()
        robot.move_ptp(joints, speed=0.5)
    finally:
        robot.release()


@LEASE_UNDER_LOAD
def test_a_good_recipe_runs_with_progress_shown(url: str, robot: Any, open_page: Any) -> None:
    _home(robot)
    page = open_page(url)
    _operate(page, robot, mode="AUTO")
    open_tab(page, "Recipes")
    # a good one: check passed, previewed in 3D, run with the progress shown
    _upload(page, RECIPES / "hmi-short.yaml")
    page.wait_for_selector('.ag-check[data-ok="true"]', timeout=180_000)
    wait_for(lambda: field(page, "Recipe").input_value() == "hmi-short", what="the recipe list")
    click(page, "Preview path in 3D")
    page.get_by_text("path points shown").first.wait_for(timeout=180_000)
    click(page, "Run")
    page.wait_for_selector('.ag-progress[data-running="true"]', timeout=60_000)
    seen: list[float] = []

    def progressed() -> bool:
        el = page.locator(".ag-progress").first
        if el.get_attribute("data-running") == "true":
            seen.append(float(el.get_attribute("data-progress") or 0.0))
        return len(seen) > 0 and max(seen) > 0.0

    wait_for(progressed, timeout=60.0,
             what=lambda: f"progress above 0 % (seen {seen[-3:]}, {_run_diag(robot)})")
    assert "step" in page.locator(".ag-progress").first.inner_text()
    wait_for(lambda: robot.recipe_runs()[0].get("outcome") != "running", timeout=120.0,
             what="the end of the recipe run")
    runs = robot.recipe_runs()
    assert runs[0].get("outcome") == "completed", _run_diag(robot)
    assert runs[0].get("recipe_name") == "hmi-short"


def test_a_point_taught_in_pcs_survives_a_restart(url: str, cell: DevCell, robot: Any,
                                                  hmi: HmiApp, open_page: Any) -> None:
    page = open_page(url)
    login_as_engineer(page)  # teaching needs the engineer role, not control
    open_tab(page, "Teach")
    field(page, "Point name").fill("wash_entry")
    choose(page, "Frame", "PCS")
    choose(page, "PCS", "washing")
    click(page, "Save point")
    row = page.locator('tr[data-point="wash_entry"]')
    row.wait_for()
    assert "PCS washing" in row.inner_text()
    saved = next(p for p in robot.list_points() if p["name"] == "wash_entry")
    # restart the cell on the same endpoint and data folder; the HMI reconnects by itself
    cell.stop()
    page.wait_for_selector('.ag-status[data-connected="false"]', timeout=20_000)
    cell.start()
    page.wait_for_selector('.ag-status[data-connected="true"]', timeout=60_000)
    page.reload()
    open_tab(page, "Teach")
    row = page.locator('tr[data-point="wash_entry"]')
    row.wait_for(timeout=30_000)
    assert "PCS washing" in row.inner_text()
    with cell.client("test-after-restart") as fresh:
        again = next(p for p in fresh.list_points() if p["name"] == "wash_entry")
    assert again["frame"] == "PCS" and again["pcs"] == "washing"
    assert again["values"] == pytest.approx(saved["values"])
