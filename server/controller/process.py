"""The controller process (``agebot controller``, started by ``agebot serve``).

Hosts the motion controller, the Zenoh API and the store of one robot. Publishes
``agebot/<id>/state`` at 50 Hz and ``agebot/<id>/events``, and holds the liveliness token
``agebot/<id>/controller/alive`` that the drives watch.
"""

from __future__ import annotations

import argparse
import faulthandler
import gc
import json
import logging
import math
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from agebot_core.params import RobotParams
from agebot_core.planning import warm_up_feed_cycle
from agebot_core.units import joints_from_display, joints_to_display
from server.api.history import AlarmRecorder
from server.api.service import ApiService
from server.api.validate import ApiError
from server.bus import keys
from server.bus.config import load_cell_config, load_robot_config
from server.bus.realtime import fix_mmap_threshold, quiet_gc, realtime_zenoh_threads
from server.bus.zenoh_session import DEFAULT_ENDPOINT, open_session
from server.cli.lifetime import watch_supervisor
from server.controller.controller import STATE_PERIOD_S, Controller
from server.controller.drive_link import DriveBus, DriveLink
from server.controller.line import LineConfig
from server.controller.trace import add_trace_arguments
from server.drives.inproc import InProcessDrives
from server.store import Store


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="agebot controller",
                                     description="AGEBOT motion controller, API and store")
    parser.add_argument("--connect", action="append", default=None)
    parser.add_argument("--robot-id", default=keys.DEFAULT_ROBOT_ID)
    parser.add_argument("--config", default=None)
    parser.add_argument("--cell", default=None)
    parser.add_argument("--data-dir", default="data")
    parser.add_argument("--virtual-time", action="store_true")
    parser.add_argument("--secure", default=None)
    parser.add_argument("--direct-link", default=None, metavar="ENDPOINT",
                        help="also listen on ENDPOINT as a Zenoh peer, so that scripts on this "
                        "host link to the controller directly (serve: open cell on loopback)")
    parser.add_argument("--local-pendant", action="store_true",
                        help="an open cell on loopback: while it has no users, a client that "
                        "is not logged in has the operator role (serve sets it)")
    parser.add_argument("--no-examples", action="store_true",
                        help="do not put the example recipes in the store")
    add_trace_arguments(parser)
    parser.add_argument("--no-run-traces", action="store_true",
                        help="keep no 2 kHz trace file of recipe runs, only each run's trace "
                        "summary in its record (agebot simulate without --trace)")
    parser.add_argument("--inproc-drives", action="store_true",
                        help="virtual time only: the seven drive models in this process, "
                        "called directly instead of over the Zenoh drive bus")
    parser.add_argument("--drive-positions", default=None, metavar="J1,...,J7",
                        help="with --inproc-drives: the drives' start joints [mm, deg] "
                        "(default: home)")
    return parser


class ControllerProcess:
    """Wires controller, API, store and publications on one Zenoh session."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        fix_mmap_threshold()  # recipe runs come and go for years
        params, _raw = load_robot_config(args.config)
        self.params = params
        cell = load_cell_config(args.cell)
        credentials: dict[str, Any] = {}
        if args.secure:
            from server.bus.security import credentials_for, load_profile

            credentials = credentials_for(load_profile(Path(args.secure)), "controller")
        # a peer with --direct-link (scripts on this host link to it, one hop less); else a
        # client of the router (a secure cell's access control sees all it sends and gets)
        direct = [args.direct_link] if args.direct_link and not args.secure else []
        # the loop thread gets SCHED_FIFO of its own, the API's workers stay in CFS
        with realtime_zenoh_threads(20, enabled=not args.virtual_time):
            self.session = open_session("peer" if direct else "client",
                                        connect=args.connect or [DEFAULT_ENDPOINT],
                                        listen=direct, **credentials)
        self.store = Store(Path(args.data_dir))
        interrupted = self.store.mark_interrupted_runs()
        self.store.audit("controller_start", who="controller",
                         detail={"interrupted_runs": interrupted})
        self.alarm_history = AlarmRecorder(self.store)
        self._events = self.session.declare_publisher(keys.events_key(args.robot_id))
        self._state_pub = self.session.declare_publisher(keys.state_key(args.robot_id))
        self.link: DriveBus
        if args.inproc_drives:
            self.link = InProcessDrives(_raw, positions=self._drive_positions(params))
        else:
            self.link = DriveLink(self.session, args.robot_id, lockstep=args.virtual_time)
        warm_up_feed_cycle()  # now, not in the first cycle of a run's first CP block
        self.controller = Controller(params, cell, self.link, virtual_time=args.virtual_time,
                                     on_event=self.publish_event, robot_id=args.robot_id,
                                     line=LineConfig.from_file(args.cell))
        self.api = ApiService(self.session, args.robot_id, self.controller, self.store, params,
                              cell, restart_drive=self.restart_drive,
                              recipes=self._recipes(params, cell),
                              local_pendant=args.local_pendant and not args.secure,
                              alarm_history=self.alarm_history)
        self._token = self.session.liveliness().declare_token(
            keys.controller_alive_key(args.robot_id))
        self.stop_event = threading.Event()

    def _drive_positions(self, params: RobotParams) -> list[float]:
        """``--drive-positions`` [SI], or home."""
        if not self.args.virtual_time:
            raise ValueError("--inproc-drives needs --virtual-time")
        if self.args.drive_positions is None:
            return list(params.home)
        values = [float(v) for v in self.args.drive_positions.split(",")]
        if len(values) != 7 or not all(math.isfinite(v) for v in values):
            raise ValueError(f"--drive-positions = {self.args.drive_positions!r}: "
                             "expected 7 finite numbers [mm, deg]")
        return [float(v) for v in joints_from_display(values)]

    def _recipes(self, params: Any, cell: Any) -> Any:
        from server.api.recipes import RecipeService

        return RecipeService(self.store, params, cell, lambda: self.controller,
                             self.publish_event, data_dir=Path(self.args.data_dir),
                             trace_keep_runs=self.args.trace_keep_runs,
                             trace_budget_mb=self.args.trace_budget_mb,
                             run_traces=not self.args.no_run_traces)

    def publish_event(self, event: dict[str, Any]) -> None:
        """Publish one event (thread-safe); alarms and resets also go to the alarm history."""
        self.alarm_history.note(event)
        self._events.put(json.dumps(event, allow_nan=False, default=float))

    def restart_drive(self, axis: str) -> dict[str, Any]:
        """Ask the supervisor to restart a dead drive process at the axis's last position.

        A simulated drive has no absolute encoder to keep: it is restarted where its last
        actual said the axis stood, so the robot does not jump.
        """
        request: dict[str, Any] = {"axis": axis}
        i = self.controller.link.index[axis]
        last = self.controller.link.links[i].actual
        if last is not None:  # [mm or deg], as the drive's --position
            request["position"] = float(joints_to_display(np.full(7, last.position))[i])
        for reply in self.session.get(keys.supervisor_key(self.args.robot_id, "restart"),
                                      payload=json.dumps(request), timeout=5.0):
            if reply.ok is not None:
                answer = json.loads(reply.ok.payload.to_bytes())
                if not answer.get("ok"):  # a refusal ("drive d1 is running"), not a bug
                    raise ApiError(str(answer.get("error", "restart refused")))
                return dict(answer)
        raise ApiError("drives/restart: no supervisor answered (cell not started by serve)")

    def run(self) -> int:
        """Run until SIGTERM/SIGINT."""
        quiet_gc()
        sys.setswitchinterval(0.001)  # a planning API thread yields the GIL to the loop often
        self.controller.start()
        if self.api.recipes is not None and not self.args.no_examples:
            threading.Thread(target=self._seed_examples, name="agebot-examples",
                             daemon=True).start()
        made = self.controller.snapshot_made
        published = -1
        while not self.stop_event.is_set():
            # each snapshot is published as soon as the loop made it (a timer of its own
            # would add up to one period to the state's age); when none comes for 1.5 periods
            # the last is sent again, so that watchers still see a cell whose loop stalled (a
            # wait of one period sent a third of the snapshots twice: the loop makes one
            # every 20-24 ms, at its wake-ups)
            fresh = made.wait(1.5 * STATE_PERIOD_S)
            made.clear()
            number, snapshot = self.controller.numbered_state()
            if snapshot and (number != published or not fresh):
                self._state_pub.put(self.api.state_json())
                published = number
        return 0

    def _seed_examples(self) -> None:
        """The example recipes in the store, checked from home (where the drives start)."""
        from server.api.recipes import EXAMPLES_DIR

        try:
            names = self.api.recipes.seed_examples(EXAMPLES_DIR, np.array(self.params.home))
        except Exception as exc:  # the cell runs on without them; the log says why
            logging.getLogger(__name__).warning("example recipes not put in the store: %s",
                                                exc)
            return
        if names:
            print(f"agebot controller: example recipes checked and stored: {', '.join(names)}",
                  file=sys.stderr, flush=True)

    def close(self) -> None:
        """Stop the loop, then undeclare and close."""
        gc.unfreeze()
        self.controller.close()
        self.api.close()
        if self.api.recipes is not None:
            self.api.recipes.close()
        self._token.undeclare()
        self.link.close()
        self.alarm_history.close()
        self.store.close()
        self.session.close()


def main(argv: list[str]) -> int:
    """Entry point of ``agebot controller``."""
    args = build_parser().parse_args(argv)
    logging.basicConfig(stream=sys.stderr, level=logging.WARNING,  # alarms, to serve's log
                        format="agebot controller %(message)s")
    try:
        process = ControllerProcess(args)
    except (ValueError, OSError, zenoh.ZError) as exc:
        print(f"agebot controller: cannot start: {exc}", file=sys.stderr)
        return 2

    def on_signal(signum: int, _frame: object) -> None:
        process.stop_event.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    watch_supervisor(process.stop_event, "controller")
    faulthandler.register(signal.SIGUSR1, all_threads=True)  # kill -USR1: where is it stuck
    try:
        return process.run()
    finally:
        process.close()
