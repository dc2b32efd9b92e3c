"""``agebot serve``: the whole cell on one machine, supervised.

Processes (docs/architecture.md): this supervisor hosts the embedded Zenoh router; it starts the
controller process (controller, Zenoh API, store), seven drive processes and the HMI process,
all linked only through Zenoh. A drive that dies is reported and can be restarted on request
(``agebot/<id>/supervisor/restart``), never silently respawned. Ctrl-C or SIGTERM stops every
child, then the router.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from agebot_core.params import AXIS_NAMES
from agebot_core.units import joints_to_display
from server.bus import keys
from server.bus.config import load_robot_config
from server.bus.realtime import (
    hold_cpu_wakeup_latency,
    leave_realtime_class,
    quiet_gc,
    realtime_zenoh_threads,
)
from server.bus.security import acl_config, credentials_for, load_profile, write_dictionary
from server.bus.zenoh_session import (
    DEFAULT_ENDPOINT,
    DIRECT_LINK_ENDPOINT,
    is_loopback,
    open_session,
)
from server.cli.lifetime import SUPERVISOR_ENV
from server.controller.trace import add_trace_arguments


def add_cell_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``serve`` and the processes it starts."""
    parser.add_argument("--robot-id", default="agebot1",
                        help="namespace agebot/<id> (default %(default)s)")
    parser.add_argument("--config", default=None, help="robot config YAML (default: packaged)")
    parser.add_argument("--cell", default=None, help="cell config YAML (default: packaged)")
    parser.add_argument("--virtual-time", action="store_true",
                        help="lockstep simulation in virtual time instead of the 2 kHz "
                        "real-time loop")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="agebot serve", description="Start the AGEBOT cell: "
                                     "Zenoh router, controller, seven drives, HMI.")
    add_cell_arguments(parser)
    parser.add_argument("--listen", action="append", default=None,
                        help=f"endpoint of the embedded router (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--connect", action="append", default=None,
                        help="use existing routers instead of embedding one")
    parser.add_argument("--data-dir", default="data", help="store folder (default ./%(default)s)")
    add_trace_arguments(parser)
    parser.add_argument("--headless", action="store_true", help="no HMI")
    parser.add_argument("--host", default="127.0.0.1", help="HMI address (default loopback)")
    parser.add_argument("--http-port", type=int, default=8080, help="HMI port (default 8080)")
    parser.add_argument("--secure", default=None, metavar="CONFIG",
                        help="security profile (users, passwords, ACL) as YAML")
    parser.add_argument("--no-examples", action="store_true",
                        help="do not put the example recipes (recipes/*.yaml) in the store")
    parser.add_argument("--no-drives", action="store_true", help=argparse.SUPPRESS)
    return parser


@dataclass
class Child:
    """One supervised process."""

    name: str
    argv: list[str]
    process: subprocess.Popen[bytes] | None = None
    exits: list[int] = field(default_factory=list)

    def start(self) -> None:
        # tiny matrices: threaded BLAS only costs CPU (about 20 % here)
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
               SUPERVISOR_ENV: str(os.getpid())}
        self.process = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, env=env)

    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None


class Supervisor:
    """Starts, watches and stops the cell's processes."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.stop_event = threading.Event()
        self.router: zenoh.Session | None = None
        self.session: zenoh.Session | None = None
        self.children: dict[str, Child] = {}
        self.lock = threading.Lock()
        self._dictionary: Path | None = None
        self._restarts: zenoh.Queryable[zenoh.Handler[zenoh.Query]] | None = None

    def endpoints(self) -> list[str]:
        return list(self.args.connect or self.args.listen or [DEFAULT_ENDPOINT])

    def local_cell(self) -> bool:
        """Whether this is an open cell whose embedded router only listens on loopback: then
        scripts on this host may link to the controller directly (a router does not forward
        between peers, so a peer elsewhere could not reach a controller that is a peer on
        loopback), and the cell is a local pendant (docs/security.md)."""
        a = self.args
        return not a.secure and not a.connect and all(map(is_loopback, self.endpoints()))

    def _child_argv(self, command: str, *extra: str) -> list[str]:
        a = self.args
        argv = [sys.executable, "-m", "server.cli", command, "--robot-id", a.robot_id]
        for endpoint in self.endpoints():
            argv += ["--connect", endpoint]
        if a.config:
            argv += ["--config", a.config]
        if a.virtual_time and command in ("controller", "drive"):
            argv.append("--virtual-time")
        if a.secure:
            argv += ["--secure", a.secure]
        return argv + list(extra)

    def _open_sessions(self, secure: Any, credentials: dict[str, Any]) -> None:
        """The embedded router (unless ``--connect``) and serve's own client session."""
        a = self.args
        if not a.connect:
            router_options: dict[str, Any] = {}
            if secure:
                self._dictionary = write_dictionary(secure)
                router_options = {"dictionary_file": self._dictionary,
                                  "extra": {"access_control": acl_config(secure)},
                                  **credentials}
            self.router = open_session("router", listen=self.endpoints(), **router_options)
            note = "with user/password authentication and ACL" if secure else \
                "OPEN: no authentication (loopback default; use --secure to lock it)"
            if self.local_cell():
                note += "; scripts on this host link to the controller directly"
            print(f"agebot: Zenoh router on {', '.join(self.endpoints())}, {note}", flush=True)
        self.session = open_session("client", connect=self.endpoints(), **credentials)
        # a channel, served by a thread of its own in CFS: a restart starts a process (tens of
        # ms) that routing must not wait for, and that must not inherit Zenoh's SCHED_RR
        self._restarts = self.session.declare_queryable(
            keys.supervisor_key(a.robot_id, "restart"))
        threading.Thread(target=self._serve_restarts, name="restarts", daemon=True).start()

    def start(self) -> None:
        a = self.args
        secure = load_profile(Path(a.secure)) if a.secure else None
        credentials: dict[str, Any] = credentials_for(secure, "controller") if secure else {}
        latency = hold_cpu_wakeup_latency()  # for the cell's lifetime (see realtime)
        with realtime_zenoh_threads(30, enabled=not a.virtual_time):  # the router: every message
            self._open_sessions(secure, credentials)
        extra = ["--data-dir", a.data_dir, "--trace-keep-runs", str(a.trace_keep_runs),
                 "--trace-budget-mb", repr(a.trace_budget_mb)]
        if a.cell:
            extra += ["--cell", a.cell]
        if self.local_cell():
            extra += ["--direct-link", DIRECT_LINK_ENDPOINT, "--local-pendant"]
        if a.no_examples:
            extra.append("--no-examples")
        self.children["controller"] = Child("controller", self._child_argv("controller", *extra))
        if not a.no_drives:
            params, _ = load_robot_config(a.config)
            home = joints_to_display(np.array(params.home))
            for i, axis in enumerate(AXIS_NAMES):
                self.children[axis] = Child(axis, self._child_argv(
                    "drive", "--axis", axis, "--position", repr(float(home[i]))))
        if not a.headless:
            hmi_extra = ["--host", a.host, "--http-port", str(a.http_port)]
            if a.cell:
                hmi_extra += ["--cell", a.cell]
            self.children["hmi"] = Child("hmi", self._child_argv("hmi", *hmi_extra))
        for child in self.children.values():
            child.start()
        quiet_gc()
        if not a.headless:
            print(f"agebot: HMI on http://{a.host}:{a.http_port}", flush=True)
        print(f"agebot: {latency}", flush=True)
        print(f"agebot: robot {a.robot_id!r} serving ({'virtual' if a.virtual_time else 'real'} "
              "time); Ctrl-C stops the cell", flush=True)

    def _serve_restarts(self) -> None:
        """Answer ``supervisor/restart`` queries until the session closes (own thread, CFS)."""
        leave_realtime_class()
        assert self._restarts is not None
        while not self.stop_event.is_set():
            try:
                query = self._restarts.recv()
            except zenoh.ZError:  # undeclared: the cell stops
                return
            self._on_restart(query)
            del query  # the reply is final (and leaves a consolidating get) once it is dropped

    def _on_restart(self, query: zenoh.Query) -> None:
        try:
            request = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            axis = request.get("axis")
            if axis not in AXIS_NAMES:
                raise ValueError(f"axis = {axis!r} is not one of {' '.join(AXIS_NAMES)}")
            with self.lock:
                child = self.children.get(axis)
                if child is None:
                    raise ValueError(f"axis {axis} has no drive process in this cell")
                if child.alive():
                    raise ValueError(f"drive {axis} is running (pid {child.process.pid}); "  # type: ignore[union-attr]
                                     "only a dead drive is restarted")
                position = request.get("position")
                if position is not None:  # where the axis stood when its drive died
                    if not isinstance(position, (int, float)) or not math.isfinite(position):
                        raise ValueError(f"position = {position!r} must be a finite number")
                    k = child.argv.index("--position")
                    child.argv[k + 1] = repr(float(position))
                child.start()
            reply: dict[str, Any] = {"ok": True, "axis": axis,
                                     "pid": child.process.pid}  # type: ignore[union-attr]
        except (ValueError, AttributeError) as exc:
            reply = {"ok": False, "error": str(exc)}
        query.reply(query.key_expr, json.dumps(reply))

    def watch(self) -> int:
        """Report children that exit, until asked to stop. Returns the exit status."""
        reported: set[tuple[str, int]] = set()
        while not self.stop_event.wait(0.2):
            with self.lock:
                for child in self.children.values():
                    if child.process is None:
                        continue
                    code = child.process.poll()
                    key = (child.name, child.process.pid)
                    if code is not None and key not in reported:
                        reported.add(key)
                        child.exits.append(code)
                        print(f"agebot: process {child.name} (pid {child.process.pid}) exited "
                              f"with {code}; not restarted", flush=True)
                        if child.name == "controller":
                            print("agebot: the controller is gone: stopping the cell", flush=True)
                            return 1
        return 0

    def shutdown(self) -> None:
        """Stop every child (SIGTERM, then SIGKILL after 5 s) and the router."""
        self.stop_event.set()
        order = [c for c in self.children.values() if c.name not in ("controller",)]
        order += [c for c in self.children.values() if c.name == "controller"]
        for child in order:
            if child.alive():
                child.process.terminate()  # type: ignore[union-attr]
        deadline = time.monotonic() + 5.0
        for child in order:
            if child.process is None:
                continue
            try:
                child.process.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.process.kill()
                child.process.wait()
        gc.unfreeze()
        for session in (self.session, self.router):
            if session is not None:
                session.close()
        if self._dictionary is not None:
            self._dictionary.unlink(missing_ok=True)


def main(argv: list[str]) -> int:
    """Run ``agebot serve``."""
    args = build_parser().parse_args(argv)
    supervisor = Supervisor(args)

    def on_signal(signum: int, _frame: object) -> None:
        supervisor.stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        supervisor.start()
    except Exception as exc:
        print(f"agebot serve: cannot start: {exc}", file=sys.stderr)
        supervisor.shutdown()
        return 2
    try:
        code = supervisor.watch()
    finally:
        supervisor.shutdown()
    return code
