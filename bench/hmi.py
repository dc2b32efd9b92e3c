"""HMI benchmark ``hmi_rate`` (DESIGN.md section 7).

A real cell (``agebot serve --headless``: controller, seven drive processes, API, store) and
the HMI process (``agebot hmi``) run as subprocesses, as ``agebot serve`` runs them, and
Debian's headless chromium opens the HMI through Playwright. While the operator holds ``d1 +``:

- ``value``: robot pose updates per second that the browser's websocket receives (frames that
  move the carriage node), target >= 30;
- ``jog_latency_ms``: from the mouse press on ``d1 +`` to the first state publication that
  shows the belt axis moving (median of several presses), target <= 100.

Extra fields: the browser-side latency (press to the first moved carriage pose received by the
browser), the stop latency (release to the first state whose commanded d1 no longer moves: the
release's way through browser, HMI and API plus the jerk-limited stop ramp), the settle latency
(release to a measured speed under 1e-3 mm/s, the browser tests' standstill), and the state rate.
"""

from __future__ import annotations

import itertools
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import zstandard

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]
USER = ("bench", "bench-password-1")
HOLD_S = 3.0
"""Hold time for the update-rate measurement [s]."""
PRESSES = 7
"""Presses for the latency measurement."""
CARRIAGE = "/robot/carriage"
HMI_ENV = {"AGEBOT_HMI_HOLD_TIMEOUT_S": "2.5"}
"""The software-rendered chromium here delays its 50 ms hold timer by up to ~2 s while it
renders; a longer HMI hold timeout keeps the measured hold from being cut (release still
stops at once)."""


def _carriage_z(frame: bytes) -> float | None:
    """z of the carriage pose in a server -> browser frame, or None if it does not move it."""
    raw = int.from_bytes(frame[0:8], "little")
    size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + size], max_output_size=raw)
    z = None
    for m in msgspec.msgpack.decode(inner)["messages"]:
        if m.get("type") == "SetPositionMessage" and m.get("name") == CARRIAGE:
            z = float(m["position"][2])
    return z


class _StateRx(NamedTuple):
    """One state publication as the bench received it."""

    t: float
    """Receive time (monotonic) [s]."""
    velocity: float
    """Measured d1 speed [mm/s]."""
    command: float
    """Commanded d1 [mm]."""
    t_ctl: float
    """Controller time [s]."""


class _Recorder:
    """Times (monotonic) of state publications and of carriage updates in the browser."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: list[_StateRx] = []
        self.frames: list[tuple[float, float]] = []
        """(rx time, carriage z [m])."""

    def on_state(self, state: dict[str, Any]) -> None:
        now = time.monotonic()
        with self.lock:
            self.states.append(_StateRx(now, float(state["joint_velocities"][0]),
                                        float(state["joints_cmd"][0]), float(state["t"])))

    def on_frame(self, payload: bytes | str) -> None:
        now = time.monotonic()
        if not isinstance(payload, bytes | bytearray):
            return
        try:
            z = _carriage_z(bytes(payload))
        except Exception:
            return
        if z is not None:
            with self.lock:
                self.frames.append((now, z))

    def first_state_after(self, t0: float, moving: bool) -> float | None:
        """First state from ``t0`` on whose measured d1 speed is over (``moving``) or under
        1e-3 mm/s."""
        with self.lock:
            for st in self.states:
                if st.t >= t0 and (abs(st.velocity) > 1e-3) == moving:
                    return st.t
        return None

    def first_command_stop_after(self, t0: float) -> float | None:
        """First state from ``t0`` on whose commanded d1 equals the one of an earlier cycle
        (the state is also published on events: equal controller times are skipped)."""
        with self.lock:
            for before, st in itertools.pairwise(self.states):
                if st.t >= t0 and st.t_ctl > before.t_ctl and st.command == before.command:
                    return st.t
        return None

    def first_frame_move_after(self, t0: float) -> float | None:
        with self.lock:
            before = [z for t, z in self.frames if t < t0]
            ref = before[-1] if before else None
            for t, z in self.frames:
                if t >= t0 and ref is not None and abs(z - ref) > 1e-6:
                    return t
        return None


def _wait(predicate: Any, timeout: float, what: str, page: Any = None) -> Any:
    """Poll ``predicate``; with ``page``, let Playwright deliver its events meanwhile (its sync
    API dispatches websocket frames only while it runs)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if page is not None:
            page.wait_for_timeout(5)
        else:
            time.sleep(0.01)
    raise TimeoutError(f"hmi bench: timed out waiting for {what}")


def _field(page: Any, label: str) -> Any:
    return page.locator(f"div:has(> div > p > label:text-is('{label}')) input").filter(
        visible=True).first


def _open_tab(page: Any, name: str) -> None:
    """Select a control panel tab (clicks again if a busy page missed the click)."""
    tab = page.get_by_role("tab", name=name, exact=True).first
    for attempt in range(6):
        tab.click(no_wait_after=True)
        try:
            page.wait_for_function("el => el.getAttribute('aria-selected') === 'true'",
                                   arg=tab.element_handle(), timeout=5_000)
            return
        except Exception:
            if attempt == 5:
                raise


def _enable(page: Any, robot: Any) -> None:
    """Acknowledge start-up alarms (Reset) and enable through the HMI, until standby."""
    deadline = time.monotonic() + 60.0
    while robot.state()["state"] != "standby":
        if time.monotonic() > deadline:
            raise TimeoutError(f"hmi bench: the cell does not reach standby: "
                               f"{robot.state()['alarms'][-3:]}")
        state = robot.state()
        if state["state"] != "disabled" or state["alarms"]:
            page.get_by_role("button", name="Reset", exact=True).click(no_wait_after=True)
            _wait(lambda: robot.state()["state"] == "disabled", 10.0, "disabled", page)
        page.get_by_role("button", name="Enable", exact=True).click(no_wait_after=True)
        try:
            _wait(lambda: robot.state()["state"] == "standby", 10.0, "standby", page)
        except TimeoutError:
            continue


def measure(url: str, robot: Any) -> dict[str, Any]:
    """Drive the HMI at ``url`` in chromium; ``robot`` is an API client that watches the cell."""
    from playwright.sync_api import sync_playwright

    from server.hmi.devcell import niced_executable

    rec = _Recorder()
    sub = robot.subscribe_state(rec.on_state)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=niced_executable(CHROMIUM),
                                         args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1024, "height": 720})
                page.set_default_timeout(60_000)
                page.on("websocket", lambda ws: ws.on("framereceived", rec.on_frame))
                page.goto(url)
                page.wait_for_selector('.ag-status[data-connected="true"]', timeout=90_000)
                _open_tab(page, "Login")
                _field(page, "User").fill(USER[0])
                _field(page, "Password").fill(USER[1])
                page.get_by_role("button", name="Log in", exact=True).click(no_wait_after=True)
                page.wait_for_selector(".ag-login[data-role=engineer]")
                page.get_by_role("button", name="Take control", exact=True).click(
                    no_wait_after=True)
                page.wait_for_selector('.ag-status[data-holder]:not([data-holder=""])')
                _enable(page, robot)
                _open_tab(page, "Jog")
                return _presses(page, robot, rec)
            finally:
                browser.close()
    finally:
        sub.close()


def _press(page: Any, robot: Any, rec: _Recorder, hold: float
           ) -> tuple[float, float, float, float, float] | None:
    """One press of ``d1 +/-`` for ``hold`` s: monotonic times of the press, the first motion,
    the release, the commanded stop and the measured standstill; None if the cell did not move
    (it was not ready)."""
    if robot.state()["state"] != "standby":
        _enable(page, robot)
    d1 = robot.state()["joints"][0]
    label = "d1 +" if d1 < 3000.0 else "d1 -"
    page.get_by_role("button", name=label, exact=True).hover()
    page.wait_for_timeout(300)
    t0 = time.monotonic()
    page.mouse.down()
    try:
        moved = _wait(lambda: rec.first_state_after(t0, moving=True), 10.0, "motion", page)
    except TimeoutError:
        page.mouse.up()
        return None
    page.wait_for_timeout(max(0.0, hold - (time.monotonic() - t0)) * 1e3)
    t_up = time.monotonic()
    page.mouse.up()
    stopped = _wait(lambda: rec.first_command_stop_after(t_up), 10.0, "stop", page)
    settled = _wait(lambda: rec.first_state_after(t_up, moving=False), 10.0, "standstill",
                    page)
    return t0, moved, t_up, stopped, settled


def _presses(page: Any, robot: Any, rec: _Recorder) -> dict[str, Any]:
    latencies: list[float] = []
    browser_latencies: list[float] = []
    stops: list[float] = []
    settles: list[float] = []
    rate = state_rate = float("nan")
    retries = 0
    k = 0
    while k <= PRESSES:
        timing = _press(page, robot, rec, HOLD_S if k == 0 else 0.5)
        if timing is None:
            # the cell dropped out of standby (e.g. a drive missed its setpoints on this busy
            # machine): re-enable and press again; the row reports how often
            retries += 1
            if retries > 5:
                raise TimeoutError("hmi bench: the cell does not jog (5 attempts)")
            continue
        t0, moved, t_up, stopped, settled = timing
        if k == 0:
            # update rate over the steady part of the hold (after the start-up ramp)
            lo, hi = t0 + 0.8, t_up
            with rec.lock:
                n = sum(1 for t, _ in rec.frames if lo <= t < hi)
                ns = sum(1 for st in rec.states if lo <= st.t < hi)
            rate = n / (hi - lo)
            state_rate = ns / (hi - lo)
        else:
            latencies.append((moved - t0) * 1e3)
            stops.append((stopped - t_up) * 1e3)
            settles.append((settled - t_up) * 1e3)
            seen = rec.first_frame_move_after(t0)
            if seen is not None:
                browser_latencies.append((seen - t0) * 1e3)
        k += 1
        page.wait_for_timeout(300)
    return {
        "rate": rate, "state_rate": state_rate, "latency_ms": statistics.median(latencies),
        "latency_max_ms": max(latencies),
        "browser_latency_ms": statistics.median(browser_latencies) if browser_latencies
        else float("nan"),
        "stop_ms": statistics.median(stops), "stop_max_ms": max(stops),
        "settle_ms": statistics.median(settles), "retries": retries,
    }


def run() -> list[dict[str, Any]]:
    """The ``hmi_rate`` benchmark row."""
    from server.hmi.devcell import DevCell, DevHmi
    from server.store import Store

    with tempfile.TemporaryDirectory(prefix="agebot-bench-hmi-") as tmp:
        data = Path(tmp)
        with Store(data) as store:
            store.add_user(USER[0], USER[1], "engineer", who="bench")
        with DevCell(data, data / "serve.log") as cell, \
                DevHmi(cell, data / "hmi.log", env=HMI_ENV) as hmi, \
                cell.client("bench-observer") as robot:
            m = measure(hmi.url, robot)
    return [{
        "name": "hmi_rate", "value": round(m["rate"], 1), "unit": "updates/s",
        "jog_latency_ms": round(m["latency_ms"], 1),
        "jog_latency_max_ms": round(m["latency_max_ms"], 1),
        "jog_latency_browser_ms": round(m["browser_latency_ms"], 1),
        "stop_latency_ms": round(m["stop_ms"], 1),
        "stop_latency_max_ms": round(m["stop_max_ms"], 1),
        "settle_latency_ms": round(m["settle_ms"], 1),
        "state_rate_hz": round(m["state_rate"], 1), "presses": PRESSES,
        "cell_not_ready_retries": m["retries"],
        "target": ">= 30 updates/s, jog latency <= 100 ms",
    }]
