"""Fixtures of the HMI tests: Debian's chromium through Playwright, HMIs on free ports.

Playwright never downloads a browser here: it drives ``/usr/bin/chromium`` (the Makefile
installs it). Every test that fails leaves a screenshot of each page it opened in
``test-artifacts/browser/``.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from server.bus.zenoh_session import free_port

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(HERE))

CHROMIUM = os.environ.get("AGEBOT_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]
ARTIFACTS = ROOT / "test-artifacts" / "browser"
os.environ.setdefault("PLAYWRIGHT_SKIP_BROWSER_DOWNLOAD", "1")
# A software-rendered chromium on a shared 2-core machine delays its 100 ms hold-to-run timer by
# up to ~2 s while it renders a moving scene; the HMI would then stop and restart a held jog.
# Release and tab close stop at once whatever this is (server/hmi/jog.py).
os.environ.setdefault("AGEBOT_HMI_HOLD_TIMEOUT_S", "2.5")


ENGINEER = ("eng", "eng-secret-42")
"""The engineer in the store of an :func:`engineer_cell`: (user, password)."""


def engineer_cell(tmp_path_factory: pytest.TempPathFactory, name: str) -> Iterator[Any]:
    """A real cell (``agebot serve --headless`` in a subprocess, seven drive processes, the
    store) whose store holds :data:`ENGINEER`, added as an admin does on the host, for as long
    as the caller iterates (``yield from`` in a fixture)."""
    from cellproc import add_user

    from server.hmi.devcell import DevCell

    path = tmp_path_factory.mktemp(name)
    add_user(path, ENGINEER[0], "engineer", ENGINEER[1])
    cell = DevCell(path, path / "serve.log")
    try:
        cell.start()
    except RuntimeError as exc:
        pytest.fail(str(exc))
    try:
        yield cell
    finally:
        cell.stop()


def engineer_client(cell: Any, name: str = "test-observer") -> Iterator[Any]:
    """An API client of ``cell`` logged in as :data:`ENGINEER`, while the caller iterates."""
    with cell.client(name) as robot:
        robot.login(*ENGINEER)
        yield robot


def login_as_engineer(page: Any) -> None:
    """Log ``page`` in as :data:`ENGINEER` in its Login tab."""
    open_tab(page, "Login")
    field(page, "User").fill(ENGINEER[0])
    field(page, "Password").fill(ENGINEER[1])
    click(page, "Log in")
    page.wait_for_selector(".ag-login[data-role=engineer]")


def running_hmi(endpoint: str, robot_id: str) -> Iterator[Any]:
    """The real HMI (:func:`server.hmi.app.start_hmi`) on a free port, against the cell at
    ``endpoint``, for as long as the caller iterates (``yield from`` in a fixture)."""
    from server.hmi.app import start_hmi

    app = start_hmi(connect=endpoint, robot_id=robot_id, port=free_port())
    try:
        yield app
    finally:
        app.stop()


def wait_for(predicate: Callable[[], Any], timeout: float = 10.0, period: float = 0.02,
             what: str | Callable[[], str] = "condition") -> Any:
    """Poll ``predicate`` until it returns a truthy value; fail the test after ``timeout``.

    ``what`` names the condition in the failure (a callable is asked at failure time).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            text = what() if callable(what) else what
            pytest.fail(f"timed out after {timeout} s waiting for {text}")
        time.sleep(period)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[Any]) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    setattr(item, f"rep_{report.when}", report)


@pytest.fixture(scope="session")
def browser() -> Iterator[Any]:
    """One headless Debian chromium for the session."""
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    from server.hmi.devcell import niced_executable

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=niced_executable(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture
def open_page(browser: Any, request: pytest.FixtureRequest) -> Iterator[Callable[..., Any]]:
    """``open_page(url)``: a new browser context and page on ``url`` with the HMI loaded.

    On failure, an expected one (xfail) too, every page still open gets a screenshot in
    ``test-artifacts/browser``, beside the failure's text (``<test>.txt``).
    """
    contexts: list[Any] = []
    pages: list[Any] = []

    def open_(url: str, wait_status: bool = True) -> Any:
        ctx = browser.new_context(viewport={"width": 1024, "height": 720})
        contexts.append(ctx)
        page = ctx.new_page()
        page.set_default_timeout(45_000)
        pages.append(page)
        page.goto(url)
        if wait_status:
            page.wait_for_selector(".ag-status", timeout=90_000)
        return page

    yield open_
    report = getattr(request.node, "rep_call", None)
    # an expected failure (xfail) hides its message from the summary: keep it with the pictures
    expected = report is not None and report.skipped and hasattr(report, "wasxfail")
    if report is not None and (report.failed or expected):
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.nodeid)
        (ARTIFACTS / f"{name}.txt").write_text(str(report.longrepr), encoding="utf-8")
        for k, page in enumerate(pages):
            try:
                if not page.is_closed():
                    page.screenshot(path=str(ARTIFACTS / f"{name}-{k}.png"))
            except Exception:
                pass
    for ctx in contexts:
        with contextlib.suppress(Exception):
            ctx.close()


@pytest.fixture
def fake_hmi() -> Iterator[tuple[Any, Any, str]]:
    """An HMI on a free port in front of a :class:`fake_cell.FakeCell`: (app, cell, url)."""
    from fake_cell import FakeCell, fake_factory

    from server.hmi.app import start_hmi

    cell = FakeCell()
    app = start_hmi(port=free_port(), factory=fake_factory(cell))
    try:
        yield app, cell, f"http://127.0.0.1:{app.port}"
    finally:
        app.stop()
        cell.close()


def click(page: Any, name: str) -> None:
    """Click the button labelled ``name`` (without waiting for navigations: there are none)."""
    page.get_by_role("button", name=name, exact=True).click(no_wait_after=True)


def session_of(app: Any, timeout: float = 10.0) -> Any:
    """The ClientUi of the only browser connected to ``app``."""
    return wait_for(lambda: next(iter(app.clients.values()), None), timeout, what="a browser")


def field(page: Any, label: str) -> Any:
    """The visible input (text or dropdown) that viser labels ``label``."""
    return page.locator(f"div:has(> div > p > label:text-is('{label}')) input").filter(
        visible=True).first


def choose(page: Any, label: str, option: str) -> None:
    """Pick ``option`` in the visible dropdown labelled ``label``."""
    field(page, label).click(no_wait_after=True)
    page.get_by_role("option", name=option, exact=True).filter(visible=True).first.click(
        no_wait_after=True)


def open_tab(page: Any, name: str, timeout: float = 45.0) -> None:
    """Select the control panel tab ``name`` (clicks again if a busy page missed the click)."""
    tab = page.get_by_role("tab", name=name, exact=True).first
    deadline = time.monotonic() + timeout
    while True:
        tab.click(no_wait_after=True)
        try:
            page.wait_for_function("el => el.getAttribute('aria-selected') === 'true'",
                                   arg=tab.element_handle(), timeout=5_000)
            return
        except Exception:
            if time.monotonic() > deadline:
                raise


def set_mode_in_hmi(page: Any, label: str) -> None:
    """Press the status bar's Mode button ``label`` (``T1`` or ``AUTO``) and wait until the
    cell's state says that mode."""
    click(page, label)
    page.wait_for_selector(f'.ag-badge[data-key="mode"]:text-is("{label}")', timeout=20_000)


def enable_in_hmi(page: Any, robot: Any) -> None:
    """Reset and enable with the HMI's buttons until the cell stands enabled (standby).

    ``robot`` is an API client that watches the cell. The drives may report late on a busy
    machine, or alarms of the start may be active: then reset first, and try again.
    """
    deadline = time.monotonic() + 90.0
    while robot.state()["state"] != "standby":
        if time.monotonic() > deadline:
            pytest.fail(f"the cell does not reach standby: {robot.state()['alarms'][-3:]}")
        state = robot.state()
        if state["state"] != "disabled" or state["alarms"]:
            click(page, "Reset")
            with contextlib.suppress(pytest.fail.Exception):
                wait_for(lambda: robot.state()["state"] == "disabled", timeout=5.0,
                         what="disabled after reset")
        click(page, "Enable")
        with contextlib.suppress(pytest.fail.Exception):
            wait_for(lambda: robot.state()["state"] == "standby", timeout=10.0,
                     what="standby")
