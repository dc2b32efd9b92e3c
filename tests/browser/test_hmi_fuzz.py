"""A Hypothesis sweep of bad input over the HMI's own inputs, against a real cell.

The HMI (:func:`server.hmi.app.start_hmi`) runs in the test process as the client of a real
``agebot serve --headless`` (controller, seven drive processes, store). No browser: a
hand-made websocket client (:class:`forged_client.ForgedClient`) connects as one, so the HMI
builds its real GUI for it, and the sweep sends what a browser or a forged client can send:

- values of dropdowns, button groups and sliders outside their options or range
  (``GuiUpdateMessage``);
- clicks and hold-to-run messages of buttons while an input holds a value that a click may find
  there before the input's guard has put it back (set on the handle's state directly);
- texts: point names, new names, user and password;
- uploads (``FileTransferStartUpload``/``FileTransferPart``): random bytes, oversized files and
  mutations of a valid recipe.

The session is an engineer holding control, with the robot enabled in standby, so every action
gets past the role and lease checks. After each example: no exception escaped a callback, a
thread or an HMI log, the HMI still serves its page, the robot has not moved (state standby,
joints unchanged), the stored points and recipes are unchanged unless the input was valid, and
a notification shown to this browser names the field. ``AGEBOT_FUZZ_EXAMPLES`` sets the
examples per test (default 6: about 30 s with the cell's start).
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
import urllib.request
import uuid
from collections.abc import Callable, Iterator
from typing import Any

import pytest
from cellproc import Cell, add_user, running_cell
from conftest import HERE, running_hmi
from forged_client import ForgedClient
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from agebot_core.params import AXIS_NAMES
from server.hmi.app import ClientUi, HmiApp
from server.hmi.drives import FAULTS
from server.hmi.jog import FRAMES, HOLD_HZ, STEP_SIZES
from server.hmi.recipes import MAX_UPLOAD_BYTES

EXAMPLES = int(os.environ.get("AGEBOT_FUZZ_EXAMPLES", "6"))
"""Examples per test; raise it for a deeper local sweep."""
ENGINEER = ("eng", "eng-fuzz-secret-42")
REF_POINT = "fuzz_ref"
POINT_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
"""A valid point name (``server/store/db.py``)."""
STALL_ALARMS = frozenset({"drive_lost", "drive_fault_watchdog", "controller_overload",
                          "lease_expired"})
"""Alarms of a cell that starved on a busy machine (no actual, no setpoint, the lease not
renewed for a while): an error stop of the cell itself, never a motion."""
SHOWN_S = 15.0
"""A notification must be shown within this [s] (calls take milliseconds; a busy machine)."""
RECIPE = (HERE / "recipes" / "hmi-short.yaml").read_text()
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                    phases=(Phase.explicit, Phase.generate),  # a failing example waits 15 s
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


# -- the cell, the HMI and the forged browser --------------------------------------------------
@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    data = tmp_path_factory.mktemp("hmi-fuzz")
    add_user(data, ENGINEER[0], "engineer", ENGINEER[1])  # as an admin does on the host
    yield from running_cell(data)


@pytest.fixture(scope="module")
def hmi(cell: Cell) -> Iterator[HmiApp]:
    yield from running_hmi(cell.endpoint, cell.robot_id)


class Browser:
    """The forged browser, its GUI in the HMI, what it was shown, and what went wrong."""

    def __init__(self, app: HmiApp, cell: Cell) -> None:
        self.app = app
        self.url = f"http://127.0.0.1:{app.port}"
        self.forged = ForgedClient(self.url)
        deadline = time.monotonic() + 20.0
        while not app.clients and time.monotonic() < deadline:
            time.sleep(0.05)
        assert app.clients, "the HMI built no GUI for the forged client"
        self.ui: ClientUi = next(iter(app.clients.values()))
        self.shown: list[tuple[float, str, str]] = []
        self.escaped: list[str] = []
        self._lock = threading.Lock()
        notify = self.ui.ctx.notify

        def record(title: str, body: str, *args: Any, **kwargs: Any) -> None:
            with self._lock:
                self.shown.append((time.monotonic(), title, body))
            notify(title, body, *args, **kwargs)

        self.ui.ctx.notify = record  # type: ignore[method-assign]
        self._wrap_callbacks()
        self.observer = cell.client("hmi-fuzz-observer")

    # -- what escapes ------------------------------------------------------------------------
    def _wrap_callbacks(self) -> None:
        """Record (and stop) any exception that leaves an HMI callback of this GUI."""
        import inspect

        def wrap(cb: Callable[[Any], Any], where: str) -> Callable[[Any], Any]:
            if inspect.iscoroutinefunction(cb):
                async def run_async(event: Any) -> None:
                    try:
                        await cb(event)
                    except Exception as exc:
                        self.escaped.append(f"{where}: {exc!r}")
                return run_async

            def run(event: Any) -> None:
                try:
                    cb(event)
                except Exception as exc:
                    self.escaped.append(f"{where}: {exc!r}")
            return run

        for handle in self.ui.client.gui._gui_input_handle_from_uuid.values():
            impl = handle._impl
            label = getattr(impl, "label", "?")
            impl.update_cb[:] = [wrap(cb, f"{label} update") for cb in impl.update_cb]
            for freq, cbs in getattr(impl, "hold_cbs_from_freq", {}).items():
                impl.hold_cbs_from_freq[freq] = [wrap(cb, f"{label} hold") for cb in cbs]

    # -- sending -----------------------------------------------------------------------------
    def send_value(self, handle: Any, value: Any) -> None:
        """What a browser sends when an input changes."""
        self.forged.send({"type": "GuiUpdateMessage", "uuid": handle._impl.uuid,
                          "updates": {"value": value}})

    def click(self, handle: Any) -> None:
        """A button click."""
        self.send_value(handle, True)

    def hold(self, handle: Any, times: int = 4) -> None:
        """Hold-to-run messages, then the release (a click)."""
        for _ in range(times):
            self.forged.send({"type": "GuiButtonHoldMessage", "uuid": handle._impl.uuid,
                              "frequency": HOLD_HZ})
            time.sleep(0.05)
        self.click(handle)

    def upload(self, handle: Any, name: str, content: bytes) -> None:
        """A file upload of the upload button ``handle``, in parts of 64 KiB."""
        part = 64 * 1024
        parts = [content[i:i + part] for i in range(0, len(content), part)]
        transfer = str(uuid.uuid4())
        src = handle._impl.uuid
        self.forged.send({"type": "FileTransferStartUpload", "source_component_uuid": src,
                          "transfer_uuid": transfer, "filename": name, "mime_type": "text/yaml",
                          "part_count": len(parts), "size_bytes": len(content)})
        for i, chunk in enumerate(parts):
            self.forged.send({"type": "FileTransferPart", "source_component_uuid": src,
                              "transfer_uuid": transfer, "part_index": i, "content": chunk})

    # -- what the operator saw ---------------------------------------------------------------
    def mark(self) -> int:
        with self._lock:
            return len(self.shown)

    def wait_shown(self, mark: int, want: Callable[[str, str], bool],
                   timeout: float = SHOWN_S) -> tuple[str, str]:
        """The first notification after ``mark`` that ``want(title, body)``; fails after
        ``timeout`` naming what was shown instead."""
        deadline = time.monotonic() + timeout
        while True:
            with self._lock:
                new = self.shown[mark:]
            for _, title, body in new:
                if want(title, body):
                    return title, body
            if time.monotonic() > deadline:
                pytest.fail(f"no matching notification within {timeout} s; shown: "
                            f"{[(t, b[:200]) for _, t, b in new]}")
            time.sleep(0.02)

    def refused(self, mark: int, *fields: str) -> str:
        """Wait for a refusal that names one of ``fields``; returns its text."""
        def names(title: str, body: str) -> bool:
            text = f"{title}: {body}"
            return ("Refused" in title or "failed" in title) and any(
                f.lower() in text.lower() for f in fields)
        title, body = self.wait_shown(mark, names)
        return f"{title}: {body}"

    # -- the standstill ----------------------------------------------------------------------
    def stalled(self, state: dict[str, Any]) -> bool:
        """An error stop with only the alarms of a starved cell (:data:`STALL_ALARMS`)."""
        codes = {a["code"] for a in state["alarms"]}
        return state["state"] == "error_stop" and bool(codes) and codes <= STALL_ALARMS

    def standstill(self) -> tuple[list[float], list[dict[str, Any]], list[str]]:
        """Joints, points and recipe names before an example (ready again after a stall)."""
        state = self.observer.state()
        if self.stalled(state) or not self.ui.session.holds_lease():
            _ready(self)
            state = self.observer.state()
        assert state["state"] == "standby", (state["state"], state["alarms"])
        return (list(state["joints"]), self.observer.list_points(),
                sorted(str(r.get("name")) for r in self.observer.list_recipes()))

    def check_after(self, before: tuple[list[float], list[dict[str, Any]], list[str]],
                    points_changed: bool = False, recipes_changed: bool = False) -> None:
        """Nothing escaped, the HMI answers, nothing moved, the store as expected."""
        assert not self.escaped, self.escaped
        with urllib.request.urlopen(self.url, timeout=10.0) as reply:
            assert reply.status == 200
        assert all(t.is_alive() for t in self.app._threads)
        state = self.observer.state()
        assert state["state"] == "standby" or self.stalled(state), (state["state"],
                                                                    state["alarms"])
        assert (state.get("program") or {}).get("kind") in (None, "idle"), state["program"]
        joints, points, recipes = before
        assert max(abs(a - b) for a, b in zip(state["joints"], joints, strict=True)) < 1e-3, \
            (state["joints"], joints)
        if not points_changed:
            assert self.observer.list_points() == points
        if not recipes_changed:
            assert sorted(str(r.get("name")) for r in self.observer.list_recipes()) == recipes

    def close(self) -> None:
        self.forged.close()
        self.observer.close()


@pytest.fixture(scope="module")
def browser(hmi: HmiApp, cell: Cell) -> Iterator[Browser]:
    b = Browser(hmi, cell)
    errors: list[str] = []

    class Errors(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            errors.append(f"{record.name}: {record.getMessage()}")

    handler = Errors(logging.ERROR)
    logging.getLogger("server.hmi").addHandler(handler)
    old_hook = threading.excepthook

    def hook(args: threading.ExceptHookArgs) -> None:
        errors.append(f"thread {args.thread.name if args.thread else '?'}: {args.exc_value!r}")

    threading.excepthook = hook
    try:
        b.ui.session.login(*ENGINEER)
        _ready(b)
        b.ui.session.control.save_point(REF_POINT, frame="ACS")  # type: ignore[union-attr]
        deadline = time.monotonic() + 10.0
        while not b.app.points and time.monotonic() < deadline:
            time.sleep(0.05)  # the HMI's list of points
        yield b
        assert not errors, errors
    finally:
        threading.excepthook = old_hook
        logging.getLogger("server.hmi").removeHandler(handler)
        b.close()


def _ready(b: Browser) -> None:
    """This browser holds control and the robot stands enabled (standby).

    The control lease lapses after 1 s without renewal: on this shared 2-core machine, beside
    the cell's real-time processes, the test process can starve that long. Taking control again
    is then setup, not the behaviour under test.
    """
    session = b.ui.session
    for _ in range(3):
        try:
            if not session.holds_lease():
                session.take_control()
            control = session.control
            assert control is not None
            if control.state()["state"] in ("estop", "error_stop"):
                control.reset()
            if control.state()["state"] == "disabled":
                control.enable()
        except Exception as exc:  # a lapsed lease: try again
            logging.getLogger(__name__).warning("taking control: %s", exc)
            time.sleep(0.5)
            continue
        deadline = time.monotonic() + 10.0
        while not session.holds_lease() and time.monotonic() < deadline:
            time.sleep(0.05)  # the state publication that confirms the lease
        if session.holds_lease() and b.observer.state()["state"] == "standby":
            return
    pytest.fail(f"cannot take control: {b.observer.state()['alarms']}")


@pytest.fixture
def op(browser: Browser) -> Iterator[Browser]:
    """The browser: an engineer holding control, the robot in standby, before each test."""
    _ready(browser)
    assert browser.ui.session.role == "engineer"
    yield browser
    assert not browser.escaped, browser.escaped


# -- values -----------------------------------------------------------------------------------
def not_one_of(options: tuple[str, ...]) -> st.SearchStrategy[Any]:
    """Values a forged client can send for a dropdown: any JSON value (viser makes it a
    string), never one of ``options``."""
    raw = st.one_of(st.text(max_size=80), st.integers(-(2**63), 2**63 - 1), st.floats(),
                    st.none(), st.booleans(),
                    st.lists(st.integers(), max_size=3),
                    st.sampled_from(["", " ", "ACS ", "acs", "null", "1e400", "NaN", "-0",
                                     "PCS\x00", "d1;rm -rf", "<script>", "é" * 30]))
    return raw.filter(lambda v: str(v) not in options)


def out_of(lo: int, hi: int) -> st.SearchStrategy[int]:
    """Integers outside ``lo..hi`` (viser casts a slider's value to int first)."""
    return st.one_of(st.integers(min_value=-(2**63), max_value=lo - 1),
                     st.integers(min_value=hi + 1, max_value=2**63 - 1),
                     st.sampled_from([lo - 1, hi + 1, -(2**63), 2**63 - 1]))


def mutated_recipe() -> st.SearchStrategy[bytes]:
    """The valid short recipe with one random edit: a line dropped, a character changed,
    garbage or a huge number put in, or its indentation broken."""
    lines = RECIPE.splitlines()

    @st.composite
    def edit(draw: st.DrawFn) -> bytes:
        i = draw(st.integers(0, len(lines) - 1))
        out = list(lines)
        kind = draw(st.sampled_from(["drop", "char", "insert", "number", "indent"]))
        if kind == "drop":
            del out[i]
        elif kind == "char" and out[i]:
            j = draw(st.integers(0, len(out[i]) - 1))
            out[i] = out[i][:j] + draw(st.characters()) + out[i][j + 1:]
        elif kind == "insert":
            out.insert(i, draw(st.text(max_size=40)))
        elif kind == "number":
            out[i] = re.sub(r"-?\d+(\.\d+)?", draw(st.sampled_from(
                ["1e400", "-1e9", "nan", "999999", "-0", "''", "[]"])), out[i], count=1)
        else:
            out[i] = "   " + out[i] if not out[i].startswith(" ") else out[i].lstrip()
        return ("\n".join(out) + "\n").encode("utf-8", "surrogatepass")

    return edit()


# -- inputs changed by a forged client -------------------------------------------------------
def _inputs(ui: ClientUi) -> dict[str, tuple[Any, tuple[str, ...] | tuple[int, int]]]:
    """label -> (handle, options or slider range)."""
    j, t, r, d, s = ui.jog, ui.teach, ui.recipes, ui.drives, ui.status
    out: dict[str, tuple[Any, Any]] = {}
    for handle in (j.frame, j.pcs, j.mode, j.step_size, j.gizmo_mode, t.frame, t.pcs,
                   t.selected, r.selected, d.axis, d.fault, ui.plots.window, ui.runs.pick):
        out[f"{type(handle).__name__}:{handle.label}:{id(handle)}"] = (
            handle, tuple(handle.options))
    for handle in (j.speed, t.speed, s.override):
        out[f"slider:{handle.label}:{id(handle)}"] = (handle, (int(handle.min),
                                                              int(handle.max)))
    return out


@SETTINGS
@given(data=st.data())
def test_a_forged_dropdown_or_slider_value_is_refused_and_put_back(op: Browser,
                                                                    data: st.DataObject) -> None:
    inputs = _inputs(op.ui)
    key = data.draw(st.sampled_from(sorted(inputs)), label="input")
    handle, spec = inputs[key]
    if key.startswith("slider:"):
        lo, hi = spec
        value: Any = data.draw(out_of(int(lo), int(hi)), label="value")
    else:
        value = data.draw(not_one_of(tuple(str(o) for o in spec)), label="value")
    before_value = handle.value
    before = op.standstill()
    mark = op.mark()
    op.send_value(handle, value)
    text = op.refused(mark, f"{handle.label} = ")
    assert "is not one of" in text or "is outside" in text, text
    deadline = time.monotonic() + 5.0
    while handle.value != before_value and time.monotonic() < deadline:
        time.sleep(0.02)
    assert handle.value == before_value  # put back: what the operator sees is what is used
    op.check_after(before)


@SETTINGS
@given(data=st.data())
def test_a_button_group_click_with_a_forged_choice_is_refused(op: Browser,
                                                              data: st.DataObject) -> None:
    groups = [op.ui.status.power, op.ui.drives.power, op.ui.recipes.control]
    handle = data.draw(st.sampled_from(groups), label="group")
    value = data.draw(not_one_of(tuple(handle.options)), label="value")
    before = op.standstill()
    mark = op.mark()
    op.send_value(handle, value)
    op.refused(mark, f"{handle.label} = ")
    op.check_after(before)


# -- clicks that find a bad value ---------------------------------------------------------------
def _force(handle: Any, value: Any) -> Any:
    """Put ``value`` in the handle's state as a forged update does before its guard reverts
    it (what a click right behind it finds); returns the old value."""
    old = handle._impl.value
    handle._impl.value = value
    return old


@SETTINGS
@given(data=st.data())
def test_jog_with_a_bad_input_is_refused_and_nothing_moves(op: Browser,
                                                           data: st.DataObject) -> None:
    jog = op.ui.jog
    pcs_names = tuple(jog.pcs.options)
    mode = data.draw(st.sampled_from(["continuous", "incremental", None]), label="mode")
    frame = data.draw(st.one_of(st.sampled_from(FRAMES), st.none()), label="frame")
    pcs = data.draw(st.one_of(st.sampled_from(pcs_names), st.none()), label="pcs")
    step = data.draw(st.one_of(st.sampled_from(STEP_SIZES), st.none()), label="step")
    speed_ok = data.draw(st.booleans(), label="speed ok")
    values = [
        (jog.mode, mode if mode is not None else str(data.draw(not_one_of(
            ("continuous", "incremental"))))),
        (jog.frame, frame if frame is not None else str(data.draw(not_one_of(FRAMES)))),
        (jog.pcs, pcs if pcs is not None else str(data.draw(not_one_of(pcs_names)))),
        (jog.step_size, step if step is not None else str(data.draw(not_one_of(STEP_SIZES)))),
        (jog.speed, 20 if speed_ok else data.draw(out_of(1, 100))),
    ]
    # which input the press uses first that is bad: the refusal must name it
    used = [(jog.mode, mode is not None), (jog.frame, frame is not None)]
    if frame == "PCS":
        used.append((jog.pcs, pcs is not None))
    if mode == "continuous":
        used.append((jog.speed, speed_ok))
    elif mode == "incremental":
        used.append((jog.step_size, step is not None))
    bad = [h for h, ok in used if not ok]
    assume(bad)  # a press with every input it uses valid would move the robot
    index = data.draw(st.integers(0, 6), label="button")
    button = jog.buttons[index][data.draw(st.integers(0, 1), label="sign")]
    before = op.standstill()
    olds = [(h, _force(h, v)) for h, v in values]
    try:
        mark = op.mark()
        if mode == "continuous":
            op.hold(button)
        else:
            op.click(button)
        op.refused(mark, f"{bad[0].label} = ")
        time.sleep(0.3)  # a jog that started anyway would show in the joints by now
        op.check_after(before)
    finally:
        for h, v in olds:
            h._impl.value = v


@SETTINGS
@given(name=st.one_of(st.text(max_size=80), st.from_regex(POINT_NAME, fullmatch=True),
                      st.sampled_from(["", " ", "a" * 65, "P 1", "P/1", "P\n1", "ü", "..",
                                       "-", "P1" * 40])),
       frame=st.one_of(st.sampled_from(("ACS", "MCS", "PCS")), st.text(max_size=10)),
       pcs_ok=st.booleans())
def test_saving_a_point_with_a_bad_name_or_frame_is_refused(op: Browser, name: str, frame: str,
                                                            pcs_ok: bool) -> None:
    teach = op.ui.teach
    assume(name.strip() != REF_POINT)
    frame_ok = frame in ("ACS", "MCS", "PCS")
    pcs = teach.pcs.options[0] if pcs_ok else "no such pcs"
    valid = bool(POINT_NAME.fullmatch(name.strip())) and frame_ok and (frame != "PCS" or pcs_ok)
    before = op.standstill()
    olds = [(h, _force(h, v)) for h, v in ((teach.name, name), (teach.frame, frame),
                                           (teach.pcs, pcs))]
    try:
        mark = op.mark()
        op.click(teach.save)
        if valid:
            op.wait_shown(mark, lambda title, body: title == "save point" and "saved" in body)
            points = op.observer.list_points()
            assert name.strip() in [p["name"] for p in points]
            op.ui.session.control.delete_point(name.strip())  # type: ignore[union-attr]
        elif not frame_ok:
            op.refused(mark, "Frame = ")
        elif frame == "PCS" and not pcs_ok:
            op.refused(mark, "PCS = ")
        else:
            op.refused(mark, "name")
        op.check_after(before)
    finally:
        for h, v in olds:
            h._impl.value = v


@SETTINGS
@given(new=st.one_of(st.text(max_size=80), st.from_regex(POINT_NAME, fullmatch=True)),
       selected_ok=st.booleans(), forged=st.text(max_size=20))
def test_renaming_a_point_with_a_bad_name_is_refused(op: Browser, new: str, selected_ok: bool,
                                                     forged: str) -> None:
    teach = op.ui.teach
    assume(forged not in teach.selected.options and new.strip() != REF_POINT)
    selected = REF_POINT if selected_ok else forged
    valid = selected_ok and bool(POINT_NAME.fullmatch(new.strip()))
    before = op.standstill()
    olds = [(h, _force(h, v)) for h, v in ((teach.selected, selected),
                                           (teach.new_name, new))]
    try:
        mark = op.mark()
        op.click(teach.rename)
        if valid:
            op.wait_shown(mark, lambda title, body: title == "rename point")
            assert new.strip() in [p["name"] for p in op.observer.list_points()]
            op.ui.session.control.rename_point(new.strip(), REF_POINT)  # type: ignore[union-attr]
        elif not selected_ok:
            if new.strip():
                op.refused(mark, "Point = ")
        elif not new.strip():
            op.wait_shown(mark, lambda title, body: title == "Rename" and "new name" in body)
        else:
            op.refused(mark, "name")
        op.check_after(before)
    finally:
        for h, v in olds:
            h._impl.value = v


@SETTINGS
@given(data=st.data())
def test_go_to_delete_run_and_drive_actions_with_a_bad_choice_are_refused(
        op: Browser, data: st.DataObject) -> None:
    t, r, d = op.ui.teach, op.ui.recipes, op.ui.drives
    action = data.draw(st.sampled_from(["go_ptp", "go_lin", "delete", "preview", "run",
                                        "restart", "inject"]), label="action")
    forced: list[tuple[Any, Any]] = []
    if action in ("go_ptp", "go_lin"):
        point_ok = data.draw(st.booleans(), label="point ok")
        forced.append((t.selected, REF_POINT if point_ok else str(data.draw(
            not_one_of((*t.selected.options, "(no points)"))))))
        forced.append((t.speed, data.draw(out_of(1, 100)) if point_ok else 30))
        button, field = (t.go_ptp if action == "go_ptp" else t.go_lin), (
            "Move speed [%] = " if point_ok else "Point = ")
    elif action == "delete":
        forced.append((t.selected, str(data.draw(not_one_of((*t.selected.options,
                                                             "(no points)"))))))
        button, field = t.delete, "Point = "
    elif action in ("preview", "run"):
        forced.append((r.selected, str(data.draw(not_one_of((*r.selected.options,
                                                             "(no recipes)"))))))
        button, field = (r.preview if action == "preview" else r.run), "Recipe = "
    else:
        axis_ok = data.draw(st.booleans(), label="axis ok")
        forced.append((d.axis, "th1" if axis_ok else str(data.draw(not_one_of(AXIS_NAMES)))))
        if action == "inject":
            forced.append((d.fault, str(data.draw(not_one_of(FAULTS))) if axis_ok
                           else FAULTS[0]))
        button = d.restart if action == "restart" else d.inject
        field = "Axis = " if not axis_ok else ("Fault = " if action == "inject" else "th1")
    before = op.standstill()
    olds = [(h, _force(h, v)) for h, v in forced]
    try:
        mark = op.mark()
        op.click(button)
        op.refused(mark, field)  # a running th1 is not restarted: the refusal names it
        op.check_after(before)
    finally:
        for h, v in olds:
            h._impl.value = v


@settings(SETTINGS, max_examples=max(2, EXAMPLES // 2))
@given(content=st.one_of(st.binary(max_size=2000), mutated_recipe(),
                         st.sampled_from([b"", b"\xff\xfe", b"recipe: [", b"a: b\n" * 10,
                                          b"\x00" * 100])))
def test_an_uploaded_file_of_bad_bytes_or_a_broken_recipe_is_refused(op: Browser,
                                                                     content: bytes) -> None:
    before = op.standstill()
    mark = op.mark()
    op.upload(op.ui.recipes.upload, "fuzz.yaml", content)
    title, body = op.wait_shown(mark, lambda title, body: title in (
        "Upload refused", "Recipe refused", "upload recipe failed", "Recipe stored"),
        timeout=120.0)  # the cell checks the whole recipe before it stores it
    stored = title == "Recipe stored" or "stored, but" in body
    if not stored:
        assert "fuzz.yaml" in body or "recipe" in body, (title, body)
    op.check_after(before, recipes_changed=stored)


def test_an_upload_over_the_size_limit_is_refused(op: Browser) -> None:
    before = op.standstill()
    mark = op.mark()
    op.upload(op.ui.recipes.upload, "big.yaml", b"# x\n" * (MAX_UPLOAD_BYTES // 4 + 1))
    _, body = op.wait_shown(mark, lambda title, body: title == "Upload refused")
    assert f"over {MAX_UPLOAD_BYTES}" in body
    op.check_after(before)


@SETTINGS
@given(user=st.text(max_size=200), password=st.text(max_size=200))
def test_a_bad_login_is_refused_and_keeps_the_session(op: Browser, user: str,
                                                      password: str) -> None:
    assume(user.strip() != ENGINEER[0])
    login = op.ui.login
    before = op.standstill()
    olds = [(h, _force(h, v)) for h, v in ((login.user, user), (login.password, password))]
    try:
        mark = op.mark()
        op.click(login.login)
        _, body = op.wait_shown(mark, lambda title, body: title == "Login failed")
        assert "user" in body or "login" in body, body
        if len(password.strip()) >= 6 and password not in user:
            assert password not in body, "the password is shown"
        assert op.ui.session.role == "engineer" and op.ui.session.holds_lease()
        op.check_after(before)
    finally:
        for h, v in olds:
            h._impl.value = v
