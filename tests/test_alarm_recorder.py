"""The alarm recorder (controller events to the store's alarm history, off the loop thread)
and the validation of ``alarms/history`` and ``audit/list`` (server/api/history.py)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from server.api.history import MAX_LIMIT, AlarmRecorder, HistoryVerbs
from server.api.validate import ApiError
from server.hmi.history import alarm_history_html, audit_html
from server.store import Store


class Clock:
    def __init__(self) -> None:
        self.t = 1_700_000_000.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


@pytest.fixture
def store(tmp_path: Path) -> Iterator[Store]:
    with Store(tmp_path) as s:
        yield s


def _alarm(code: str, axis: str | None = None) -> dict[str, Any]:
    return {"schema": "agebot.event/1", "t": 1.25, "kind": "alarm", "code": code,
            "text": f"{code} text", "axis": axis}


def test_alarms_and_the_reset_that_acknowledges_them_are_recorded_in_order(
        store: Store) -> None:
    recorder = AlarmRecorder(store, clock=Clock())
    try:
        recorder.note(_alarm("drive_fault_overcurrent", "th2"))
        recorder.note({"kind": "state", "state": "error_stop"})  # not an alarm: not kept
        recorder.note(_alarm("estop"))
        recorder.note({"kind": "reset", "by": "anna"})
        recorder.note(_alarm("lease_expired"))  # raised after the reset: still active
        assert recorder.flush()
        history = store.alarm_history()
    finally:
        recorder.close()
    assert [(a.code, a.axis, a.acknowledged_by) for a in history] == [
        ("lease_expired", None, None), ("estop", None, "anna"),
        ("drive_fault_overcurrent", "th2", "anna")]
    fault = history[2]
    assert fault.raised_unix_s < fault.acknowledged_unix_s == fault.cleared_unix_s  # type: ignore[operator]
    assert history[0].cleared_unix_s is None


def test_a_reset_without_a_name_and_a_restart_are_acknowledged_by_the_cell(
        store: Store) -> None:
    recorder = AlarmRecorder(store)
    recorder.note(_alarm("estop"))
    recorder.note({"kind": "reset"})
    recorder.note(_alarm("drive_lost", "l1"))
    recorder.close()
    assert [a.acknowledged_by for a in store.alarm_history()] == [None, "cell"]
    AlarmRecorder(store).close()  # a new controller: what the last one left active is cleared
    assert [a.acknowledged_by for a in store.alarm_history()] == ["cell", "cell"]
    assert all(a.cleared_unix_s is not None for a in store.alarm_history())


def test_a_bad_event_is_dropped_and_the_next_ones_are_kept(store: Store) -> None:
    recorder = AlarmRecorder(store)
    recorder.note(_alarm("Not A Code"))
    recorder.note({**_alarm("motion_failed"), "text": "x" * 5000})  # cut to the store's limit
    recorder.close()
    [kept] = store.alarm_history()
    assert kept.code == "motion_failed" and len(kept.text) == 2000


@pytest.mark.parametrize(("payload", "message"), [
    ({"limit": 0}, f"limit = 0 must be an integer in 1..{MAX_LIMIT}"),
    ({"limit": MAX_LIMIT + 1}, f"limit = {MAX_LIMIT + 1} must be an integer in 1..{MAX_LIMIT}"),
    ({"limit": 2.5}, f"limit = 2.5 must be an integer in 1..{MAX_LIMIT}"),
    ({"limit": True}, f"limit = True must be an integer in 1..{MAX_LIMIT}"),
    ({"limit": "5"}, f"limit = '5' must be an integer in 1..{MAX_LIMIT}"),
    ({"since": -1}, "since = -1 s is outside 0..inf s"),
    ({"since": "yesterday"}, "since = 'yesterday' must be a number"),
])
def test_bad_limit_or_since_names_field_value_and_limit(store: Store, payload: dict[str, Any],
                                                        message: str) -> None:
    verbs = HistoryVerbs(store)
    for handler in (verbs.v_alarms_history, verbs.v_audit_list):
        with pytest.raises(ApiError) as refused:
            handler(payload)
        assert str(refused.value) == message


def test_history_verbs_answer_newest_first(store: Store) -> None:
    store.audit("login", who="anna")
    store.audit("reset", who="anna")
    store.record_alarm("estop", "E-stop pressed by anna", raised_unix_s=10.0)
    store.record_alarm("drive_lost", "drive d1 lost", "d1", raised_unix_s=20.0)
    verbs = HistoryVerbs(store)
    assert [a["code"] for a in verbs.v_alarms_history({})["alarms"]] == ["drive_lost", "estop"]
    assert [a["code"] for a in verbs.v_alarms_history({"since": 15})["alarms"]] == ["drive_lost"]
    assert [e["action"] for e in verbs.v_audit_list({"limit": 1})["entries"]] == ["reset"]


def test_the_html_tables_escape_and_show_who_acknowledged() -> None:
    html = alarm_history_html([
        {"id": 2, "code": "estop", "text": "<b>pressed</b>", "axis": None,
         "raised_unix_s": 1.7e9, "acknowledged_unix_s": None, "acknowledged_by": None,
         "cleared_unix_s": None},
        {"id": 1, "code": "drive_lost", "text": "lost", "axis": "d1", "raised_unix_s": 1.7e9,
         "acknowledged_unix_s": 1.7e9 + 5, "acknowledged_by": "anna",
         "cleared_unix_s": 1.7e9 + 5}])
    assert "<b>pressed</b>" not in html and "&lt;b&gt;pressed" in html
    assert 'data-count="2"' in html and 'data-acknowledged-by="anna"' in html
    assert 'data-active="true"' in html
    assert 'data-count="0"' in alarm_history_html([])
    log = audit_html([{"id": 1, "time_unix_s": 1.7e9, "who": "anna", "action": "teach",
                       "detail": {"name": "p" * 400}}])
    assert 'data-action="teach"' in log and "..." in log and "p" * 200 not in log
