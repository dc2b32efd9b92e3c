"""How scripts reach the controller: directly on an open loopback cell, else through the router.

A router does not forward between two Zenoh peers, so the controller is a peer (linked to the
scripts of its host directly) only where nothing off the host can reach the cell; these tests
run real cells and check both ways, with our client and with a plain Zenoh session of the
kind a script in another language opens (peer mode is Zenoh's default).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from cellproc import Cell

from server.bus import keys
from server.bus.zenoh_session import free_port, open_session
from server.client import Agebot, AgebotApiError


def _links(robot: Agebot) -> list[str]:
    """What the client's session is linked to (``router``, ``peer``), sorted."""
    return sorted(str(t.whatami) for t in robot.session.info.transports())


def _state_by_plain_zenoh(cell: Cell, mode: str) -> dict:
    """``api/state`` from a bare Zenoh session in ``mode`` (no AGEBOT client)."""
    session = open_session(mode, connect=[cell.endpoint])  # type: ignore[arg-type]
    try:
        for _ in range(100):  # a new peer's routes come with its links (a few ms)
            for reply in session.get(keys.api_key(cell.robot_id, "state"), timeout=2.0):
                return dict(json.loads(reply.ok.payload.to_bytes()))
            time.sleep(0.01)  # no route yet: the get ended at once
        raise AssertionError(f"no reply to a {mode}'s api/state")
    finally:
        session.close()


def test_an_open_loopback_cell_links_scripts_to_the_controller_directly(tmp_path: Path) -> None:
    cell = Cell(tmp_path)
    try:
        robot = cell.wait_ready(90.0)
        assert "scripts on this host link to the controller directly" in cell.log()
        fresh = cell.client("fresh")  # its first call needs no retry loop of the caller's
        assert fresh.state()["state"] == "disabled"
        # linked to the router and to one peer, the controller (headless: no HMI)
        assert _links(fresh) == ["peer", "router"]
        fresh.acquire()
        assert fresh.call("control/status")["holder"] == "fresh"
        fresh.close()
        for mode in ("peer", "client"):
            assert _state_by_plain_zenoh(cell, mode)["ok"] is True
        # no controller serves robot 'nobody': no token, so a client of the router, which
        # says there is no reply
        lonely = Agebot(connect=cell.endpoint, robot_id="nobody", timeout=0.5)
        assert _links(lonely) == ["router"]  # a peer would have linked to the controller too
        with pytest.raises(AgebotApiError, match=r"no reply from robot 'nobody' within 0\.5 s"):
            lonely.state()
        lonely.close()
        robot.close()
    finally:
        cell.stop()


def test_a_cell_reachable_off_this_host_keeps_the_controller_behind_the_router(
        tmp_path: Path) -> None:
    # the router also listens on every interface: a peer on another host could not link to a
    # controller on loopback, so the controller stays a client of the router
    cell = Cell(tmp_path, extra=["--listen", f"tcp/0.0.0.0:{free_port('0.0.0.0')}"])
    try:
        robot = cell.wait_ready(90.0)
        assert "link to the controller directly" not in cell.log()
        assert _links(robot) == ["router"]  # no peer to link to
        assert robot.state()["drives"][0]["alive"] is True
        for mode in ("peer", "client"):
            assert _state_by_plain_zenoh(cell, mode)["state"]["robot_id"] == cell.robot_id
        robot.close()
    finally:
        cell.stop()
