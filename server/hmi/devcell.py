"""A headless cell (``agebot serve --headless``) in a subprocess, for HMI tests and benchmarks.

It listens on an explicit loopback endpoint (multicast scouting is off in every AGEBOT
session), keeps its store in a given data folder and is always stopped by :meth:`stop`.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

from server.bus.zenoh_session import free_port

START_TIMEOUT_S = 60.0
"""How long the cell may take to publish its first state [s]."""


class DevCell:
    """``agebot serve --headless`` on ``tcp/127.0.0.1:<free port>``.

    Args:
        data_dir: store folder of the cell (points, recipes, users).
        log_path: file that receives the cell's stdout and stderr.
        robot_id: the robot's namespace.
        endpoint: Zenoh endpoint to listen on (default: a free loopback port); give the old
            one to restart a cell where its clients expect it.
        extra: further ``agebot serve`` options.
        examples: put the example recipes in the store and check them, as ``make run`` does
            (seconds of CPU at the start; off by default, for a quiet start).
    """

    def __init__(self, data_dir: Path, log_path: Path, robot_id: str = "agebot1",
                 endpoint: str | None = None, extra: list[str] | None = None,
                 examples: bool = False) -> None:
        self.data_dir = Path(data_dir)
        self.log_path = Path(log_path)
        self.robot_id = robot_id
        self.endpoint = endpoint or f"tcp/127.0.0.1:{free_port()}"
        self.extra = list(extra or []) + ([] if examples else ["--no-examples"])
        self.process: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    def start(self, timeout: float = START_TIMEOUT_S) -> DevCell:
        """Start the cell and wait until the controller answers and all seven drives report.

        Raises:
            RuntimeError: with the tail of the cell's log if it does not come up.
        """
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        argv = [sys.executable, "-m", "server.cli", "serve", "--headless", "--listen",
                self.endpoint, "--robot-id", self.robot_id, "--data-dir", str(self.data_dir),
                *self.extra]
        self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self._log,
                                        stderr=subprocess.STDOUT, start_new_session=True,
                                        env={**os.environ, "PYTHONUNBUFFERED": "1"})
        deadline = time.monotonic() + timeout
        from server.client import Agebot

        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                break
            try:
                with Agebot(connect=self.endpoint, robot_id=self.robot_id, name="devcell-probe",
                            timeout=1.0) as probe:
                    drives = probe.state().get("drives") or []
                if len(drives) == 7 and all(d.get("alive") and d.get("state") != "no actual"
                                            for d in drives):
                    return self
            except Exception:
                pass
            time.sleep(0.3)
        self.stop()
        raise RuntimeError(f"agebot serve --headless did not come up on {self.endpoint}:\n"
                           f"{self.log_tail()}")

    def log_tail(self, chars: int = 4000) -> str:
        """The end of the cell's log."""
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return "(no log)"

    def client(self, name: str = "test") -> Any:
        """A new API client on this cell."""
        from server.client import Agebot

        return Agebot(connect=self.endpoint, robot_id=self.robot_id, name=name, timeout=5.0)

    def stop(self) -> None:
        """Stop the cell (SIGTERM to its process group, SIGKILL after 10 s)."""
        proc, self.process = self.process, None
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5.0)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> DevCell:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class DevHmi:
    """``agebot hmi`` (the HMI process) on a free loopback port, in front of ``cell``.

    Args:
        cell: the running cell it connects to.
        log_path: file that receives the HMI's output.
        env: extra environment variables of the HMI process.
    """

    def __init__(self, cell: DevCell, log_path: Path, env: dict[str, str] | None = None) -> None:
        self.cell = cell
        self.log_path = Path(log_path)
        self.env = dict(env or {})
        self.port = free_port()
        self.process: subprocess.Popen[bytes] | None = None
        self._log: IO[bytes] | None = None

    @property
    def url(self) -> str:
        """Where the browser opens the HMI."""
        return f"http://127.0.0.1:{self.port}"

    def start(self, timeout: float = START_TIMEOUT_S) -> DevHmi:
        """Start the HMI process and wait until it serves HTTP.

        Raises:
            RuntimeError: with the tail of the HMI's log if it does not come up.
        """
        import urllib.request

        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        argv = [sys.executable, "-m", "server.cli", "hmi", "--connect", self.cell.endpoint,
                "--robot-id", self.cell.robot_id, "--http-port", str(self.port)]
        self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self._log,
                                        stderr=subprocess.STDOUT, start_new_session=True,
                                        env={**os.environ, **self.env})
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.process.poll() is None:
            try:
                with urllib.request.urlopen(self.url, timeout=1.0) as reply:
                    if reply.status == 200:
                        return self
            except OSError:
                time.sleep(0.3)
        self.stop()
        tail = self.log_path.read_text(errors="replace")[-3000:]
        raise RuntimeError(f"agebot hmi did not come up on {self.url}:\n{tail}")

    def stop(self) -> None:
        """Stop the HMI process."""
        proc, self.process = self.process, None
        if proc is not None and proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5.0)
        if self._log is not None:
            self._log.close()
            self._log = None

    def __enter__(self) -> DevHmi:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def niced_executable(executable: str, niceness: int = 10) -> str:
    """Path of a wrapper that runs ``executable`` at a lower CPU priority, for good.

    The tests and the benchmark run a software-rendered chromium next to the cell on a small
    machine. Chromium raises its GPU process (where the software renderer runs) to nice -8 when
    it may (as root), and would then starve the drive processes, which miss their setpoints.
    The wrapper starts it at ``nice`` ``niceness`` and, with ``setpriv``, without the
    capability to raise any priority again.
    """
    import shutil
    import tempfile

    nice = shutil.which("nice")
    if nice is None:
        return executable
    command = f'"{nice}" -n {int(niceness)} "{executable}" "$@"'
    setpriv = shutil.which("setpriv")
    if setpriv is not None and os.geteuid() == 0:
        command = f'"{setpriv}" --inh-caps=-sys_nice --bounding-set=-sys_nice {command}'
    folder = Path(tempfile.gettempdir()) / f"agebot-niced-{os.getuid()}"
    folder.mkdir(exist_ok=True)
    wrapper = folder / f"{Path(executable).name}-nice{niceness}"
    text = f"#!/bin/sh\nexec {command}\n"
    if not wrapper.exists() or wrapper.read_text() != text:
        tmp = wrapper.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.chmod(0o755)
        tmp.replace(wrapper)
    return str(wrapper)
