"""kill -9 of the whole ``agebot serve`` process group in the middle of writes.

(a) during a burst of ``points/save`` from three threads, (b) during the upload (the check) of
a real example recipe. A new ``agebot serve`` on the same data dir must then show every write
whose ``ok`` reply came before the kill, exactly as it was sent, nothing half-written,
``PRAGMA integrity_check`` = ``ok``, the robot ``disabled``; and no process of the killed cell
(its controller, drives, check worker) may be left.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cellproc import ROOT, Cell, wait_for

from server.client import Agebot, AgebotApiError

BURST_THREADS = 3
ACKS_BEFORE_KILL = 40
UPLOAD_TIMEOUT_S = 600.0
"""A check of a real recipe takes tens of seconds, more on a busy machine [s]."""


# -- processes --------------------------------------------------------------------------------
def _stat(pid: int) -> tuple[str, int] | None:
    """``(state, ppid)`` of ``pid``, or None if it does not exist."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = raw.rsplit(")", 1)[1].split()
    return fields[0], int(fields[1])


def _cmdline(pid: int) -> str:
    with contextlib.suppress(FileNotFoundError, ProcessLookupError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return ""


def process_tree(root: int) -> dict[int, str]:
    """``pid -> command line`` of ``root`` and all its descendants (any session)."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None:
                parents[int(entry.name)] = stat[1]
    tree, todo = {root}, [root]
    while todo:
        pid = todo.pop()
        for child, parent in parents.items():
            if parent == pid and child not in tree:
                tree.add(child)
                todo.append(child)
    return {pid: _cmdline(pid) for pid in tree}


def still_running(tree: dict[int, str]) -> dict[int, str]:
    """The processes of ``tree`` that still run (same pid and command line, not a zombie)."""
    alive = {}
    for pid, cmdline in tree.items():
        stat = _stat(pid)
        if stat is not None and stat[0] != "Z" and _cmdline(pid) == cmdline:
            alive[pid] = cmdline
    return alive


def kill_cell(cell: Cell) -> dict[int, str]:
    """SIGKILL serve's whole process group (router, controller, drives); return the tree."""
    tree = process_tree(cell.process.pid)
    assert len(tree) >= 9, f"cell not complete before the kill: {tree}"
    os.killpg(cell.process.pid, signal.SIGKILL)
    cell.process.wait(30)
    return tree


def assert_nothing_left(tree: dict[int, str]) -> None:
    """Every process of the killed cell is gone (processes outside the group must notice)."""
    assert wait_for(lambda: not still_running(tree), 30.0, period=0.2), \
        f"stale processes of the killed cell: {still_running(tree)}"


def integrity(data: Path) -> str:
    with contextlib.closing(sqlite3.connect(data / "agebot.sqlite3")) as db:
        return str(db.execute("PRAGMA integrity_check").fetchone()[0])


def restarted(tree: dict[int, str], data: Path) -> tuple[Cell, Agebot]:
    """After the kill: nothing of the killed cell is left and the store is intact; then a new
    serve on ``data``, ready, which must come up disabled and standing still."""
    assert_nothing_left(tree)
    assert integrity(data) == "ok"
    cell = Cell(data)
    robot = cell.wait_ready(120.0)
    robot.timeout = 30.0
    state = robot.state()
    assert state["state"] == "disabled", state["state"]
    assert not state["enabled"]
    return cell, robot


# -- (a) a burst of point saves ---------------------------------------------------------------
def burst_values(thread: int, i: int) -> list[float]:
    """Distinct values within the joint limits (mm, deg)."""
    return [100.0 + i + 0.25 * thread, (i % 200) * 0.5 - 50.0, 90.0 - thread, 0.5 * thread,
            60.0 + (i % 10), 61.0, 62.5]


@dataclass
class Burst:
    """What the saving threads sent and what the cell acknowledged."""

    sent: dict[str, list[float]] = field(default_factory=dict)
    acked: dict[str, list[float]] = field(default_factory=dict)
    hot_sent: list[int] = field(default_factory=list)
    """Versions of the point ``hot`` (saved over and over by thread 0) in the order sent."""
    hot_acked: list[int] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    stop: threading.Event = field(default_factory=threading.Event)
    enough: threading.Event = field(default_factory=threading.Event)

    def save(self, robot: Agebot, name: str, values: list[float]) -> bool:
        try:
            robot.call("points/save", name=name, frame="ACS", values=values)
        except AgebotApiError:
            return False
        return True

    def run(self, robot: Agebot, thread: int) -> None:
        i = 0
        while not self.stop.is_set():
            name, values = f"burst{thread}_{i}", burst_values(thread, i)
            with self.lock:
                self.sent[name] = values
            if not self.save(robot, name, values):
                return
            with self.lock:
                self.acked[name] = values
                if len(self.acked) >= ACKS_BEFORE_KILL:
                    self.enough.set()
            if thread == 0:
                with self.lock:
                    self.hot_sent.append(i)
                if not self.save(robot, "hot", burst_values(9, i)):
                    return
                with self.lock:
                    self.hot_acked.append(i)
            i += 1


def test_kill_9_during_a_burst_of_point_saves_keeps_every_acknowledged_one(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    burst = Burst()
    first = Cell(data)
    tree: dict[int, str] = {}
    threads: list[threading.Thread] = []
    clients: list[Agebot] = []
    try:
        first.wait_ready(120.0).close()
        clients = [first.login("engineer", f"saver{k}") for k in range(BURST_THREADS)]
        for c in clients:
            c.timeout = 10.0
        threads = [threading.Thread(target=burst.run, args=(c, k), daemon=True)
                   for k, c in enumerate(clients)]
        for t in threads:
            t.start()
        assert burst.enough.wait(120.0), f"only {len(burst.acked)} saves acknowledged"
        time.sleep(random.Random(8).uniform(0.0, 0.05))
        with burst.lock:  # what was acknowledged before the kill
            acked, hot_acked = dict(burst.acked), list(burst.hot_acked)
        tree = kill_cell(first)
        burst.stop.set()
        for t in threads:
            t.join(30.0)
        with burst.lock:
            sent, hot_sent = dict(burst.sent), list(burst.hot_sent)
    finally:
        burst.stop.set()
        for c in clients:
            with contextlib.suppress(Exception):
                c.session.close()
        first.stop()
    second, robot = restarted(tree, data)
    try:
        points = {p["name"]: p for p in robot.list_points()}
        for name, values in acked.items():
            assert name in points, f"acknowledged {name} lost"
            assert points[name]["values"] == values, points[name]
            assert points[name]["frame"] == "ACS"
        for name, point in points.items():
            if name == "hot":
                continue
            assert name in sent, f"{name} was never sent"
            assert point["values"] == sent[name], f"{name} half-written: {point}"
        hot = points["hot"]["values"]
        # the last acknowledged version of hot, or one sent after it whose reply was lost
        newest = hot_acked[-1] if hot_acked else -1
        allowed = [burst_values(9, i) for i in hot_sent if i >= newest]
        assert hot in allowed, f"hot = {hot}, acknowledged up to version {newest}"
        assert len(acked) >= ACKS_BEFORE_KILL
    finally:
        robot.close()
        second.stop()


# -- (b) a recipe upload ----------------------------------------------------------------------
def test_kill_9_during_a_recipe_upload_keeps_the_acknowledged_version_only(
        tmp_path: Path) -> None:
    data = tmp_path / "data"
    first_text = (ROOT / "recipes" / "rinse-dry.yaml").read_text()
    second_text = first_text.replace("description: >-", "description: >-\n  Second version.",
                                     1)
    assert second_text != first_text
    first = Cell(data)
    tree: dict[int, str] = {}
    upload: dict[str, Any] = {}
    robot: Agebot | None = None
    try:
        first.wait_ready(120.0).close()
        robot = first.engineer()
        robot.timeout = 30.0
        point = robot.save_point("kept", frame="ACS",
                                 values=[200.0, 10.0, 80.0, 5.0, 63.6, 63.6, 63.6])["point"]
        v1 = robot.upload_recipe(first_text, timeout=UPLOAD_TIMEOUT_S)
        assert v1["version"] == 1 and v1["check"]["ok"], v1["check"]

        def send() -> None:
            try:
                upload["reply"] = robot.upload_recipe(second_text, timeout=UPLOAD_TIMEOUT_S)
            except AgebotApiError as exc:
                upload["error"] = str(exc)

        before = _outside_group_ticks(first)
        sender = threading.Thread(target=send, daemon=True)
        sender.start()
        # the upload is in its check: the cell's check worker (its own session) burns CPU
        assert wait_for(lambda: _checking(first, before), 60.0, period=0.1), "no check seen"
        time.sleep(1.0)
        acked_second = "reply" in upload
        tree = kill_cell(first)
        sender.join(60.0)
    finally:
        if robot is not None:
            with contextlib.suppress(Exception):
                robot.session.close()
        first.stop()
    second, robot = restarted(tree, data)
    try:
        stored = robot.call("recipes/get", name="rinse-dry")["recipe"]
        if acked_second:
            assert stored["version"] == 2 and stored["text"] == second_text
        else:
            # the version whose reply never came is there entirely or not at all
            assert (stored["version"], stored["text"]) in ((1, first_text), (2, second_text)), \
                stored["version"]
        assert stored["check"]["ok"]
        names = [r["name"] for r in robot.list_recipes()]
        assert names == ["rinse-dry"], names
        assert robot.get_point("kept")["values"] == point["values"]
        assert robot.state()["state"] == "disabled"
    finally:
        robot.close()
        second.stop()


def _outside_group_ticks(cell: Cell) -> dict[int, int]:
    """CPU ticks of the cell's processes outside serve's process group (the check worker)."""
    group = os.getpgid(cell.process.pid)
    ticks = {}
    for pid in process_tree(cell.process.pid):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if os.getpgid(pid) != group:
                ticks[pid] = _cpu_ticks(pid)
    return ticks


def _checking(cell: Cell, before: dict[int, int]) -> bool:
    """True once a process outside serve's group used 0.3 s of CPU more than ``before``."""
    now = _outside_group_ticks(cell)
    return any(t - before.get(pid, 0) > 30 for pid, t in now.items())


def _cpu_ticks(pid: int) -> int:
    """User + system CPU time of ``pid`` in clock ticks."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return 0
    return int(fields[11]) + int(fields[12])
