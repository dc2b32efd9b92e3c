"""HMI benchmark ``hmi_rate`` (docs/benchmarks.md).

A real cell (``agebot serve --headless``: controller, seven drive processes, API, store) and
the HMI process (``agebot hmi``) run as subprocesses, as ``agebot serve`` runs them, and
Debian's headless chromium opens the HMI through Playwright. While the operator holds ``d1 +``:

- ``value``: robot pose updates per second that the browser's websocket receives (frames that
  move the carriage node), target >= 30;
- ``jog_latency_ms``: from the mouse press on ``d1 +`` to the first state publication that
  shows the belt axis moving (median of several presses), target <= 100.

The stop after a release is timed along its whole way, every time on ``CLOCK_MONOTONIC``
(Python's :func:`time.monotonic` in every process; the page's clock is mapped onto it by the
offset of ``performance.timeOrigin + performance.now()``, taken over the quickest of a few
round trips before each press):

1. *release*: Playwright sends the mouse release to chromium;
2. *pointerup*: a capture-phase ``pointerup`` listener of the page runs (the release waits
   for the page's main thread, busy drawing the moving robot);
3. *HMI*: the HMI's callback receives the release message (``release`` in the HMI's timing
   log, ``AGEBOT_HMI_TIMING_LOG``, :class:`server.hmi.jog.TimingLog`; the page's GUI message
   throttle, the websocket and viser's event loop lie between 2 and 3);
4. *stop effective*: the d1 setpoint sample that begins the deceleration (its commanded speed
   is lower than the one before, that one's was not) is on the drive bus, in the frame a
   subscriber of ``drives/d1/setpoint`` receives when the drive does: the stop has taken
   effect, the jerk-limited ramp has begun. The HMI's jog worker, its ``jog`` stop request
   (``stop_call`` in the log) and the controller's next frame lie between 3 and 4;
5. *played*: the d1 drive reports (its actual's ``sample``) that it has played that sample,
   the controller's look-ahead (``LEAD_SAMPLES``, 24 ms) later;
6. *commanded standstill*: the first state whose commanded d1 no longer moves (after the
   ramp, ~140 ms at the jog speed used);
7. *measured standstill*: the first state with a measured d1 speed under 1e-3 mm/s.

"Stop" is 4: ``stop_latency_ms`` (p50, with ``_p99`` and ``_max``) is 1 -> 4; targets: p50
<= 150 ms, and the HMI's part 3 -> 4 p99 <= 20 ms. The split: ``stop_input_ms`` (1 -> 2),
``stop_browser_ms`` (1 -> 3, the browser's whole part), ``stop_hmi_ms`` (3 -> 4),
``stop_call_ms`` (3 -> the worker sends the request), ``stop_reply_ms`` (3 -> the cell's
answer), ``stop_played_ms`` (1 -> 5); ``stop_standstill_ms`` (1 -> 6) and
``settle_latency_ms`` (1 -> 7) include the ramp. Only presses that the release stopped are
timed: ``stops_not_by_release`` counts those that the HMI's hold timeout stopped first (the
browser fell further behind than that), ``stops_before_release`` those that stopped before
the release (a jog not renewed in time). Further fields: the browser-side jog latency (press
to the first moved carriage pose received by the browser), the state rate and the 1-minute
load average at the start and at the end (the figures of this 2-core machine are only
comparable at a similar load: the browser runs niced, and other work starves it first).
With ``AGEBOT_BENCH_VERBOSE=1`` every press's times go to stderr.
"""

from __future__ import annotations

import itertools
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, NamedTuple

import msgspec
import zstandard

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from cellproc import CLEAR_POSE

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]
USER = ("bench", "bench-password-1")
HOLD_S = 3.0
"""Hold time for the update-rate measurement [s]."""
PRESSES = 20
"""Presses for the latency measurement (enough for a p99 that is not only the maximum)."""
CARRIAGE = "/robot/carriage"
VERBOSE = bool(os.environ.get("AGEBOT_BENCH_VERBOSE"))
"""Print each press's times (ms from the release) to stderr."""
HMI_ENV = {"AGEBOT_HMI_HOLD_TIMEOUT_S": "2.5"}
"""The software-rendered chromium here delays its hold timer by up to ~2 s while it renders;
a longer HMI hold timeout keeps the measured hold from being cut (release still stops at
once), as in the browser tests."""
PAGE_CLOCK_JS = "performance.timeOrigin + performance.now()"
"""The page's clock [ms since the epoch, monotonic while the page lives]."""
POINTERUP_SCRIPT = """
window.__agebotPointerUps = [];
window.addEventListener("pointerup", () => {
  window.__agebotPointerUps.push(performance.timeOrigin + performance.now());
}, {capture: true});
"""
"""Records when the page's main thread runs a release's first ``pointerup`` listener."""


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
    """Times (monotonic) of state publications, of carriage updates in the browser and of the
    d1 drive's setpoints and actuals on the drive bus."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.states: list[_StateRx] = []
        self.frames: list[tuple[float, float]] = []
        """(rx time, carriage z [m])."""
        self.decelerations: list[tuple[float, int]] = []
        """(rx time of its frame, sample index) of each d1 setpoint sample that begins a
        deceleration: its commanded speed is lower than the one before, that one's was not."""
        self.played: list[tuple[float, int]] = []
        """(rx time, last sample played) of the d1 drive's actuals."""
        self._last = (0.0, False)
        """Commanded d1 speed of the last setpoint sample and whether it was slowing down."""

    def on_state(self, state: dict[str, Any]) -> None:
        now = time.monotonic()
        with self.lock:
            self.states.append(_StateRx(now, float(state["joint_velocities"][0]),
                                        float(state["joints_cmd"][0]), float(state["t"])))

    def on_setpoint(self, sample: Any) -> None:
        from server.bus.codecs import decode_setpoint_values

        now = time.monotonic()
        _, first, _, _, values = decode_setpoint_values(sample.payload.to_bytes())
        last, slowing = self._last  # only this subscriber's thread touches it
        for k, speed in enumerate(abs(v) for v in values[1::3]):
            was_slowing, slowing = slowing, speed < last - 1e-9
            if slowing and not was_slowing:
                with self.lock:
                    self.decelerations.append((now, first + k))
            last = speed
        self._last = (last, slowing)

    def on_actual(self, sample: Any) -> None:
        from server.bus.codecs import decode_actual

        now = time.monotonic()
        actual = decode_actual(sample.payload.to_bytes())
        with self.lock:
            self.played.append((now, actual.sample))
            del self.played[:-2000]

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

    def first_deceleration_after(self, t0: float) -> tuple[float, int] | None:
        """(rx time, sample index) of the first deceleration of d1 that begins from ``t0``."""
        with self.lock:
            return next((d for d in self.decelerations if d[0] >= t0), None)

    def first_played(self, sample: int) -> float | None:
        """Rx time of the first d1 actual reporting ``sample`` (or a later one) played."""
        with self.lock:
            return next((t for t, k in self.played if k >= sample), None)

    def first_frame_move_after(self, t0: float) -> float | None:
        with self.lock:
            before = [z for t, z in self.frames if t < t0]
            ref = before[-1] if before else None
            for t, z in self.frames:
                if t >= t0 and ref is not None and abs(z - ref) > 1e-6:
                    return t
        return None


class _DriveBusProbe:
    """A Zenoh client of the cell's router that watches the d1 drive's setpoints and actuals
    (it receives a setpoint frame when the drive does)."""

    def __init__(self, endpoint: str, robot_id: str, rec: _Recorder) -> None:
        from server.bus import keys
        from server.bus.zenoh_session import open_session

        self.session = open_session("client", connect=[endpoint])
        self.subs = [
            self.session.declare_subscriber(keys.drive_setpoint_key(robot_id, "d1"),
                                            rec.on_setpoint),
            self.session.declare_subscriber(keys.drive_actual_key(robot_id, "d1"),
                                            rec.on_actual)]

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


class _HmiTiming:
    """The HMI's timing log (``AGEBOT_HMI_TIMING_LOG``): JSON lines of monotonic times."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def entries(self, event: str) -> list[dict[str, Any]]:
        """The log's ``event`` lines, oldest first."""
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except OSError:
            return []
        out = []
        for line in lines:
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            if entry.get("event") == event:
                out.append(entry)
        return out

    def first(self, event: str, t0: float) -> float | None:
        """Time of the first ``event`` at or after ``t0``."""
        return next((float(e["t"]) for e in self.entries(event) if float(e["t"]) >= t0), None)

    def last(self, event: str, before: float) -> dict[str, Any] | None:
        """The last ``event`` before ``before``."""
        return next((e for e in reversed(self.entries(event)) if float(e["t"]) < before), None)


def _page_clock_offset(page: Any, tries: int = 15) -> float:
    """``page clock [s] - time.monotonic()``, from the quickest of ``tries`` round trips."""
    best = (float("inf"), 0.0)
    for _ in range(tries):
        a = time.monotonic()
        b = float(page.evaluate(PAGE_CLOCK_JS)) / 1e3
        c = time.monotonic()
        best = min(best, (c - a, b - (a + c) / 2.0))
    return best[1]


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


def measure(url: str, robot: Any, endpoint: str, robot_id: str, timing: _HmiTiming
            ) -> dict[str, Any]:
    """Drive the HMI at ``url`` in chromium; ``robot`` is an API client that watches the cell
    at ``endpoint``, ``timing`` the HMI's timing log."""
    from playwright.sync_api import sync_playwright

    from server.hmi.devcell import niced_executable

    rec = _Recorder()
    sub = robot.subscribe_state(rec.on_state)
    probe = _DriveBusProbe(endpoint, robot_id, rec)
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=niced_executable(CHROMIUM),
                                         args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": 1024, "height": 720})
                page.set_default_timeout(60_000)
                page.add_init_script(POINTERUP_SCRIPT)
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
                return _presses(page, robot, rec, timing)
            finally:
                browser.close()
    finally:
        probe.close()
        sub.close()


class _Press(NamedTuple):
    """Monotonic times [s] of one press and its release (None: not seen)."""

    down: float
    moved: float
    up: float
    pointerup: float | None
    hmi: float | None
    call: float | None
    reply: float | None
    effective: float | None
    played: float | None
    standstill: float
    settled: float
    why: str
    """Why the HMI sent the stop that took effect (``released``, ``hold timeout``, ...)."""


def _press(page: Any, robot: Any, rec: _Recorder, timing: _HmiTiming, hold: float
           ) -> _Press | None:
    """One press of ``d1 +/-`` for ``hold`` s, timed along the release's way; None if the cell
    did not move (it was not ready)."""
    if robot.state()["state"] != "standby":
        _enable(page, robot)
    d1 = robot.state()["joints"][0]
    label = "d1 +" if d1 < 3000.0 else "d1 -"
    page.get_by_role("button", name=label, exact=True).hover()
    page.wait_for_timeout(300)
    offset = _page_clock_offset(page)
    t0 = time.monotonic()
    page.mouse.down()
    try:
        moved = _wait(lambda: rec.first_state_after(t0, moving=True), 10.0, "motion", page)
    except TimeoutError:
        page.mouse.up()
        return None
    page.wait_for_timeout(max(0.0, hold - (time.monotonic() - t0)) * 1e3)
    page.evaluate("window.__agebotPointerUps.length = 0")
    t_up = time.monotonic()
    page.mouse.up()
    standstill = _wait(lambda: rec.first_command_stop_after(t_up), 10.0, "stop", page)
    settled = _wait(lambda: rec.first_state_after(t_up, moving=False), 10.0, "standstill",
                    page)
    # a stop that took effect before the release (the jog not renewed in time on a starved
    # machine) leaves no deceleration between the release and the standstill
    decel = rec.first_deceleration_after(t_up)
    effective, first_sample = decel if decel is not None and decel[0] <= standstill else (
        None, None)
    ups = page.evaluate("window.__agebotPointerUps")
    pointerup = float(ups[0]) / 1e3 - offset if ups else None
    # the stop request that took effect, and why the HMI sent it: the release, or the hold
    # timeout when the browser fell further behind than that
    cause = timing.last("stop_call", effective if effective is not None else standstill)
    why = str(cause.get("why")) if cause is not None and float(cause["t"]) >= t0 else "none"
    hmi = call = reply = None
    if why == "released" and cause is not None:
        call = float(cause["t"])
        release = timing.last("release", call + 1e-9)
        hmi = float(release["t"]) if release is not None and release["t"] >= t_up else None
        reply = timing.first("stop_reply", call)
    played = rec.first_played(first_sample) if first_sample is not None else None
    return _Press(t0, moved, t_up, pointerup, hmi, call, reply, effective, played, standstill,
                  settled, why)


def _ms(values: list[float], q: float) -> float:
    """The ``q`` quantile (0..1, linear between the order statistics) in ms of ``values`` [s],
    NaN when there are none."""
    if not values:
        return float("nan")
    ordered = sorted(values)
    x = q * (len(ordered) - 1)
    k = int(x)
    hi = ordered[min(k + 1, len(ordered) - 1)]
    return 1e3 * (ordered[k] + (x - k) * (hi - ordered[k]))


def _presses(page: Any, robot: Any, rec: _Recorder, timing: _HmiTiming) -> dict[str, Any]:
    presses: list[_Press] = []
    browser_latencies: list[float] = []
    rate = state_rate = float("nan")
    retries = 0
    k = 0
    while k <= PRESSES:
        press = _press(page, robot, rec, timing, HOLD_S if k == 0 else 0.5)
        if press is None:
            # the cell dropped out of standby (e.g. a drive missed its setpoints on this busy
            # machine): re-enable and press again; the row reports how often
            retries += 1
            if retries > 5:
                raise TimeoutError("hmi bench: the cell does not jog (5 attempts)")
            continue
        if k == 0:
            # update rate over the steady part of the hold (after the start-up ramp)
            lo, hi = press.down + 0.8, press.up
            with rec.lock:
                n = sum(1 for t, _ in rec.frames if lo <= t < hi)
                ns = sum(1 for st in rec.states if lo <= st.t < hi)
            rate = n / (hi - lo)
            state_rate = ns / (hi - lo)
        else:
            presses.append(press)
            if VERBOSE:
                times = {f: v if not isinstance(v, float) else round((v - press.up) * 1e3, 1)
                         for f, v in press._asdict().items()}
                print("hmi bench press", k, times, file=sys.stderr, flush=True)
            seen = rec.first_frame_move_after(press.down)
            if seen is not None:
                browser_latencies.append(seen - press.down)
        k += 1
        page.wait_for_timeout(300)

    def spans(start: str, end: str) -> list[float]:
        """``end - start`` of each press with both; of a release, only those that it stopped
        (not the hold timeout, when the browser fell behind by more)."""
        out = []
        for p in presses:
            if start == "up" and p.why != "released":
                continue
            a, b = getattr(p, start), getattr(p, end)
            if a is not None and b is not None:
                out.append(b - a)
        return out

    row: dict[str, Any] = {
        "rate": rate, "state_rate": state_rate,
        "latency_ms": _ms(spans("down", "moved"), 0.5),
        "latency_max_ms": _ms(spans("down", "moved"), 1.0),
        "browser_latency_ms": _ms(browser_latencies, 0.5), "retries": retries,
        "timed": len(spans("up", "hmi")),
        "early": sum(1 for p in presses if p.effective is None),
        "not_released": sum(1 for p in presses if p.effective is not None
                            and p.why != "released"),
    }
    for name, start, end in (("stop", "up", "effective"), ("input", "up", "pointerup"),
                             ("browser", "up", "hmi"), ("hmi", "hmi", "effective"),
                             ("call", "hmi", "call"), ("reply", "hmi", "reply"),
                             ("played", "up", "played"), ("standstill", "up", "standstill"),
                             ("settle", "up", "settled")):
        values = spans(start, end)
        row[f"{name}_ms"] = _ms(values, 0.5)
        row[f"{name}_p99_ms"] = _ms(values, 0.99)
        row[f"{name}_max_ms"] = _ms(values, 1.0)
    return row


def _lift_clear_of_the_walls(robot: Any) -> None:
    """Move to :data:`CLEAR_POSE` (d1 then jogs along the whole belt), switch to T1 (where the
    HMI's jogs run) and give control back."""
    robot.login(*USER)
    robot.acquire()
    try:
        if robot.state()["state"] in ("estop", "error_stop"):
            robot.reset()
        if robot.state()["state"] == "disabled":
            robot.enable()
        robot.move_ptp(CLEAR_POSE, speed=0.5)
        robot.set_mode("t1")
    finally:
        robot.release()


def run() -> list[dict[str, Any]]:
    """The ``hmi_rate`` benchmark row."""
    from server.hmi.devcell import DevCell, DevHmi
    from server.store import Store

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="agebot-bench-hmi-") as tmp:
        data = Path(tmp)
        with Store(data) as store:
            store.add_user(USER[0], USER[1], "engineer", who="bench")
        timing = _HmiTiming(data / "hmi-timing.jsonl")
        env = {**HMI_ENV, "AGEBOT_HMI_TIMING_LOG": str(timing.path)}
        with DevCell(data, data / "serve.log") as cell, \
                DevHmi(cell, data / "hmi.log", env=env) as hmi, \
                cell.client("bench-observer") as robot:
            _lift_clear_of_the_walls(robot)
            m = measure(hmi.url, robot, cell.endpoint, cell.robot_id, timing)

    def r(key: str) -> float:
        return round(m[key], 1)

    return [{
        "name": "hmi_rate", "value": r("rate"), "unit": "updates/s",
        "jog_latency_ms": r("latency_ms"), "jog_latency_max_ms": r("latency_max_ms"),
        "jog_latency_browser_ms": r("browser_latency_ms"),
        "stop_latency_ms": r("stop_ms"), "stop_latency_p99_ms": r("stop_p99_ms"),
        "stop_latency_max_ms": r("stop_max_ms"),
        "stop_input_ms": r("input_ms"), "stop_input_p99_ms": r("input_p99_ms"),
        "stop_browser_ms": r("browser_ms"), "stop_browser_p99_ms": r("browser_p99_ms"),
        "stop_hmi_ms": r("hmi_ms"), "stop_hmi_p99_ms": r("hmi_p99_ms"),
        "stop_call_ms": r("call_ms"), "stop_call_p99_ms": r("call_p99_ms"),
        "stop_reply_ms": r("reply_ms"), "stop_reply_p99_ms": r("reply_p99_ms"),
        "stop_played_ms": r("played_ms"),
        "stop_standstill_ms": r("standstill_ms"),
        "settle_latency_ms": r("settle_ms"),
        "state_rate_hz": r("state_rate"), "presses": PRESSES, "stops_timed": m["timed"],
        "stops_before_release": m["early"], "stops_not_by_release": m["not_released"],
        "cell_not_ready_retries": m["retries"], "load_1min": round(load, 2),
        "load_1min_end": round(os.getloadavg()[0], 2),
        "target": ">= 30 updates/s, jog latency <= 100 ms, stop latency p50 <= 150 ms, "
                  "stop_hmi p99 <= 20 ms",
    }]
