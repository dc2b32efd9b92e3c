"""``agebot serve --secure``: user/password authentication and the default-deny ACL."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml
from cellproc import Cell

from server.bus import codecs, keys
from server.client import Agebot, AgebotApiError

USERS = {
    "controller": {"password": "ctl-secret-1", "role": "controller"},
    "drive": {"password": "drv-secret-1", "role": "drive"},
    "hmi": {"password": "hmi-secret-1", "role": "script"},
    "alice": {"password": "alice-secret", "role": "script"},
    "watcher": {"password": "watch-secret", "role": "readonly"},
}


@pytest.fixture(scope="module")
def cell(tmp_path_factory: pytest.TempPathFactory):
    data = tmp_path_factory.mktemp("secure")
    profile = data / "profile.yaml"
    profile.write_text(yaml.safe_dump({"users": USERS}))
    c = Cell(data, extra=["--secure", str(profile)],
             credentials={"user": "alice", "password": "alice-secret"})
    try:
        c.wait_ready(60.0).close()
        yield c
    finally:
        c.stop()


def test_serve_says_it_is_locked(cell: Cell) -> None:
    assert "with user/password authentication and ACL" in cell.log()
    # the controller stays the router's client: nothing bypasses the access control
    assert "link to the controller directly" not in cell.log()


def test_wrong_password_cannot_connect(cell: Cell) -> None:
    with pytest.raises(Exception):  # noqa: B017 - zenoh refuses the session itself
        robot = Agebot(connect=cell.endpoint, robot_id=cell.robot_id, user="alice",
                       password="not-her-password", timeout=2.0)
        robot.state()


def test_script_user_reads_state_but_its_drive_put_never_arrives(cell: Cell) -> None:
    with cell.client("alice-script") as robot:
        state = robot.state()
        assert state["drives"][0]["fault"] is None
        forged = codecs.encode_control(codecs.ControlMessage(
            seq=99, injection=codecs.Injection.OVERCURRENT))
        robot.session.put(keys.drive_control_key(cell.robot_id, "d1"), forged)
        time.sleep(0.5)
        assert robot.state()["drives"][0]["fault"] is None


def test_readonly_user_only_watches(cell: Cell) -> None:
    with cell.client("watcher", user="watcher", password="watch-secret", timeout=1.5) as robot:
        got: list[dict] = []
        sub = robot.subscribe_state(got.append)
        time.sleep(0.5)
        sub.close()
        assert got, "a read-only user may subscribe to the state"
        with pytest.raises(AgebotApiError, match="no reply"):
            robot.move_ptp([1000, 0, 90, 0, 63.6, 63.6, 63.6])
        with pytest.raises(AgebotApiError, match="no reply"):
            robot.acquire()


def test_profile_is_validated(tmp_path: Path) -> None:
    from server.bus.security import SecurityError, load_profile

    bad = tmp_path / "p.yaml"
    bad.write_text(yaml.safe_dump({"users": {"x": {"password": "short", "role": "script"}}}))
    with pytest.raises(SecurityError, match=r"users\.x\.password must be a string of 8"):
        load_profile(bad)
