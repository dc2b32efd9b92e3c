"""A Hypothesis sweep of bad input over every verb of the Zenoh API against a real cell.

The test process is a real Zenoh client of ``agebot serve --headless`` (seven drive
processes). The fuzzing client holds the control lease, and the robot is enabled and stands
in standby, so that motion verbs get past the lease check and reach their validation.

Payloads per verb: random JSON values, objects with the verb's real field names holding
wrong types, NaN-like strings, huge or negative numbers, unknown axes or missing fields,
non-JSON bytes and oversized payloads. For each one: a reply arrives in time, it is a
refusal naming what is wrong (``error.json``) or a documented success (its reply schema),
nothing moves (state, commanded joints, no ``motion_started`` event), the cell's processes
live, and the point taught before the sweep is unchanged.

Verbs that move or change power with valid input (``enable``, ``jog``, ``move``,
``drives/inject_fault``, ...) only get payloads that the cell's own rules refuse: the oracle
below runs the same pure checks and the same planner (``compile_program``) in the test
process and skips an example that they would accept. A motion or a power change from an
example they refuse is then a bug of the cell.
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
from collections.abc import Callable
from typing import Any

import jsonschema
import numpy as np
import pytest
import yaml
from cellproc import ROOT, Cell
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from agebot_core.errors import AgebotError
from agebot_core.frames import Frame
from agebot_core.params import AXIS_NAMES, X_NAMES
from agebot_core.planning import compile_program
from agebot_core.recipe import RecipeError
from agebot_core.units import joints_from_display
from server.api import moves
from server.api.schemas import SCHEMA_DIR
from server.api.validate import (
    FRAMES,
    MAX_PAYLOAD_BYTES,
    ApiError,
    axis_index,
    flag,
    frame_and_names,
    number,
    parse_payload,
    text,
)
from server.bus import keys
from server.bus.config import load_cell_config, load_robot_config
from server.client import AgebotApiError
from server.controller.line import Line
from server.recipes.loader import load_recipe_located

HOLDER = "fuzzer"
REF_POINT = "fuzz_reference"
REF_VALUES = [150.0, 5.0, 85.0, -10.0, 60.0, 61.0, 62.0]
REPLY_BOUND_S = 15.0
"""A reply must come within this [s] (a busy 2-core machine; replies take milliseconds)."""
EXAMPLES_PER_VERB = int(os.environ.get("AGEBOT_FUZZ_EXAMPLES", "6"))
"""Examples per verb (about 250 in all, some 15 s); raise it for a deeper local sweep."""
FAULTS = ("overcurrent", "encoder_freeze", "following_error")
MOVE_TYPES = moves.MOVE_TYPES
LEASE = "__LEASE__"
"""A marker replaced by the fuzzer's current lease token in the bytes sent."""
TOKEN = "__TOKEN__"
"""A marker replaced by the fuzzer's login token (the engineer role) in the bytes sent."""
HUGE = "__HUGE__"
"""A marker replaced by the JSON number ``1e400`` (Python parses it as inf) in the bytes."""

LEASE_VERBS = frozenset({
    "enable", "disable", "reset", "override", "mode", "jog", "move", "drives/restart",
    "drives/inject_fault", "trace/record", "recipes/run", "recipes/pause", "recipes/resume",
    "recipes/abort", "recipes/step", "io/force", "io/release"})
"""Verbs that need the lease (docs/api.md): the fuzzer's token is put into most objects."""

FIELDS: dict[str, tuple[str, ...]] = {
    "state": (), "alarms": (), "alarms/history": ("limit", "since"),
    "audit/list": ("limit", "since"), "estop": ("client",), "stop": ("client",),
    "control/acquire": ("holder", "client", "lease"), "control/release": ("lease",),
    "control/renew": ("lease",), "control/status": (),
    "enable": (), "disable": (), "reset": (),
    "override": ("value",), "mode": ("mode",),
    "jog": ("frame", "pcs", "axis", "velocity", "step", "wait", "stop"),
    "move": ("type", "frame", "pcs", "target", "via", "control_points", "degree", "weights",
             "knots", "speed", "blend", "wait", "timeout", "relative"),
    "motion/wait": ("motion_id", "timeout"),
    "points/list": (), "points/get": ("name",),
    "points/save": ("name", "frame", "pcs", "values", "client"),
    "points/delete": ("name", "client"), "points/rename": ("name", "new_name", "client"),
    "frames/list": (),
    "kinematics/forward": ("joints",), "kinematics/inverse": ("X", "elbow"),
    "login": ("user", "password"), "logout": ("token",), "auth/whoami": (),
    "auth/verbs": (), "users/list": (), "users/add": ("name", "role", "password"),
    "users/update": ("name", "role", "password"), "users/remove": ("name",),
    "drives/restart": ("axis", "position"),
    "drives/inject_fault": ("axis", "fault", "value"),
    "trace/record": ("on",), "trace/last": (),
    "recipes/list": (), "recipes/upload": ("text", "source", "client"),
    "recipes/check": ("text", "source"), "recipes/runs": ("limit",),
    "recipes/trace": ("run", "points"),
    "recipes/preview": ("name",), "recipes/get": ("name",),
    "recipes/run": ("name", "step_mode", "wait", "timeout"),
    "recipes/pause": (), "recipes/resume": (), "recipes/abort": (), "recipes/step": (),
    "io/list": (), "io/force": ("signal", "state"), "io/release": ("signal",),
}
"""verb -> the payload fields its handler reads (``server/api/service.py``, ``recipes.py``)."""
VERBS = sorted(FIELDS)

SUCCESS_OK = frozenset({
    "state", "alarms", "alarms/history", "audit/list", "stop", "control/acquire",
    "control/renew", "control/status",
    "override", "jog", "points/list", "points/get", "points/save", "points/delete",
    "points/rename", "frames/list", "kinematics/forward", "kinematics/inverse", "trace/last",
    "recipes/list", "recipes/runs", "recipes/trace", "recipes/preview", "recipes/get",
    "recipes/resume",
    "recipes/abort", "logout", "auth/whoami", "auth/verbs", "io/list"})
"""Verbs whose success with a fuzzed payload is documented and harmless at a standstill
(``jog`` only as ``{"stop": true}``, the oracle skips every other accepted jog)."""
ERROR_EXTRAS = {"recipes/upload": {"check"}, "recipes/check": {"check"},
                "recipes/run": {"run"}}
"""Documented fields beside ``ok`` and ``error`` in a refusal (the check, the run)."""
MESSAGE_PREFIXES = ("payload ", "unknown verb", "recipe refused:", "login refused",
                    "recipes/run refused: the cell is in T1",
                    "control/", "jog refused", "move refused", "pause refused",
                    "abort refused", "resume refused", "recipes/step:", "trace/last:",
                    "drive ", "axis ", "motion ", "target elbow", "enable refused", "point ",
                    "control is held by")
NAMED = re.compile(r"^(?P<name>[A-Za-z_][\w/]*)(\[\d+\])*( \([\w ]+\))? "
                   r"(=|is |has |must |needs |refused|differs)")

STALL_ALARMS = frozenset({"drive_lost", "drive_fault_watchdog", "controller_overload",
                          "lease_expired"})
PARAMS, _ = load_robot_config(None)
CELL = load_cell_config(None)
PCS_NAMES = tuple(sorted(CELL.frames))
SIGNALS = Line([n for n, pl in CELL.places.items() if pl.kind == "chamber"]).names


# -- the cell ---------------------------------------------------------------------------------
class Fuzzer:
    """The fuzzing client, its lease, the standstill it must keep, and the events it saw."""

    def __init__(self, cell: Cell) -> None:
        self.cell = cell
        self.robot = cell.operator(HOLDER, role="engineer")
        assert self.robot.state()["state"] == "standby"
        self.robot.set_mode("t1")  # so that jogs get past the mode to their validation
        self.saved = self.robot.save_point(REF_POINT, frame="ACS", values=REF_VALUES)["point"]
        state = self.robot.state()
        self.standstill = list(state["joints_cmd"])
        self.standstill_si = joints_from_display(self.standstill)
        self.controller_pid = cell.controller_pid()
        self.motions: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._events = self.robot.subscribe_events(self._on_event)

    def _on_event(self, event: dict[str, Any]) -> None:
        if event.get("kind") in ("motion_started", "recipe_started"):
            with self._lock:
                self.motions.append(event)

    def hold_lease(self) -> bytes:
        """The lease as JSON, taken again if it expired (a 1 s stall of a busy machine)."""
        try:
            self.robot.call("control/renew")
        except AgebotApiError:
            self.robot.acquire(HOLDER)
        return json.dumps(self.robot._lease).encode()

    def query(self, verb: str, payload: bytes) -> tuple[dict[str, Any], float]:
        """Send ``payload`` (the lease marker replaced); the reply and how long it took [s]."""
        payload = payload.replace(f'"{LEASE}"'.encode(), self.hold_lease())
        payload = payload.replace(f'"{TOKEN}"'.encode(), json.dumps(self.robot._token).encode())
        t0 = time.monotonic()
        replies = self.robot.session.get(keys.api_key(self.robot.robot_id, verb),
                                         payload=payload, timeout=REPLY_BOUND_S)
        for reply in replies:
            assert reply.ok is not None, f"{verb}: error reply {reply.err}"
            return json.loads(reply.ok.payload.to_bytes()), time.monotonic() - t0
        raise AssertionError(f"{verb}: no reply within {REPLY_BOUND_S} s to {payload[:300]!r}")

    def stalled(self) -> bool:
        """True if the cell is in an error stop only for lost actuals or setpoints: a stall of
        the controller, which a busy machine causes too."""
        state = self.robot.state()
        codes = {a["code"] for a in state["alarms"]}
        return state["state"] == "error_stop" and bool(codes) and codes <= STALL_ALARMS

    def recover(self) -> None:
        """Back to standby after a failed example, so that one bug fails one verb only."""
        self.hold_lease()
        if self.robot.state()["state"] != "standby":
            self.robot.call("jog", stop=True)
            if self.robot.state()["state"] in ("estop", "error_stop", "disabled"):
                self.robot.reset()
                self.robot.enable()
            self.standstill = list(self.robot.state()["joints_cmd"])  # enable re-homes it
        with self._lock:
            self.motions.clear()

    def close(self) -> None:
        self._events.close()
        self.robot.close()


@pytest.fixture(scope="module")
def fuzzer(tmp_path_factory: pytest.TempPathFactory):
    cell = Cell(tmp_path_factory.mktemp("fuzz"))
    try:
        cell.wait_ready(90.0).close()
        f = Fuzzer(cell)
        try:
            yield f
        finally:
            f.close()
    finally:
        cell.stop()


# -- strategies -------------------------------------------------------------------------------
NAN_LIKE = ("NaN", "nan", "inf", "-inf", "Infinity", "-Infinity", "1e999", "", " ", "0x10",
            "1,5", "null", "None", "undefined", "12 mm", "\u0000", "\u202e", "🤖" * 20)
huge_numbers = st.sampled_from([1e308, -1e308, 1e20, -1e20, 2 ** 63, -(2 ** 63) - 1, 10 ** 30,
                                -1e-320, 5e-324, HUGE, "-" + HUGE])
numbers = st.one_of(st.integers(-10 ** 6, 10 ** 6), huge_numbers,
                    st.floats(allow_nan=False, allow_infinity=False, width=64))
json_leaf = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=20),
                      st.sampled_from(NAN_LIKE))
json_values = st.recursive(json_leaf, lambda inner: st.one_of(
    st.lists(inner, max_size=6), st.dictionaries(st.text(max_size=8), inner, max_size=5)),
    max_leaves=12)
names = st.one_of(st.from_regex(r"[A-Za-z0-9_.-]{1,64}", fullmatch=True),
                  st.sampled_from(("", "bad name!", "x" * 65, "../etc", "a/b", "ä", " p",
                                   REF_POINT.upper(), "' OR 1=1 --")),
                  st.text(max_size=70))


def vectors(size: int, around: list[float] | None = None) -> st.SearchStrategy[Any]:
    """Lists of about ``size`` numbers (near ``around`` or anywhere), some of another size."""
    anywhere = st.lists(numbers, min_size=size, max_size=size)
    wrong_size = st.lists(numbers, max_size=size + 3)
    if around is None:
        return st.one_of(anywhere, wrong_size)
    near = st.lists(st.floats(-400, 400), min_size=size, max_size=size).map(
        lambda d: [a + b for a, b in zip(around, d, strict=True)])
    return st.one_of(near, anywhere, wrong_size)


STANDSTILL_GUESS = [100.0, 0.0, 90.0, 0.0, 63.6387, 63.6387, 63.6387]
X_GUESS = [-600.0, 800.0, 100.0, 90.0, 0.0, 0.0, 0.0]
RECIPE_WORDS = ("recipe", "description", "tool", "defaults", "points", "steps", "ptp", "lin",
                "circ", "nurbs", "io", "wait", "chamber", "repeat", "to", "speed", "cp_speed",
                "blend", "frame", "pcs", "X", "joints", "name", "times", "max_time", "via",
                "signal", "timeout", "z")
RINSE_DRY = (ROOT / "recipes" / "rinse-dry.yaml").read_text()


def _mutate_recipe(lines: list[str], k: int, how: str, junk: str) -> str:
    k %= len(lines)
    if how == "delete":
        lines = lines[:k] + lines[k + 1:]
    elif how == "junk":
        lines = [*lines[:k], junk, *lines[k + 1:]]
    elif how == "number":
        lines[k] = re.sub(r"-?\d+(\.\d+)?", junk.replace("\\", "\\\\"), lines[k], count=1)
    elif how == "indent":
        lines[k] = "\t" + lines[k]
    else:
        lines = lines[:k]
    return "\n".join(lines)


recipe_texts = st.one_of(
    st.text(max_size=300),
    st.recursive(st.one_of(json_leaf, st.sampled_from(RECIPE_WORDS)),
                 lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(
                     st.sampled_from(RECIPE_WORDS), inner, max_size=4)), max_leaves=15
                 ).map(lambda v: yaml.safe_dump(v, allow_unicode=True)),
    st.builds(_mutate_recipe, st.just(RINSE_DRY.splitlines()), st.integers(0, 200),
              st.sampled_from(("delete", "junk", "number", "indent", "truncate")),
              st.sampled_from(("NaN", ".nan", ".inf", "-1e999", "abc", "[1, 2", "{", "- -",
                               "&a *a", "!!python/object:os.system ls", "99999999999"))),
    st.sampled_from(("", "---", "recipe: x", "recipe: x\nsteps: 5\n", "[", "a: b: c",
                     "recipe: " + "y" * 300 + "\nsteps: []\n")),
)

GOOD: dict[str, st.SearchStrategy[Any]] = {
    "type": st.sampled_from((*MOVE_TYPES, "PTP", "spline")),
    "frame": st.sampled_from((*FRAMES, "acs", "WCS")),
    "pcs": st.sampled_from((*PCS_NAMES, "nowhere")),
    "axis": st.sampled_from(AXIS_NAMES + X_NAMES + ("th9", "D1", "", "l4")),
    "target": st.one_of(vectors(7, STANDSTILL_GUESS), vectors(7, X_GUESS),
                        st.sampled_from((REF_POINT, "not_a_point"))),
    "values": st.one_of(vectors(7, STANDSTILL_GUESS), vectors(7, X_GUESS)),
    "joints": vectors(7, STANDSTILL_GUESS), "X": vectors(7, X_GUESS),
    "via": vectors(3, X_GUESS[:3]),
    "control_points": st.lists(vectors(3, X_GUESS[:3]), max_size=6),
    "weights": vectors(4), "knots": vectors(8),
    "degree": st.one_of(st.integers(-2, 12), numbers),
    "speed": st.one_of(st.floats(-2, 2), st.floats(-2000, 2000), numbers),
    "velocity": st.one_of(st.floats(-3, 3), numbers),
    "step": st.one_of(st.floats(-3000, 3000), numbers),
    "value": st.one_of(st.floats(-200, 200), numbers),
    "blend": st.one_of(st.floats(-10, 1000), numbers),
    "timeout": st.one_of(st.floats(-5, 0.2), numbers),
    "limit": st.one_of(st.integers(-5, 2000), numbers),
    "run": st.one_of(st.integers(-5, 50), numbers), "points": st.one_of(st.integers(-5, 6000),
                                                                         numbers),
    "since": st.one_of(st.floats(-10, 2e9), numbers),
    "elbow": st.one_of(st.sampled_from((1, -1, 0, 2, 1.5)), numbers),
    "position": numbers,
    "wait": st.booleans(), "stop": st.booleans(), "on": st.booleans(), "state": st.booleans(),
    "signal": st.sampled_from(("part_present", "gripper", "spray.washing", "chamber_ready",
                               "laser", "", "GRIPPER")),
    "step_mode": st.booleans(),
    "mode": st.sampled_from(("auto", "t1", "T1", "AUTO", "manual", "t2", "")),
    "fault": st.sampled_from((*FAULTS, "melt", "OVERCURRENT")),
    "name": names, "new_name": names, "holder": names, "client": names, "user": names,
    "password": st.text(max_size=40), "motion_id": st.text(max_size=12),
    "source": st.text(max_size=300), "lease": st.text(max_size=30),
    "token": st.text(max_size=40), "role": st.sampled_from(("viewer", "admin", "root", "")),
    "text": recipe_texts,
    "relative": st.one_of(json_values, st.fixed_dictionaries({
        "frame": st.sampled_from((*FRAMES, "nope")), "index": st.integers(-10, 10),
        "step": numbers})),
}


def field_value(field: str) -> st.SearchStrategy[Any]:
    """The real kind of value of ``field`` (often out of range), or anything else."""
    return st.one_of(GOOD[field], GOOD[field], json_values)


def objects(verb: str) -> st.SearchStrategy[dict[str, Any]]:
    """Objects with the verb's field names (some missing) and a few unknown keys."""
    fields = FIELDS[verb]
    known = st.fixed_dictionaries({}, optional={f: field_value(f) for f in fields})
    unknown = st.dictionaries(st.text(max_size=10).filter(lambda k: k not in fields),
                              json_values, max_size=2)
    return st.builds(lambda a, b: {**b, **a}, known, unknown)


def _dumps(value: Any) -> bytes:
    raw = json.dumps(value, allow_nan=False, ensure_ascii=False)
    return raw.replace(f'"{HUGE}"', "1e400").replace(f'"-{HUGE}"', "-1e400").encode()


@st.composite
def requests(draw: st.DrawFn, verb: str) -> tuple[Any, bytes]:
    """``(decoded payload or None, bytes)``: one bad request for ``verb``."""
    kind = draw(st.sampled_from(("object", "object", "object", "object", "json", "bytes",
                                 "oversized", "near_limit")))
    if kind == "json":
        value = draw(json_values)
        return value, _dumps(value)
    if kind == "bytes":
        raw = draw(st.one_of(st.binary(max_size=64), st.sampled_from((
            b"{", b"{not json", b"NaN", b"Infinity", b'{"a": NaN}', b'{"value": -Infinity}',
            b"\xff\xfe{}", b"\x00", b"[" * 100_000, b'{"a":' * 50_000, b"{}" * 10,
            b'{"a": 1}{"b": 2}', b"\xef\xbb\xbf{}", b'{"\\ud800": 1}'))))
        return None, raw
    if kind == "oversized":
        size = draw(st.sampled_from((MAX_PAYLOAD_BYTES + 1, 1_000_000)))
        return None, (b'{"name": "' + b"x" * size + b'"}')
    payload = draw(objects(verb))
    if kind == "near_limit":
        field = draw(st.sampled_from(FIELDS[verb] or ("junk",)))
        filler = draw(st.sampled_from(("string", "list", "nested")))
        n = MAX_PAYLOAD_BYTES // 4
        payload[field] = {"string": "9" * n, "list": [1.5] * (n // 8),
                          "nested": [[1.0, 2.0, 3.0]] * (n // 24)}[filler]
    if verb in LEASE_VERBS and draw(st.integers(0, 9)) < 8:
        payload["lease"] = LEASE
    if verb != "logout" and draw(st.integers(0, 9)) < 8:  # a fuzzed logout ends no login
        payload["token"] = TOKEN
    return payload, _dumps(payload)


# -- the oracle: would the cell's own rules accept this? --------------------------------------
def _pcs(name: str | None) -> Frame | None:
    if name is None:
        return None
    try:
        return CELL.frame(name)
    except AgebotError as exc:
        raise ApiError(str(exc)) from exc


def _point(name: str) -> dict[str, Any]:
    # any name may be a point the sweep taught: take it as one (conservative)
    return {"frame": "ACS", "pcs": None, "values": REF_VALUES, "elbow": 1}


def _move_plans(payload: dict[str, Any], standstill: np.ndarray) -> bool:
    program, _ = moves.build_program(payload, PARAMS, standstill, 1, _pcs, _point)
    compile_program(program, standstill.copy(), PARAMS)
    return True


def _jog_acts(payload: dict[str, Any], standstill: np.ndarray) -> bool:
    if flag(payload, "stop"):
        return False
    frame, pcs_name = frame_and_names(payload, "ACS")
    index = axis_index(frame, payload.get("axis"))
    _pcs(pcs_name)
    if payload.get("step") is not None:
        return _move_plans(moves.jog_step_request(payload, frame, index, pcs_name, PARAMS),
                           standstill)
    number(payload, "velocity", low=-1.0, high=1.0)
    return True


ACTS: dict[str, Callable[[dict[str, Any], np.ndarray], bool]] = {
    "estop": lambda p, s: True, "enable": lambda p, s: True, "disable": lambda p, s: True,
    "reset": lambda p, s: True,
    "mode": lambda p, s: p.get("mode") in ("auto", "t1"),
    "move": _move_plans, "jog": _jog_acts,
    "trace/record": lambda p, s: flag(p, "on", default=True) in (True, False),
    "io/force": lambda p, s: p.get("signal") in SIGNALS and isinstance(p.get("state"), bool),
    "io/release": lambda p, s: p.get("signal") in SIGNALS,
    "drives/inject_fault": lambda p, s: bool(
        text(p, "axis", choices=AXIS_NAMES) and text(p, "fault", choices=FAULTS)
        and number(p, "value", default=0.0) is not None),
}
"""verb -> whether a payload (with the lease) would move, fault or change power."""


def would_act(verb: str, raw: bytes, standstill: np.ndarray) -> bool:
    """True if the cell's rules might accept ``raw`` for a verb that acts."""
    check = ACTS.get(verb)
    if check is None:
        return False
    try:
        payload = parse_payload(raw)  # b"" and b" {} " are objects too
    except ApiError:
        return False
    if verb != "estop" and (payload.get("lease") != LEASE or payload.get("token") != TOKEN):
        return False  # without the lease or the login (the engineer role) it is refused
    try:
        return check(payload, standstill)
    except (ApiError, AgebotError, ValueError, TypeError, KeyError, IndexError):
        return False  # refused here, so it must be refused by the cell


def recipe_loads(payload: Any) -> bool:
    """True if a recipes/upload|check payload holds a recipe that loads (its check is long)."""
    if not isinstance(payload, dict) or not isinstance(payload.get("text"), str):
        return False
    try:
        load_recipe_located(payload["text"])
    except (RecipeError, ValueError, TypeError):
        return False
    return True


# -- checks -----------------------------------------------------------------------------------
def schema(name: str) -> dict[str, Any] | None:
    path = SCHEMA_DIR / name
    return json.loads(path.read_text()) if path.exists() else None


def check_refusal(verb: str, reply: dict[str, Any]) -> None:
    """A refusal: ``error.json``, no internal error, short, naming the field or the cause."""
    extras = set(reply) - {"ok", "error"}
    assert extras <= ERROR_EXTRAS.get(verb, set()), f"undocumented fields {extras}"
    jsonschema.validate({"ok": reply["ok"], "error": reply["error"]}, schema("error.json"))
    message = reply["error"]
    assert message.strip(), "empty error"
    assert "internal error" not in message and "Traceback" not in message, message
    limit = 20_000 if verb.startswith("recipes/") else 1_000
    assert len(message) <= limit, f"{len(message)} characters: {message[:300]}..."
    if message.startswith(MESSAGE_PREFIXES) or message.startswith(verb):
        return
    named = NAMED.match(message)
    known = set(FIELDS[verb]) | set(AXIS_NAMES) | set(X_NAMES) | {"lease", "X", "target",
                                                                    "name"}
    assert named is not None and named["name"] in known, f"unclear message: {message[:300]}"


def check_success(verb: str, payload: Any, reply: dict[str, Any]) -> None:
    """A success must be documented and harmless for this verb; it matches its schema."""
    assert verb in SUCCESS_OK, f"{verb} accepted {str(payload)[:300]}: {reply}"
    if verb == "jog":
        assert isinstance(payload, dict) and payload.get("stop") is True, reply
    found = schema(f"reply.{verb.replace('/', '.')}.json")
    if found is not None:
        jsonschema.validate(reply, found)


def check_cell_unchanged(f: Fuzzer, context: str) -> None:
    """Standing in standby where it stood, nothing started, processes alive, point kept."""
    state = f.robot.state()
    assert state["state"] == "standby", f"{context}: state {state['state']}, {state['alarms']}"
    assert state["joints_cmd"] == f.standstill, f"{context}: moved to {state['joints_cmd']}"
    assert state["program"]["kind"] == "idle", f"{context}: {state['program']}"
    assert all(d["alive"] for d in state["drives"]), f"{context}: {state['drives']}"
    assert not f.motions, f"{context}: {f.motions}"
    assert f.cell.process.poll() is None, f"{context}: serve exited"
    point = f.robot.get_point(REF_POINT)
    assert point["values"] == f.saved["values"] and point["frame"] == "ACS", point


# -- the sweep --------------------------------------------------------------------------------
def test_every_verb_of_the_server_is_fuzzed(fuzzer: Fuzzer) -> None:
    reply, _ = fuzzer.query("fly", b"{}")
    known = re.search(r"\(known: (.*)\)$", reply["error"])
    assert known is not None, reply
    assert sorted(known[1].split(", ")) == VERBS


@pytest.mark.parametrize("verb", VERBS)
def test_bad_input_is_refused_and_changes_nothing(fuzzer: Fuzzer, verb: str) -> None:
    fuzzer.recover()
    @settings(max_examples=EXAMPLES_PER_VERB, deadline=None, derandomize=True, database=None,
              phases=(Phase.explicit, Phase.generate),
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much,
                                     HealthCheck.data_too_large])
    @given(request=requests(verb))
    def sweep(request: tuple[Any, bytes]) -> None:
        payload, raw = request
        assume(not would_act(verb, raw, fuzzer.standstill_si))
        if verb in ("recipes/upload", "recipes/check"):
            assume(not recipe_loads(payload))
        if isinstance(payload, dict) and verb.startswith("points/"):
            assume(REF_POINT not in (payload.get("name"), payload.get("new_name")))
        reply, took = fuzzer.query(verb, raw)
        context = f"{verb} {raw[:200]!r} -> {str(reply)[:300]}"
        assert took < REPLY_BOUND_S, context
        assert isinstance(reply, dict) and isinstance(reply.get("ok"), bool), context
        try:
            if reply["ok"]:
                check_success(verb, payload, reply)
            else:
                check_refusal(verb, reply)
        except (AssertionError, jsonschema.ValidationError) as exc:
            raise AssertionError(f"{context}: {exc}") from exc
        try:
            check_cell_unchanged(fuzzer, context)
        except AssertionError:
            if not fuzzer.stalled():
                raise
            # the same input again: a stall that it causes comes back, a load spike does not
            fuzzer.recover()
            fuzzer.query(verb, raw)
            check_cell_unchanged(fuzzer, f"{context} (sent again after a stall)")

    sweep()
    assert fuzzer.cell.controller_pid() == fuzzer.controller_pid, "controller restarted"


def test_the_reference_point_is_kept_after_the_sweep(fuzzer: Fuzzer) -> None:
    check_cell_unchanged(fuzzer, "after the sweep")
    points = {p["name"]: p for p in fuzzer.robot.list_points()}
    assert points[REF_POINT] == fuzzer.saved

