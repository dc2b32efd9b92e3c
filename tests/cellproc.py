"""Start a real cell (``agebot serve`` as a child process) on a free loopback port for tests."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from agebot_core.checks.collision import robot_capsules
from agebot_core.params import RobotParams
from server.bus.zenoh_session import free_port
from server.client import Agebot, AgebotApiError

ROOT = Path(__file__).resolve().parents[1]


class Cell:
    """A running ``agebot serve`` and helpers to talk to it."""

    def __init__(self, data_dir: Path, *, headless: bool = True, virtual_time: bool = False,
                 robot_id: str = "test", extra: list[str] | None = None,
                 http_port: int | None = None, credentials: dict[str, str] | None = None,
                 connect: str | None = None, examples: bool = False) -> None:
        """``connect``: the endpoint of an external router (``serve --connect``: no embedded
        router); by default serve embeds one on a free port. ``examples``: the cell puts the
        example recipes in its store and checks them, as ``make run`` does (seconds of CPU
        at the start: off unless a test is about them)."""
        self.port = free_port() if connect is None else int(connect.rsplit(":", 1)[1])
        self.endpoint = connect or f"tcp/127.0.0.1:{self.port}"
        self.robot_id = robot_id
        self.virtual_time = virtual_time
        self.data_dir = data_dir
        self.credentials = credentials or {}
        self.users: dict[str, str] = {}
        """The users this helper added (name: password)."""
        self.local_pendant = connect is None and not any(
            a == "--secure" or a.startswith("tcp/0.0.0.0") for a in extra or [])
        """An open cell on loopback: without users, anonymous clients are operators."""
        self.http_port = http_port or free_port()
        argv = [sys.executable, "-m", "server.cli", "serve",
                "--connect" if connect else "--listen", self.endpoint,
                "--robot-id", robot_id, "--data-dir", str(data_dir),
                "--http-port", str(self.http_port)]
        if headless:
            argv.append("--headless")
        if virtual_time:
            argv.append("--virtual-time")
        if not examples:
            argv.append("--no-examples")
        argv += extra or []
        self.log_path = data_dir / "serve.log"
        data_dir.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen(argv, cwd=ROOT, stdout=self._log, stderr=subprocess.STDOUT,
                                        start_new_session=True)

    def client(self, name: str = "test-script", **kwargs: Any) -> Agebot:
        options = {**self.credentials, **kwargs}
        return Agebot(connect=self.endpoint, robot_id=self.robot_id, name=name, **options)

    def wait_ready(self, timeout: float = 30.0) -> Agebot:
        """Wait until the controller answers, all seven drives report and the loop has run
        :data:`SETTLE_S`; return a client."""
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"serve exited with {self.process.returncode}:\n{self.log()}")
            try:
                robot = self.client(timeout=1.0)
            except Exception as exc:  # router not up yet
                last = exc
                time.sleep(0.2)
                continue
            try:
                state = robot.state()
                if all(d["alive"] and d["state"] != "no actual" for d in state["drives"]) \
                        and (self.virtual_time or state["t"] >= SETTLE_S):
                    robot.timeout = 10.0
                    return robot
            except AgebotApiError as exc:
                last = exc
            robot.close()
            time.sleep(0.2)
        raise TimeoutError(f"cell not ready after {timeout} s ({last}):\n{self.log()}")

    def add_user(self, name: str, role: str, password: str) -> None:
        """Add a user as an admin does on the cell's host: ``agebot users add``."""
        add_user(self.data_dir, name, role, password)
        self.users[name] = password

    def login(self, role: str, name: str | None = None) -> Agebot:
        """A client logged in with ``role`` (its user ``test-<role>`` added on first use).

        Once a cell has users it is no local pendant any more: anonymous clients are viewers.
        """
        user = f"test-{role}"
        if user not in self.users:
            self.add_user(user, role, f"{user}-password")
        robot = self.client(name or user)
        robot.login(user, self.users[user])
        return robot

    def engineer(self, name: str = "test-engineer") -> Agebot:
        """A client logged in as an engineer."""
        return self.login("engineer", name)

    def operator(self, name: str, role: str = "operator") -> Agebot:
        """A client that holds the control lease, with the cell reset and enabled: anonymous
        on a local pendant cell, logged in with ``role`` once the cell has users (or when the
        role is above operator, or the cell is no local pendant)."""
        anonymous = role == "operator" and not self.users and self.local_pendant
        robot = self.client(name) if anonymous else self.login(role, name)
        robot.acquire()
        if robot.state()["state"] in ("estop", "error_stop"):
            robot.reset()
        if robot.state()["state"] == "disabled":
            robot.enable()
        return robot

    def drive_pid(self, axis: str) -> int:
        """Pid of this cell's drive process of ``axis``."""
        return self._pid(f"server.cli drive .*{self.endpoint}.* --axis {axis} ")

    def controller_pid(self) -> int:
        """Pid of this cell's controller process."""
        return self._pid(f"server.cli controller .*{self.endpoint}")

    def _pid(self, pattern: str) -> int:
        out = subprocess.run(["pgrep", "-f", pattern], capture_output=True,
                             text=True).stdout.split()
        if not out:
            raise LookupError(f"no process matches {pattern!r}")
        return int(out[0])

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")[-6000:]

    def stop(self) -> None:
        """SIGTERM the whole process group, then SIGKILL what is left."""
        if self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGTERM)
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.process.wait(15)
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait()
        self._log.close()


def add_user(data_dir: Path, name: str, role: str, password: str) -> None:
    """``agebot users add NAME --role ROLE`` on the store in ``data_dir``, the password on
    stdin, as an admin adds a user on the cell's host."""
    users = [sys.executable, "-m", "server.cli", "users", "--data-dir", str(data_dir)]
    added = subprocess.run([*users, "add", name, "--role", role], input=password + "\n",
                           text=True, capture_output=True, cwd=ROOT)
    if added.returncode != 0 and "already exists" in added.stderr:  # a restarted cell's store
        added = subprocess.run([*users, "passwd", name], input=password + "\n", text=True,
                               capture_output=True, cwd=ROOT)
    if added.returncode != 0:
        raise RuntimeError(f"agebot users add {name}: {added.stderr}")


def running_cell(data_dir: Path, ready_timeout: float = 60.0) -> Iterator[Cell]:
    """A cell that is up for as long as the caller iterates (``yield from`` in a fixture)."""
    cell = Cell(data_dir)
    try:
        cell.wait_ready(ready_timeout).close()
        yield cell
    finally:
        cell.stop()


CLEAR_POSE = (600.0, 0.0, 60.0, 30.0, 63.639, 63.639, 63.639)
"""Joints [mm, deg] with the wrist 0.4 m over the chambers: a d1 jog runs the whole belt clear
of every wall, the gripper and its part too."""
SETTLE_S = 2.0
"""Controller time [s] a test cell runs before its tests start: in its first second nine
processes still warm up on two cores (a jog at 0.7 s saw a 90 ms stall in a fresh clone)."""


def operating(cell: Cell, name: str, role: str = "operator") -> Iterator[Agebot]:
    """An operator client of ``cell`` (see :meth:`Cell.operator`), closed afterwards."""
    robot = cell.operator(name, role)
    try:
        yield robot
    finally:
        # a test that failed mid-move leaves the next one a robot at rest, not "moving"
        try:
            if robot.state()["state"] in ("moving", "stopping"):
                robot.stop()
                wait_for(lambda: robot.state()["state"] not in ("moving", "stopping"), 10.0)
        except AgebotApiError:
            pass  # the cell may be gone (a crash test); its own fixture reports that
        finally:
            robot.close()


def wait_for(predicate: Callable[[], bool], timeout: float, period: float = 0.02) -> bool:
    """Poll ``predicate`` until true or ``timeout`` [s]."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


def trace_array(csv_text: str) -> tuple[list[str], np.ndarray]:
    """The header and the rows of a trace CSV (``trace/csv`` or a run's trace file)."""
    header = csv_text.splitlines()[0].split(",")
    return header, np.loadtxt(io.StringIO(csv_text), delimiter=",", skiprows=1)


def fastest_point(positions: np.ndarray, t: np.ndarray, params: RobotParams) -> float:
    """The fastest any capsule end of the robot (links, wrist, gripper tip, part) moved between
    neighbouring poses ``positions`` (n, 7) [m, rad] taken at times ``t`` (n,) [s] [m/s]."""
    a, b = robot_capsules(positions, params)
    ends = np.concatenate([a, b], axis=1)
    step = np.linalg.norm(np.diff(ends, axis=0), axis=-1).max(axis=1)
    return float((step / np.diff(t)).max())
