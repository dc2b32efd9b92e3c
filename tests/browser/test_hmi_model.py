"""HMI logic without a browser: robot drawing poses, roles and lease gate, jog worker, link."""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import pytest
from conftest import wait_for
from fake_cell import FakeAgebot, FakeCell, fake_factory
from hypothesis import given, settings
from hypothesis import strategies as st

from agebot_core.kinematics import pm_inverse, sm_forward, tcp_pose
from agebot_core.params import DEFAULT_PARAMS
from server.hmi.link import H_POS, CellLink, History
from server.hmi.recipes import check_html, progress_text
from server.hmi.robot_model import robot_pose, segment_pose
from server.hmi.session import Refused, Session
from server.hmi.status_bar import status_html
from server.hmi.teach import points_html

P = DEFAULT_PARAMS
angles = st.floats(-math.radians(140), math.radians(140))
wrist = st.floats(-0.35, 0.35)


@settings(max_examples=60, deadline=None)
@given(d1=st.floats(0.0, 6.0), t1=angles, t2=angles, t3=angles, a=wrist, b=wrist, g=wrist)
def test_drawn_robot_closes_every_wrist_link(d1: float, t1: float, t2: float, t3: float,
                                             a: float, b: float, g: float) -> None:
    lengths = pm_inverse([a, b, g], P)
    theta = np.array([d1, t1, t2, t3, *lengths])
    xs, _ = sm_forward(theta[:4], P)
    x = np.concatenate([xs, [a, b, g]])
    pose = robot_pose(theta, P, x)
    # each link C_i D_i has the length l, and the chain ends at the wrist centre O_eS
    assert np.allclose(np.linalg.norm(pose.actuator_tips - pose.platform_vertices, axis=1),
                       P.l, atol=1e-9)
    assert np.allclose(pose.joints[-1], xs[:3], atol=1e-12)
    assert np.allclose(pose.platform[:3, 3], xs[:3])
    assert np.allclose(pose.tcp, tcp_pose(x, P))
    # the base vertices lie in the PM base plane, v below the wrist centre
    z = pose.pm_base[:3, 2]
    assert np.allclose((pose.base_vertices - xs[:3]) @ z, -P.v, atol=1e-12)
    assert np.allclose(pose.carriage, [0.0, 0.0, d1])
    seg = np.linalg.norm(np.diff(pose.joints, axis=0), axis=1)
    assert np.allclose(seg, [P.L2, P.L3, P.L4, P.L5])


def test_robot_pose_without_x_runs_the_wrist_forward_kinematics() -> None:
    lengths = pm_inverse([0.1, -0.05, 0.2], P)
    theta = [1.0, 0.2, 0.9, 0.4, *lengths]
    pose = robot_pose(theta, P)
    assert np.allclose(pose.x[4:], [0.1, -0.05, 0.2], atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-3, 3), min_size=6, max_size=6))
def test_segment_pose_maps_the_rod_onto_the_segment(v: list[float]) -> None:
    start, end = np.array(v[:3]), np.array(v[3:])
    pos, q, length = segment_pose(start, end)
    w, x, y, z = q
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    assert np.allclose(pos + r @ np.array([0.0, 0.0, length]), end, atol=1e-9)


@pytest.fixture
def cell() -> Any:
    c = FakeCell(users={"eve": ("secret", "engineer")})
    yield c
    c.close()


def _link(cell: FakeCell) -> CellLink:
    link = CellLink(fake_factory(cell))
    link.step()
    wait_for(lambda: link.connected, what="the first state")
    return link


def test_a_viewer_is_refused_every_motion_with_a_message(cell: FakeCell) -> None:
    session = Session(_link(cell), 1, local_pendant=False)
    with pytest.raises(Refused, match="jog refused: the viewer role may not do this"):
        session.require("jog", "operator", lease=True)
    with pytest.raises(Refused, match="needs the operator role, this browser has viewer; log "
                                      "in as an operator or engineer first"):
        session.take_control()
    assert session.require("E-STOP", "viewer") is not None


def test_a_logged_in_operator_still_needs_the_lease(cell: FakeCell) -> None:
    cell.users["op"] = ("pw", "operator")
    session = Session(_link(cell), 1, local_pendant=False)
    with pytest.raises(Refused, match="login as 'op' failed: wrong user or password"):
        session.login("op", "nope")
    assert session.login("op", "pw") == "operator"
    with pytest.raises(Refused, match="does not hold control"):
        session.require("jog", "operator", lease=True)
    with pytest.raises(Refused, match="needs engineer"):
        session.require("save point", "engineer")
    session.take_control()
    wait_for(session.holds_lease, what="the state to show the lease")
    assert isinstance(session.require("jog", "operator", lease=True), FakeAgebot)
    session.close()
    assert cell.holder is None


def test_local_pendant_gets_the_operator_role_only_without_users(cell: FakeCell) -> None:
    link = _link(cell)
    session = Session(link, 1, local_pendant=True)
    with pytest.raises(Refused, match="log in"):
        session.take_control()  # cell has a user: no anonymous control
    cell.users.clear()
    session.take_control()
    assert session.role == "operator"
    other = Session(link, 2, local_pendant=True)
    with pytest.raises(Refused, match="control is held by"):
        other.take_control()
    session.close()


class _Ctx:
    """Just what JogWorker uses of a panel context."""

    def __init__(self, session: Session) -> None:
        self.session = session
        self.notes: list[tuple[str, str]] = []

    def notify(self, title: str, body: str, color: str = "red", seconds: float = 6.0) -> None:
        self.notes.append((title, body))


def test_jog_worker_stops_when_hold_messages_stop(cell: FakeCell) -> None:
    from server.hmi.jog import JogWorker

    cell.users.clear()
    session = Session(_link(cell), 1)
    session.take_control()
    wait_for(session.holds_lease, what="the lease")
    assert session.control is not None
    session.control.enable()
    worker = JogWorker(_Ctx(session))  # type: ignore[arg-type]
    try:
        worker.hold("d1", 0.5, "ACS", None)
        wait_for(lambda: cell.jog is not None, what="the jog")
        # no more hold messages (a frozen tab): the HMI stops the jog itself
        wait_for(lambda: cell.jog is None and not worker.active, what="the watchdog stop")
        assert [c for _, c in worker.sent][-1] == "stop:hold timeout"
        assert not [e for e in cell.log if e[1] == "watchdog"]
        # a release queued right behind holds wins over them
        worker.hold("d1", 0.5, "ACS", None)
        worker.hold("d1", 0.5, "ACS", None)
        worker.release()
        wait_for(lambda: not worker.active and cell.jog is None, what="the stop")
    finally:
        worker.close()
        session.close()


def test_jog_worker_reports_a_refusal_once(cell: FakeCell) -> None:
    from server.hmi.jog import JogWorker

    session = Session(_link(cell), 1, local_pendant=False)
    ctx = _Ctx(session)
    worker = JogWorker(ctx)  # type: ignore[arg-type]
    try:
        for _ in range(5):
            worker.hold("d1", 0.5, "ACS", None)
            time.sleep(0.02)
        wait_for(lambda: ctx.notes, what="the refusal")
        time.sleep(0.1)
        assert len(ctx.notes) == 1 and "viewer role" in ctx.notes[0][1]
        assert not worker.active
    finally:
        worker.close()


def test_link_survives_a_cell_that_does_not_answer() -> None:
    calls = []

    def factory(name: str) -> Any:
        calls.append(name)
        raise ConnectionError("Unable to connect to tcp/127.0.0.1:1")

    link = CellLink(factory)
    stop = threading.Event()
    thread = threading.Thread(target=link.run, args=(stop,), daemon=True)
    thread.start()
    wait_for(lambda: len(calls) >= 2, timeout=5.0, what="a retry")
    stop.set()
    thread.join(timeout=3.0)
    assert not link.connected
    assert "cannot reach the cell router" in link.error
    html = status_html(None, link.error, "viewer", "h")
    assert "no connection to the controller" in html and "retrying" in html


def test_link_notices_a_silent_controller(cell: FakeCell) -> None:
    link = _link(cell)
    cell.alive = False
    wait_for(lambda: not link.connected, timeout=5.0, what="staleness")
    link.step()
    assert "no state publication" in link.error
    cell.alive = True
    wait_for(lambda: link.connected, timeout=5.0, what="recovery")


def test_history_keeps_a_window_in_order() -> None:
    h = History(capacity=100)
    for k in range(250):
        h.append({"t": k * 0.02, "joints": [k, 0, 0, 0, 0, 0, 0]})
    rows = h.window(1.0 + 1e-9)
    assert len(rows) == 51
    assert np.all(np.diff(rows[:, 0]) > 0)
    assert rows[-1, H_POS][0] == 249


def test_check_report_names_lines_and_cycle_times() -> None:
    html = check_html({"ok": False, "errors": [{"line": 7, "column": 3, "path": "steps[2].lin",
                                                "message": "speed = 5000 mm/s is over 1000"}],
                       "warnings": ["blend ignored"]}, "bad.yaml:")
    assert 'data-line="7"' in html and "line 7, column 3" in html
    assert "nothing was stored" in html and "blend ignored" in html
    assert "stored as version 3" in check_html({"ok": True, "errors": []}, stored=3)
    ok = check_html({"ok": True, "errors": [], "cycle_time_s": 91.25,
                     "chambers": {"washing": 40.0, "drying": 12.5}})
    assert "91.2 s" in ok or "91.3 s" in ok
    assert "washing 40.0 s" in ok and "drying 12.5 s" in ok


def test_tables_escape_and_show_units() -> None:
    html = points_html([{"name": "<p1>", "frame": "PCS", "pcs": "washing",
                         "values": [1, 2, 3, 90, 0, 0, 0]}])
    assert "&lt;p1&gt;" in html and "PCS washing" in html and "x 1.0 mm" in html
    assert "phi 90.0 deg" in html
    text = progress_text({"kind": "recipe", "recipe": "r", "step": 3, "steps": 9,
                          "chamber": "washing", "remaining_s": 12.0})
    assert text == "recipe r | step 4 of 9 | chamber washing | 12 s left"  # counted from 1
