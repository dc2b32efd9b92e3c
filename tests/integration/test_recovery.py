"""kill -9 of ``agebot serve``: nothing acknowledged is lost, nothing stale is left behind."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import time
from pathlib import Path

from cellproc import Cell, wait_for


def _cell_processes(endpoint: str) -> list[str]:
    """Command lines of the processes of the cell on ``endpoint`` still alive."""
    out = subprocess.run(["pgrep", "-af", f"server.cli .*{endpoint}"], capture_output=True,
                         text=True).stdout
    return [line for line in out.splitlines() if line.strip()]


def test_kill_9_of_serve_keeps_the_data_and_leaves_no_stale_process(tmp_path: Path) -> None:
    data = tmp_path / "data"
    first = Cell(data)
    try:
        first.wait_ready(60.0).close()
        robot = first.engineer()
        robot.acquire()
        robot.enable()
        robot.set_mode("t1")  # jogging is a T1 function
        robot.jog_step("d1", 20.0)
        saved = robot.save_point("kept_after_crash", frame="ACS")["point"]
        robot.close()
        os.kill(first.process.pid, signal.SIGKILL)  # serve alone: its children are not told
        first.process.wait()
        # the controller sees its supervisor gone, the drives see the controller gone
        assert wait_for(lambda: not _cell_processes(first.endpoint), 15.0), \
            _cell_processes(first.endpoint)
    finally:
        first.stop()
    with sqlite3.connect(data / "agebot.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    second = Cell(data)
    try:
        robot = second.wait_ready(60.0)
        state = robot.state()
        assert state["state"] == "disabled"  # never moving (or even powered) on its own
        time.sleep(0.5)
        assert max(abs(v) for v in robot.state()["joint_velocities"]) < 1e-6
        points = {p["name"]: p for p in robot.list_points()}
        assert points["kept_after_crash"]["values"] == saved["values"]
        robot.close()
    finally:
        second.stop()
