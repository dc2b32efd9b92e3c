"""Unit and property tests of the SQLite store (server/store)."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import sqlite3
import stat
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.store import (
    CELL_ACK,
    DB_FILENAME,
    MIGRATIONS,
    NAME_PATTERN,
    SCHEMA_VERSION,
    Store,
    StoreError,
    check_password,
    hash_password,
    migrate,
)


class Clock:
    """A settable clock, so timestamps are known."""

    def __init__(self, t: float = 1_700_000_000.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def store(tmp_path: Path, clock: Clock) -> Iterator[Store]:
    s = Store(tmp_path / "data", clock=clock)
    yield s
    s.close()


def snapshot(s: Store) -> dict[str, Any]:
    """Everything the store holds, to show that a refused write changed nothing."""
    tables = ["points", "frames", "recipes", "recipe_versions", "runs", "audit", "users",
              "alarms"]
    return {t: s._query(f"SELECT * FROM {t} ORDER BY rowid") for t in tables}


ACS = [1500.0, 10.0, -20.0, 30.0, 63.6, 63.6, 63.6]
names = st.from_regex(NAME_PATTERN, fullmatch=True)
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


# -- the file -------------------------------------------------------------------------------


def test_file_is_wal_full_sync_fk_and_private(store: Store, tmp_path: Path) -> None:
    assert store.path == tmp_path / "data" / DB_FILENAME
    assert store.path.exists()
    assert store._query("PRAGMA journal_mode")[0][0] == "wal"
    assert store._query("PRAGMA synchronous")[0][0] == 2  # FULL
    assert store._query("PRAGMA foreign_keys")[0][0] == 1
    assert store._query("PRAGMA busy_timeout")[0][0] == 5000
    assert stat.S_IMODE(store.path.stat().st_mode) == 0o600
    assert store.schema_version == SCHEMA_VERSION == len(MIGRATIONS)
    assert store.integrity_check() == "ok"


def test_data_survives_reopen(tmp_path: Path) -> None:
    with Store(tmp_path) as s:
        s.save_point("home", "ACS", ACS, who="op")
        s.upload_recipe("degrease", "steps: []\n")
    with Store(tmp_path) as s:
        p = s.get_point("home")
        assert p is not None and p.values == tuple(ACS) and p.who == "op"
        r = s.get_recipe("degrease")
        assert r is not None and r.text == "steps: []\n"


def test_closed_store_refuses(tmp_path: Path) -> None:
    s = Store(tmp_path)
    s.close()
    s.close()
    with pytest.raises(StoreError, match="is closed"):
        s.list_points()
    with pytest.raises(StoreError, match="is closed"):
        s.save_point("a", "ACS", ACS)


# -- points ---------------------------------------------------------------------------------


@settings(max_examples=40, deadline=None)
@given(name=names, frame=st.sampled_from(["ACS", "MCS", "PCS"]),
       values=st.lists(finite, min_size=7, max_size=7), elbow=st.sampled_from([1, -1]),
       pcs=names)
def test_point_round_trip(name: str, frame: Any, values: list[float], elbow: int,
                          pcs: str) -> None:
    with tempfile.TemporaryDirectory() as d, Store(d) as s:
        replaced = s.save_point(name, frame, values, pcs=pcs if frame == "PCS" else None,
                                elbow=elbow, who="hyp")
        assert replaced is False
        p = s.get_point(name)
        assert p is not None
        assert (p.name, p.frame, p.values, p.elbow, p.who) == (name, frame, tuple(values),
                                                               elbow, "hyp")
        assert p.pcs == (pcs if frame == "PCS" else None)
        assert s.list_points() == [p]
        assert json.loads(json.dumps(p.as_dict()))["values"] == values


def test_point_replace_keeps_created_and_reports_it(store: Store, clock: Clock) -> None:
    assert store.save_point("p1", "ACS", ACS, who="a") is False
    clock.t += 10
    assert store.save_point("p1", "MCS", [-1000, 500, 1700, 0, 0, 0, 0], elbow=-1,
                            who="b") is True
    p = store.get_point("p1")
    assert p is not None
    assert p.frame == "MCS" and p.elbow == -1 and p.who == "b"
    assert p.created_unix_s == 1_700_000_000.0 and p.updated_unix_s == 1_700_000_010.0
    assert p.units == ("mm", "mm", "mm", "deg", "deg", "deg", "deg")
    assert p.coordinates["z"] == 1700.0
    assert len(store.list_points()) == 1


def test_point_accepts_numpy_and_ints(store: Store) -> None:
    store.save_point("np", "ACS", np.array(ACS))
    store.save_point("ints", "ACS", np.arange(1, 8))
    p = store.get_point("ints")
    assert p is not None and p.values == (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)
    assert all(type(v) is float for v in p.values)


def test_list_points_filters(store: Store) -> None:
    store.save_point("b", "PCS", ACS, pcs="washing")
    store.save_point("a", "PCS", ACS, pcs="rinsing")
    store.save_point("c", "ACS", ACS)
    assert [p.name for p in store.list_points()] == ["a", "b", "c"]
    assert [p.name for p in store.list_points(frame="PCS")] == ["a", "b"]
    assert [p.name for p in store.list_points(pcs="washing")] == ["b"]
    with pytest.raises(StoreError, match="frame = 'XCS' must be one of ACS, MCS, PCS"):
        store.list_points(frame="XCS")  # type: ignore[arg-type]


BAD_POINTS: list[tuple[dict[str, Any], str]] = [
    ({"name": "a b"}, r"name = 'a b' must match \[A-Za-z0-9_\.-\]\{1,64\}"),
    ({"name": ""}, "name = '' must match"),
    ({"name": "x" * 65}, "must match"),
    ({"name": "p\n"}, r"name = 'p\\n' must match"),
    ({"name": 7}, "name = 7 must match"),
    ({"frame": "WCS"}, "frame = 'WCS' must be one of ACS, MCS, PCS"),
    ({"frame": "PCS"}, "pcs = None: a PCS point needs"),
    ({"frame": "PCS", "pcs": "bad/frame"}, "pcs = 'bad/frame' must match"),
    ({"pcs": "washing"}, "pcs = 'washing' is only allowed with frame PCS, not ACS"),
    ({"values": [1.0] * 6}, r"values has 6 numbers, expected 7: d1 \[mm\] th1 \[deg\]"),
    ({"values": [1.0] * 8}, "values has 8 numbers, expected 7"),
    ({"values": [*ACS[:2], math.nan, *ACS[3:]]}, r"values\[2\] \(th2\) = nan must be finite"),
    ({"frame": "MCS", "values": [0, 0, math.inf, 0, 0, 0, 0]},
     r"values\[2\] \(z\) = inf must be finite"),
    ({"values": [1, 2, 3, 4, 5, 6, "7"]}, r"values\[6\] \(l3\) = '7' must be a number"),
    ({"values": [1, 2, 3, 4, 5, 6, True]}, r"values\[6\] \(l3\) = True must be a number"),
    ({"values": "1234567"}, "values = '1234567' must be a sequence of 7 numbers"),
    ({"values": 3.0}, "values = 3.0 must be a sequence of 7 numbers"),
    ({"values": [[1.0] * 7]}, "values has 1 numbers, expected 7"),
    ({"elbow": 0}, "elbow = 0 must be [+]1 or -1"),
    ({"elbow": True}, "elbow = True must be [+]1 or -1"),
    ({"who": 5}, "who = 5 must be a string"),
]


@pytest.mark.parametrize(("change", "match"), BAD_POINTS)
def test_bad_point_raises_and_writes_nothing(store: Store, change: dict[str, Any],
                                             match: str) -> None:
    store.save_point("keep", "ACS", ACS)
    before = snapshot(store)
    kwargs: dict[str, Any] = {"name": "keep", "frame": "ACS", "values": [0.0] * 7, **change}
    with pytest.raises(StoreError, match=match):
        store.save_point(kwargs.pop("name"), kwargs.pop("frame"), kwargs.pop("values"), **kwargs)
    assert snapshot(store) == before


@settings(max_examples=30, deadline=None)
@given(index=st.integers(0, 6), bad=st.sampled_from([math.nan, math.inf, -math.inf]))
def test_nonfinite_value_names_its_index(index: int, bad: float) -> None:
    values = list(ACS)
    values[index] = bad
    with tempfile.TemporaryDirectory() as d, Store(d) as s:
        with pytest.raises(StoreError, match=rf"values\[{index}\] \(\w+\) = {bad!r} must be"):
            s.save_point("p", "ACS", values)
        assert s.list_points() == []


def test_rename_and_delete_point(store: Store, clock: Clock) -> None:
    store.save_point("a", "ACS", ACS)
    store.save_point("b", "ACS", ACS)
    clock.t += 5
    p = store.rename_point("a", "c", who="eng")
    assert (p.name, p.who, p.updated_unix_s, p.values) == ("c", "eng", clock.t, tuple(ACS))
    assert store.get_point("a") is None
    before = snapshot(store)
    with pytest.raises(StoreError, match="point 'a' does not exist"):
        store.rename_point("a", "d")
    with pytest.raises(StoreError, match="new = 'b': a point of that name already exists"):
        store.rename_point("c", "b")
    with pytest.raises(StoreError, match="new = 'no way' must match"):
        store.rename_point("c", "no way")
    assert snapshot(store) == before
    assert store.delete_point("c") is True
    assert store.delete_point("c") is False
    assert [q.name for q in store.list_points()] == ["b"]


# -- frames ---------------------------------------------------------------------------------


def test_frames(store: Store, clock: Clock) -> None:
    assert store.save_frame("washing", [-1300, 900, 1700], (0, 0, 0), who="eng") is False
    clock.t += 1
    assert store.save_frame("washing", (-1300, 850, 1700.5), [0, 0, 90], who="eng2") is True
    store.save_frame("fixture.2", [0, 0, 0], [1, 2, 3])
    f = store.get_frame("washing")
    assert f is not None
    assert f.origin_mm == (-1300.0, 850.0, 1700.5) and f.rotation_deg == (0.0, 0.0, 90.0)
    assert (f.who, f.updated_unix_s) == ("eng2", clock.t)
    assert [x.name for x in store.list_frames()] == ["fixture.2", "washing"]
    assert f.as_dict()["origin_mm"] == [-1300.0, 850.0, 1700.5]
    before = snapshot(store)
    with pytest.raises(StoreError, match=r"origin_mm\[1\] \(y\) = nan must be finite"):
        store.save_frame("washing", [0, math.nan, 0], [0, 0, 0])
    with pytest.raises(StoreError, match=r"rotation_deg has 2 numbers, expected 3: alpha \[deg\]"):
        store.save_frame("washing", [0, 0, 0], [0, 0])
    with pytest.raises(StoreError, match="name = 'wash ing' must match"):
        store.save_frame("wash ing", [0, 0, 0], [0, 0, 0])
    assert snapshot(store) == before
    assert store.delete_frame("washing") is True
    assert store.delete_frame("washing") is False
    assert store.get_frame("washing") is None


# -- recipes --------------------------------------------------------------------------------


def test_recipe_versions(store: Store, clock: Clock) -> None:
    r1 = store.upload_recipe("degrease", "name: degrease\nsteps: [1]\n", who="eng")
    sha1 = hashlib.sha256(b"name: degrease\nsteps: [1]\n").hexdigest()
    assert (r1.version, r1.sha256, r1.check) == (1, sha1, None)
    clock.t += 60
    r2 = store.upload_recipe("degrease", "name: degrease\nsteps: [2]\n", who="eng2",
                             check={"ok": False, "report": ["step 1: z = 9000 mm"]})
    assert r2.version == 2 and r2.check == {"ok": False, "report": ["step 1: z = 9000 mm"]}
    store.upload_recipe("rinse", "x: ü\n")
    latest = store.get_recipe("degrease")
    assert latest == r2
    assert store.get_recipe("degrease", 1) == r1
    assert store.get_recipe("degrease", 3) is None
    assert store.get_recipe("nothing") is None
    assert [v.version for v in store.recipe_versions("degrease")] == [1, 2]
    assert [(r.name, r.version) for r in store.list_recipes()] == [("degrease", 2), ("rinse", 1)]
    assert store.get_recipe("rinse").sha256 == hashlib.sha256("x: ü\n".encode()).hexdigest()  # type: ignore[union-attr]
    store.set_recipe_check("degrease", 1, {"ok": True, "report": []})
    assert store.get_recipe("degrease", 1).check == {"ok": True, "report": []}  # type: ignore[union-attr]
    assert "text" not in r2.as_dict(with_text=False)
    assert store.delete_recipe("degrease") == 2
    assert store.recipe_versions("degrease") == []
    assert store._query("SELECT COUNT(*) FROM recipe_versions")[0][0] == 1  # cascade


def test_same_text_uploaded_twice_is_a_new_version(store: Store) -> None:
    a = store.upload_recipe("r", "a: 1\n")
    b = store.upload_recipe("r", "a: 1\n")
    assert (a.version, b.version) == (1, 2) and a.sha256 == b.sha256


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"name": "bad name", "text": "a: 1"}, "name = 'bad name' must match"),
    ({"name": "r", "text": ""}, "text = '' is empty"),
    ({"name": "r", "text": b"a: 1"}, "text = b'a: 1' must be a string"),
    ({"name": "r", "text": "a" * (2 << 20)}, "text = 2097152 bytes exceeds the limit"),
    ({"name": "r", "text": "a: \ud800"}, "text is not valid Unicode"),
    ({"name": "r", "text": "a: 1", "check": {"report": []}}, "must be a mapping with a boolean"),
    ({"name": "r", "text": "a: 1", "check": {"ok": True, "report": {1, 2}}}, "is not JSON"),
    ({"name": "r", "text": "a: 1", "check": {"ok": True, "x": math.nan}}, "is not JSON"),
])
def test_bad_recipe_raises_and_writes_nothing(store: Store, kwargs: dict[str, Any],
                                              match: str) -> None:
    store.upload_recipe("r", "a: 0\n")
    before = snapshot(store)
    with pytest.raises(StoreError, match=match):
        store.upload_recipe(**kwargs)
    with pytest.raises(StoreError, match="recipe 'r' has no version 5"):
        store.set_recipe_check("r", 5, {"ok": True})
    assert snapshot(store) == before


# -- runs -----------------------------------------------------------------------------------


def test_runs(store: Store, clock: Clock, tmp_path: Path) -> None:
    sha = store.upload_recipe("degrease", "a: 1\n").sha256
    r1 = store.start_run("degrease", sha, who="op", detail={"override": 100})
    clock.t += 42.5
    run = store.finish_run(r1, "completed", cycle_time_s=42.5, trace_path=tmp_path / "t.csv")
    assert (run.outcome, run.cycle_time_s, run.ended_unix_s) == ("completed", 42.5, clock.t)
    assert run.trace_path == str(tmp_path / "t.csv") and run.detail == {"override": 100}
    assert run.who == "op"
    with pytest.raises(StoreError, match=f"run {r1} is already completed"):
        store.finish_run(r1, "failed")
    with pytest.raises(StoreError, match="run_id = 999 does not exist"):
        store.finish_run(999, "failed")
    with pytest.raises(StoreError, match="outcome = 'interrupted' must be one of completed"):
        store.finish_run(r1, "interrupted")
    with pytest.raises(StoreError, match=r"cycle_time_s = -1.0 must be >= 0 s"):
        store.finish_run(r1, "completed", cycle_time_s=-1.0)
    with pytest.raises(StoreError, match="recipe_sha256 = 'abc' must be 64 lowercase hex"):
        store.start_run("degrease", "abc")
    r2 = store.start_run("degrease", sha)
    r3 = store.start_run("other", sha)
    failed = store.finish_run(r3, "failed", detail={"alarm": "following error th2"})
    assert failed.detail == {"alarm": "following error th2"} and failed.cycle_time_s is None
    assert [r.id for r in store.list_runs()] == [r3, r2, r1]
    assert [r.id for r in store.list_runs(2)] == [r3, r2]
    assert [r.id for r in store.list_runs(recipe_name="degrease")] == [r2, r1]
    assert [r.id for r in store.list_runs(outcome="running")] == [r2]
    assert store.mark_interrupted_runs() == 1
    assert store.mark_interrupted_runs() == 0
    r = store.get_run(r2)
    assert r is not None and r.outcome == "interrupted" and r.ended_unix_s is None
    assert store.get_run(12345) is None
    with pytest.raises(StoreError, match=r"limit = 0 must be an integer in 1..100000"):
        store.list_runs(0)


# -- audit ----------------------------------------------------------------------------------


def test_audit_log(store: Store, clock: Clock) -> None:
    ids = []
    for i, action in enumerate(["login", "enable", "jog_start", "jog_stop", "teach"]):
        clock.t = 100.0 + i
        ids.append(store.audit(action, who="op", detail={"i": i}))
    store.audit("login_failed", who="mallory")
    log = store.audit_log()
    assert [e.action for e in log] == ["login_failed", "teach", "jog_stop", "jog_start",
                                       "enable", "login"]
    assert log[1].detail == {"i": 4} and log[1].time_unix_s == 104.0 and log[0].detail == {}
    assert [e.id for e in store.audit_log(2)] == [log[0].id, ids[-1]]
    assert [e.action for e in store.audit_log(since=103.0)] == ["login_failed", "teach",
                                                                "jog_stop"]
    assert [e.who for e in store.audit_log(who="mallory")] == ["mallory"]
    assert [e.id for e in store.audit_log(action="enable")] == [ids[1]]
    before = snapshot(store)
    with pytest.raises(StoreError, match="action = 'Jog Start' must match"):
        store.audit("Jog Start")
    with pytest.raises(StoreError, match=r"detail = .* is not JSON"):
        store.audit("teach", detail={"p": object()})
    with pytest.raises(StoreError, match=r"detail = \[1\] must be a mapping"):
        store.audit("teach", detail=[1])  # type: ignore[arg-type]
    assert snapshot(store) == before


# -- alarm history --------------------------------------------------------------------------


def test_alarms_are_recorded_acknowledged_and_cleared(store: Store, clock: Clock) -> None:
    clock.t = 100.0
    first = store.record_alarm("drive_fault_overcurrent", "drive d1: overcurrent", "d1")
    second = store.record_alarm("estop", "E-stop pressed by anna", raised_unix_s=101.5)
    assert [a.id for a in store.alarm_history()] == [second, first]  # newest first
    active = store.alarm_history()[1]
    assert active.as_dict() == {
        "id": first, "code": "drive_fault_overcurrent", "text": "drive d1: overcurrent",
        "axis": "d1", "raised_unix_s": 100.0, "acknowledged_unix_s": None,
        "acknowledged_by": None, "cleared_unix_s": None}
    clock.t = 110.0
    assert store.acknowledge_alarms("anna") == 2
    for a in store.alarm_history():
        assert (a.acknowledged_by, a.acknowledged_unix_s, a.cleared_unix_s) == ("anna", 110.0,
                                                                               110.0)
    # a reset acknowledges only the alarms still active
    third = store.record_alarm("lease_expired", "control lease of 'x' expired", None)
    assert store.acknowledge_alarms(CELL_ACK, at_unix_s=120.0) == 1
    assert store.acknowledge_alarms("bob") == 0
    history = store.alarm_history()
    assert history[0].id == third and history[0].acknowledged_by == "cell"
    assert history[0].cleared_unix_s == 120.0 and history[0].axis is None
    assert history[1].acknowledged_by == "anna"


def test_alarm_history_limit_and_since(store: Store, clock: Clock) -> None:
    for i in range(5):
        store.record_alarm(f"code_{i}", f"alarm {i}", raised_unix_s=200.0 + i)
    assert [a.code for a in store.alarm_history(2)] == ["code_4", "code_3"]
    assert [a.code for a in store.alarm_history(since=203.0)] == ["code_4", "code_3"]
    assert [a.code for a in store.alarm_history(1, since=201.0)] == ["code_4"]
    assert store.alarm_history(since=1e12) == []
    for bad in (0, 100_001, 2.5, True, "3"):
        with pytest.raises(StoreError, match=r"limit = .* must be an integer in 1\.\.100000"):
            store.alarm_history(bad)  # type: ignore[arg-type]
    with pytest.raises(StoreError, match="since = nan must be finite"):
        store.alarm_history(since=math.nan)


@pytest.mark.parametrize(("args", "kwargs", "message"), [
    (("Drive Fault", "x"), {}, r"code = 'Drive Fault' must match"),
    (("", "x"), {}, r"code = '' must match"),
    (("ok", 5), {}, r"text = 5 must be a string of at most 2000 characters"),
    (("ok", "x" * 2001), {}, r"text = 'x+ must be a string of at most 2000"),
    (("ok", "x", "d9"), {}, r"axis = 'd9' must be None or one of d1, th1"),
    (("ok", "x"), {"raised_unix_s": math.inf}, r"raised_unix_s = inf must be finite"),
])
def test_bad_alarm_raises_and_writes_nothing(store: Store, args: tuple[Any, ...],
                                             kwargs: dict[str, Any], message: str) -> None:
    before = snapshot(store)
    with pytest.raises(StoreError, match=message):
        store.record_alarm(*args, **kwargs)
    with pytest.raises(StoreError, match=r"by = '' must be a string of 1\.\.128 characters"):
        store.acknowledge_alarms("")
    assert snapshot(store) == before


# -- users ----------------------------------------------------------------------------------


def test_users(store: Store) -> None:
    assert store.has_users() is False
    u = store.add_user("alice", "s3cret pass", "engineer", who="setup")
    store.add_user("bob", "s3cret pass", "operator")
    assert store.has_users() is True
    assert u.role == "engineer"
    assert [(x.name, x.role) for x in store.list_users()] == [("alice", "engineer"),
                                                              ("bob", "operator")]
    assert store.verify_user("alice", "s3cret pass") == "engineer"
    assert store.verify_user("alice", "s3cret pasS") is None
    assert store.verify_user("alice", "") is None
    assert store.verify_user("carol", "s3cret pass") is None
    assert store.verify_user("bad name", "x") is None
    assert store.verify_user(None, None) is None  # type: ignore[arg-type]
    hashes = dict(store._query("SELECT name, password_hash FROM users"))
    assert hashes["alice"] != hashes["bob"]  # per-user salt
    assert "s3cret" not in hashes["alice"] and hashes["alice"].startswith("scrypt$16384$8$1$")
    assert check_password("s3cret pass", hashes["bob"])
    assert not check_password("s3cret pass", "md5$abc")
    assert not check_password("s3cret pass", "garbage")
    before = snapshot(store)
    with pytest.raises(StoreError, match="name = 'alice': the user already exists"):
        store.add_user("alice", "other", "viewer")
    with pytest.raises(StoreError, match="role = 'root' must be one of viewer, operator, "
                                         "engineer, admin"):
        store.add_user("carol", "pw", "root")  # type: ignore[arg-type]
    with pytest.raises(StoreError, match=r"password must be a string of 1..1024 characters"):
        store.add_user("carol", "", "viewer")
    with pytest.raises(StoreError, match="user 'carol' does not exist"):
        store.update_user("carol", role="viewer")
    assert snapshot(store) == before
    v = store.update_user("bob", password="new one", role="viewer")
    assert v.role == "viewer"
    assert store.verify_user("bob", "s3cret pass") is None
    assert store.verify_user("bob", "new one") == "viewer"
    assert store.delete_user("bob") is True and store.delete_user("bob") is False
    assert "password" not in json.dumps([x.as_dict() for x in store.list_users()])


# -- transactions ---------------------------------------------------------------------------


def test_transaction_groups_writes(store: Store) -> None:
    with store.transaction():
        store.save_point("a", "ACS", ACS)
        store.audit("teach", detail={"point": "a"})
    assert store.get_point("a") is not None and len(store.audit_log()) == 1
    before = snapshot(store)
    with pytest.raises(RuntimeError, match="boom"), store.transaction():
        store.save_point("b", "ACS", ACS)
        store.audit("teach", detail={"point": "b"})
        raise RuntimeError("boom")
    assert snapshot(store) == before
    # A refused inner write rolls back only itself (savepoint); the outer one commits.
    with store.transaction():
        store.save_point("c", "ACS", ACS)
        with pytest.raises(StoreError, match="new = 'c': a point of that name already exists"):
            store.rename_point("a", "c")
        with pytest.raises(ValueError, match="inner"), store.transaction():
            store.delete_point("a")
            raise ValueError("inner")
    assert [p.name for p in store.list_points()] == ["a", "c"]


# -- migrations -----------------------------------------------------------------------------


def make_v1(path: Path) -> None:
    conn = sqlite3.connect(path, isolation_level=None)
    assert migrate(conn, MIGRATIONS[:1]) == 1
    conn.execute("INSERT INTO points VALUES ('old', 'ACS', NULL, ?, 1, 1.0, 2.0, 'v1')",
                 (json.dumps(ACS),))
    conn.execute("INSERT INTO recipes VALUES ('deg', 1.0)")
    conn.execute("INSERT INTO recipe_versions VALUES ('deg', 1, 'a: 1', ?, 'v1', 1.0, NULL)",
                 ("0" * 64,))
    conn.execute("INSERT INTO runs (recipe_name, recipe_sha256, started_unix_s, outcome) "
                 "VALUES ('deg', ?, 3.0, 'running')", ("0" * 64,))
    conn.execute("INSERT INTO audit (time_unix_s, who, action) VALUES (4.0, 'v1', 'teach')")
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1
    conn.close()


def test_v1_database_migrates_forward(tmp_path: Path) -> None:
    make_v1(tmp_path / DB_FILENAME)
    with Store(tmp_path) as s:
        assert s.schema_version == SCHEMA_VERSION == 4
        p = s.get_point("old")
        assert p is not None and p.values == tuple(ACS) and p.who == "v1"
        assert s.get_recipe("deg") is not None
        run = s.list_runs()[0]
        assert run.who == "" and run.outcome == "running"
        assert s.mark_interrupted_runs() == 1
        assert s.audit_log()[0].action == "teach"
        assert s.has_users() is False
        s.add_user("eng", "pw", "engineer")
        assert s.verify_user("eng", "pw") == "engineer"
        assert s.integrity_check() == "ok"
    with Store(tmp_path) as s:  # re-opening a current file applies nothing
        assert s.schema_version == 4 and s.verify_user("eng", "pw") == "engineer"


def test_v2_users_keep_their_roles_and_gain_the_admin_role(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / DB_FILENAME, isolation_level=None)
    assert migrate(conn, MIGRATIONS[:2]) == 2
    conn.execute("INSERT INTO users VALUES ('eng', 'engineer', ?, 1.0, 2.0, 'v2')",
                 (hash_password("pw"),))
    with pytest.raises(sqlite3.IntegrityError):  # v2 knows no admin
        conn.execute("INSERT INTO users VALUES ('root', 'admin', 'x', 1.0, 1.0, '')")
    conn.execute("INSERT INTO recipes VALUES ('deg', 1.0)")
    conn.execute("INSERT INTO recipe_versions VALUES ('deg', 1, 'a: 1', ?, 'v2', 1.0, NULL)",
                 ("0" * 64,))
    conn.close()
    with Store(tmp_path) as s:
        assert s.verify_user("eng", "pw") == "engineer"
        assert s.list_users()[0].who == "v2"
        s.add_user("root", "pw", "admin")
        assert s.user_role("root") == "admin"
        deg = s.get_recipe("deg")
        assert deg is not None and deg.example is False
        assert s.upload_recipe("ex", "a: 2", example=True).example
        assert s.get_recipe("ex").example  # type: ignore[union-attr]
        assert s.integrity_check() == "ok"


def test_v3_database_keeps_its_data_and_gains_the_alarm_history(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / DB_FILENAME, isolation_level=None)
    assert migrate(conn, MIGRATIONS[:3]) == 3
    conn.execute("INSERT INTO users VALUES ('root', 'admin', ?, 1.0, 2.0, 'v3')",
                 (hash_password("pw"),))
    conn.execute("INSERT INTO audit (time_unix_s, who, action) VALUES (4.0, 'root', 'reset')")
    conn.execute("INSERT INTO runs (recipe_name, recipe_sha256, started_unix_s, outcome) "
                 "VALUES ('deg', ?, 3.0, 'completed')", ("0" * 64,))
    conn.close()
    with Store(tmp_path) as s:
        assert s.schema_version == SCHEMA_VERSION == 4
        assert s.verify_user("root", "pw") == "admin"
        assert [(e.who, e.action) for e in s.audit_log()] == [("root", "reset")]
        assert s.list_runs()[0].outcome == "completed"
        assert s.alarm_history() == []
        s.record_alarm("estop", "E-stop pressed by root", raised_unix_s=5.0)
        assert s.acknowledge_alarms("root", at_unix_s=6.0) == 1
        assert s.integrity_check() == "ok"
    with Store(tmp_path) as s:  # the history survives a reopen
        assert [(a.code, a.acknowledged_by) for a in s.alarm_history()] == [("estop", "root")]


def test_failed_migration_rolls_back(tmp_path: Path) -> None:
    path = tmp_path / DB_FILENAME
    make_v1(path)

    def broken(conn: sqlite3.Connection) -> None:
        conn.execute("CREATE TABLE half_done (x)")
        conn.execute("ALTER TABLE runs ADD COLUMN who TEXT")
        raise sqlite3.OperationalError("disk on fire")

    conn = sqlite3.connect(path, isolation_level=None)
    with pytest.raises(sqlite3.OperationalError, match="disk on fire"):
        migrate(conn, (MIGRATIONS[0], broken))
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 1
    tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert "half_done" not in tables
    cols = {r[1] for r in conn.execute("PRAGMA table_info(runs)")}
    assert "who" not in cols
    conn.close()


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    conn = sqlite3.connect(tmp_path / DB_FILENAME)
    conn.execute("PRAGMA user_version = 99")
    conn.close()
    with pytest.raises(StoreError, match="database schema version 99 is newer than this "
                                         "program's 4"):
        Store(tmp_path)


def test_not_a_database_is_a_store_error(tmp_path: Path) -> None:
    (tmp_path / DB_FILENAME).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match=r"cannot open the store .*agebot.sqlite3"):
        Store(tmp_path)


# -- concurrency ----------------------------------------------------------------------------


def test_threads_share_one_store(store: Store) -> None:
    n_threads, n_each = 6, 20
    errors: list[BaseException] = []
    stop = threading.Event()

    def writer(k: int) -> None:
        try:
            for i in range(n_each):
                with store.transaction():
                    store.save_point(f"t{k}_{i}", "ACS", [k, i, 0, 0, 0, 0, 0], who=f"w{k}")
                    store.audit("teach", who=f"w{k}", detail={"i": i})
        except BaseException as exc:
            errors.append(exc)

    def reader() -> None:
        try:
            while not stop.is_set():
                with store.transaction():  # one consistent view of both tables
                    points = store.list_points()
                    audits = store.audit_log(100_000)
                # Each point and its audit line commit together, so a reader never sees one
                # without the other.
                assert len(points) == len(audits)
                unlocked = len(store.list_points())
                assert unlocked >= len(points)
        except BaseException as exc:
            errors.append(exc)

    readers = [threading.Thread(target=reader) for _ in range(2)]
    writers = [threading.Thread(target=writer, args=(k,)) for k in range(n_threads)]
    for t in readers + writers:
        t.start()
    for t in writers:
        t.join()
    stop.set()
    for t in readers:
        t.join()
    assert errors == []
    points = store.list_points()
    assert len(points) == n_threads * n_each
    assert {p.name for p in points} == {f"t{k}_{i}" for k, i in
                                        itertools.product(range(n_threads), range(n_each))}
    assert all(p.values[:2] == (float(p.who[1:]), float(p.name.split("_")[1])) for p in points)
    assert store.integrity_check() == "ok"


def test_two_connections_to_one_file(tmp_path: Path) -> None:
    """Two stores on one file (as two processes would) wait on each other instead of failing."""
    a, b = Store(tmp_path), Store(tmp_path)
    errors: list[BaseException] = []

    def work(s: Store, tag: str) -> None:
        try:
            for i in range(25):
                s.save_point(f"{tag}{i}", "ACS", ACS)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(a, "a")),
               threading.Thread(target=work, args=(b, "b"))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert len(a.list_points()) == len(b.list_points()) == 50
    a.close()
    b.close()
