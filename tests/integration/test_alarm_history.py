"""The alarm history and the audit log through the API of a real cell: a drive fault is
raised, a named user's reset acknowledges and clears it, ``alarms/history`` shows all three;
``audit/list`` is the engineer's.

One cell for the module (``agebot serve``, seven drive processes, the store), with an
engineer who injects the fault and an operator ``anna`` who resets it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from typing import Any

import jsonschema
import pytest
from cellproc import Cell, running_cell, wait_for

from server.api.schemas import SCHEMA_DIR
from server.client import AgebotApiError

ANNA = ("anna", "anna-password-1")


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Cell]:
    yield from running_cell(tmp_path_factory.mktemp("alarm-history"))


def validate(reply: dict[str, Any], verb: str) -> None:
    name = f"reply.{verb.replace('/', '.')}.json"
    jsonschema.validate(reply, json.loads((SCHEMA_DIR / name).read_text()))


def _fault_then_reset_by_anna(cell: Cell) -> tuple[float, float]:
    """An overcurrent on th1 (the engineer's injection), reset by anna; (before, after) [Unix s]."""
    before = time.time()
    with cell.operator("fault-injector", role="engineer") as engineer:
        engineer.inject_fault("th1", "overcurrent")
        assert wait_for(lambda: engineer.state()["state"] == "error_stop", 5.0), \
            engineer.state()
        assert any(a["code"].startswith("drive_fault") for a in engineer.state()["alarms"])
        engineer.release()
    if ANNA[0] not in cell.users:
        cell.add_user(ANNA[0], "operator", ANNA[1])
    with cell.client("anna-pendant") as anna:
        anna.login(*ANNA)
        anna.acquire()
        anna.reset()
        assert anna.state()["alarms"] == []
        anna.release()
    return before, time.time()


def test_a_drive_fault_is_raised_acknowledged_by_who_reset_and_cleared(cell: Cell) -> None:
    before, after = _fault_then_reset_by_anna(cell)
    with cell.client("history-viewer") as viewer:  # anonymous: a viewer (the cell has users)
        assert viewer.whoami()["role"] == "viewer"
        reply = viewer.call("alarms/history", since=before)
    validate(reply, "alarms/history")
    history = reply["alarms"]
    faults = [a for a in history if a["code"] == "drive_fault_overcurrent"]
    assert len(faults) == 1, history
    fault = faults[0]
    assert fault["axis"] == "th1" and "th1" in fault["text"]
    assert before <= fault["raised_unix_s"] <= fault["acknowledged_unix_s"] <= after
    assert fault["acknowledged_by"] == "anna"
    assert fault["cleared_unix_s"] == fault["acknowledged_unix_s"]
    # nothing of the fault is left active, and the history is newest first
    assert all(a["cleared_unix_s"] is not None for a in history), history
    ids = [a["id"] for a in history]
    assert ids == sorted(ids, reverse=True)
    assert set(history[0]) == {"id", "code", "text", "axis", "raised_unix_s",
                               "acknowledged_unix_s", "acknowledged_by", "cleared_unix_s"}


def test_history_limit_and_since_are_checked(cell: Cell) -> None:
    _fault_then_reset_by_anna(cell)
    with cell.client("history-viewer") as viewer:
        assert len(viewer.alarm_history(limit=1)) == 1
        assert viewer.alarm_history(since=time.time() + 3600) == []
        with pytest.raises(AgebotApiError, match=r"limit = 0 must be an integer in 1\.\.1000"):
            viewer.alarm_history(limit=0)
        with pytest.raises(AgebotApiError, match=r"since = -5 s is outside 0\.\.inf s"):
            viewer.alarm_history(since=-5)


def test_the_audit_log_is_refused_to_an_operator_and_answered_to_an_engineer(
        cell: Cell) -> None:
    _fault_then_reset_by_anna(cell)
    with cell.client("anna-pendant") as anna:
        anna.login(*ANNA)
        with pytest.raises(AgebotApiError, match="audit/list refused: needs the engineer role, "
                                                 "this client has operator"):
            anna.audit_log()
    with cell.engineer() as engineer:
        entries = engineer.audit_log(limit=50)
        validate(engineer.call("audit/list", limit=5), "audit/list")
        with pytest.raises(AgebotApiError, match=r"limit = 1001 must be an integer in 1\.\.1000"):
            engineer.audit_log(limit=1001)
    actions = [(e["who"], e["action"]) for e in entries]
    assert ("fault-injector", "inject_fault") in actions, actions  # the lease holder's name
    assert ("anna", "login") in actions, actions
    times = [e["time_unix_s"] for e in entries]
    assert times == sorted(times, reverse=True)
