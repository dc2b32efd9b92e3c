"""``agebot simulate RECIPE``: a recipe through the full stack in virtual time.

1. The pre-flight check (as ``agebot check``), beside the cell's start (2.) and its own check
   of the upload (the same taught points: ``--points`` and ``--data-dir`` are copied into the
   cell's scratch store); a refused recipe is not run (exit 1).
2. An embedded Zenoh router on a free loopback port (multicast scouting off), the controller
   process (``agebot controller --virtual-time``, with a scratch store) and seven
   ``agebot drive --virtual-time`` processes started at the recipe's start joints; with
   ``--inproc-drives`` the seven drive models run inside the controller's process instead
   (``agebot controller --inproc-drives``: the same drive code, called directly, no drive bus).
3. Through the Python client (``server/client.py``): take control, enable, upload and run the
   recipe, wait for its end (a progress bar on stderr). The run records its own 2 kHz trace
   and sums it up in its record (``recipes/runs``, ``detail.trace``); the report takes the
   following errors and limit violations from there.
4. ``--trace out.csv``: the run's trace file (without it the controller writes none:
   ``--no-run-traces``); ``--report out.json``: cycle time in total and per chamber, max
   following error per axis, limit violations of the commanded samples, wall time and
   real-time factor (simulated time / wall time).

Exit status: 0 when the run ends cleanly with no limit violation, 1 when the check refuses the
recipe or the run fails, 2 on usage errors. Every process started is stopped on the way out.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from agebot_core.checks.preflight import CheckReport
from agebot_core.params import AXIS_NAMES, ROTARY_AXES
from agebot_core.recipe import RecipeError
from agebot_core.recipe.compiler import DEFAULT_START
from server.bus.zenoh_session import free_port
from server.cli.recipe_cmd import (
    UsageError,
    _Parser,
    add_common_arguments,
    load_configs,
    load_points,
    parse_start,
    run_check,
)
from server.recipes import load_recipe_file

ROBOT_ID = "agebot1"


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="agebot simulate", description="Run a recipe through the full stack "
                     "(controller, interpolator, seven drives over Zenoh) in virtual time.")
    parser.add_argument("recipe", help="recipe file (YAML)")
    add_common_arguments(parser)
    parser.add_argument("--trace", default=None, metavar="CSV", help="write the 2 kHz trace")
    parser.add_argument("--report", default=None, metavar="JSON", help="write the run report")
    parser.add_argument("--inproc-drives", action="store_true",
                        help="run the seven drive models in the controller's process")
    parser.add_argument("--port", type=int, default=0, help="router port (default: a free one)")
    parser.add_argument("--timeout", type=float, default=1800.0,
                        help="wall-time limit of the run [s]")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def _display(joints: list[float] | tuple[float, ...]) -> list[float]:
    return [v * (180.0 / np.pi if ROTARY_AXES[i] else 1000.0) for i, v in enumerate(joints)]


SIMULATE_USER = "agebot-simulate"
"""The engineer that uploads and runs the recipe in the simulated cell."""


class Cell:
    """The processes of one simulated cell; a context manager that always cleans up."""

    def __init__(self, args: argparse.Namespace, endpoint: str, start: list[float],
                 data_dir: Path) -> None:
        self.args = args
        self.endpoint = endpoint
        self.start_mm_deg = _display(start)
        self.data_dir = data_dir
        self.router: Any = None
        self.children: list[subprocess.Popen[bytes]] = []

    def _argv(self, command: str, *extra: str) -> list[str]:
        argv = [sys.executable, "-m", "server.cli", command, "--robot-id", ROBOT_ID,
                "--connect", self.endpoint, "--virtual-time"]
        if self.args.config:
            argv += ["--config", self.args.config]
        return argv + list(extra)

    def __enter__(self) -> Cell:
        from server.bus.realtime import hold_cpu_wakeup_latency
        from server.bus.zenoh_session import open_session

        hold_cpu_wakeup_latency()  # lockstep round trips wake threads all the time
        self.router = open_session("router", listen=[self.endpoint])
        extra = ["--data-dir", str(self.data_dir), "--no-examples"]
        if not self.args.trace:  # the scratch data dir goes with the cell: no 2 kHz CSV
            extra.append("--no-run-traces")
        if self.args.cell:
            extra += ["--cell", self.args.cell]
        if self.args.inproc_drives:
            extra += ["--inproc-drives", "--drive-positions",
                      ",".join(repr(v) for v in self.start_mm_deg)]
        self.children.append(subprocess.Popen(self._argv("controller", *extra),
                                              stdin=subprocess.DEVNULL))
        if not self.args.inproc_drives:
            for axis, pos in zip(AXIS_NAMES, self.start_mm_deg, strict=True):
                self.children.append(subprocess.Popen(
                    self._argv("drive", "--axis", axis, "--position", repr(pos)),
                    stdin=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc: object) -> None:
        for child in self.children:
            if child.poll() is None:
                child.terminate()
        deadline = time.monotonic() + 5.0
        for child in self.children:
            try:
                child.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        if self.router is not None:
            with contextlib.suppress(Exception):
                self.router.close()


class Progress:
    """A one-line progress bar on stderr from the state publications."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.last = 0.0
        self.text = ""
        self.moving_since: float | None = None
        """Monotonic time of the first state that showed the recipe moving [s]."""
        self.moving_until: float | None = None
        """Monotonic time of the first state after that which showed the robot at rest [s]."""
        self.virtual_span: tuple[float, float] | None = None
        """Virtual times ``t`` of those two states [s]."""
        self._t_since = 0.0
        self._lock = threading.Lock()

    def on_state(self, state: dict[str, Any]) -> None:
        program = state.get("program") or {}
        t = float(state.get("t", 0.0))
        chamber = program.get("chamber")
        with self._lock:
            moving = state.get("state") in ("moving", "stopping")
            if self.moving_since is None and moving:
                self.moving_since = time.monotonic()
                self._t_since = t
            elif self.moving_since is not None and self.moving_until is None and not moving:
                self.moving_until = time.monotonic()
                self.virtual_span = (self._t_since, t)
        if not self.enabled or time.monotonic() - self.last < 0.2:
            return
        self.last = time.monotonic()
        remaining = program.get("remaining_s") or program.get("remaining_time")
        done = float(program.get("progress", 0.0) or 0.0)
        if remaining is not None and t > 0:
            done = t / (t + float(remaining))
        bar = "#" * int(30 * min(max(done, 0.0), 1.0))
        step = program.get("step", "?")
        sys.stderr.write(f"\r[{bar:<30}] {100 * done:5.1f} %  t = {t:7.1f} s  step {step}"
                         f"  {chamber or '':<8}")
        sys.stderr.flush()

    def finish(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")



@contextlib.contextmanager
def _scratch_dir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory(prefix="agebot-sim-") as d:
        yield Path(d)


class Refused(Exception):
    """The pre-flight check refuses the recipe: nothing is run."""

    def __init__(self, report: CheckReport) -> None:
        super().__init__("the check refuses the recipe")
        self.report = report


def _store_points(data_dir: Path, points: dict[str, dict[str, Any]]) -> None:
    """Put the taught points the check used into the simulated cell's store."""
    from server.store import Store

    store = Store(data_dir)
    try:
        with store.transaction():
            for name, point in points.items():
                store.save_point(name, point["frame"], point["values"], pcs=point.get("pcs"),
                                 elbow=int(point.get("elbow", 1)), who="agebot simulate")
    finally:
        store.close()


def _scratch_engineer(data_dir: Path) -> tuple[str, str]:
    """An engineer of the simulated cell's scratch store (it uploads the recipe):
    its name and a random password."""
    import secrets

    from server.store import Store

    password = secrets.token_hex(16)
    with Store(data_dir) as store:
        store.add_user(SIMULATE_USER, password, "engineer", who="agebot simulate")
    return SIMULATE_USER, password


def simulate(args: argparse.Namespace, checking: Future[CheckReport],
             points: dict[str, dict[str, Any]], start: list[float] | None) -> dict[str, Any]:
    """Run the recipe through the stack once ``checking`` (its pre-flight check, which runs
    meanwhile: the cell starts and checks the upload in its own process) has passed; returns
    the run report.

    Args:
        args: the command line.
        checking: the pre-flight check, running.
        points: taught points of ``--points`` and ``--data-dir``.
        start: start joints of ``--start`` [m, rad]; the parked pose when None.

    Raises:
        Refused: the check refuses the recipe (the cell was started, nothing moved).
    """
    start = start or list(DEFAULT_START)
    text = Path(args.recipe).read_text(encoding="utf-8")
    endpoint = f"tcp/127.0.0.1:{args.port or free_port()}"
    progress = Progress(not args.no_progress)
    with _scratch_dir() as data_dir:
        if points:
            _store_points(data_dir, points)
        user, password = _scratch_engineer(data_dir)
        with Cell(args, endpoint, start, data_dir):
            robot = _connect(endpoint)
            try:
                robot.login(user, password)
                sub = robot.subscribe_state(progress.on_state)
                robot.acquire("agebot-simulate")
                robot.enable()
                uploaded = robot.upload_recipe(text)
                check = checking.result()
                if not check.ok:
                    raise Refused(check)
                name = str(uploaded.get("name") or check.recipe)
                wall0 = time.monotonic()
                result = robot.run_recipe(name, wait=True, timeout=args.timeout)
                wall_end = time.monotonic()
                # the run records its own 2 kHz trace into the cell's data dir (ours) and sums
                # it up in its record: the file is copied from there, not read (a minute of
                # trace is ~100 MB of CSV, seconds to parse)
                run = next(r for r in robot.recipe_runs() if r["id"] == result.get("run"))
                trace = (run.get("detail") or {}).get("trace")
                if not trace or (args.trace and not run.get("trace_path")):
                    raise RuntimeError(f"run {run['id']} has no trace record (outcome "
                                       f"{run.get('outcome')!r})")
                if args.trace:
                    shutil.copyfile(run["trace_path"], args.trace)
                sub.close()
            finally:
                robot.close()
    progress.finish()
    # the real-time factor is the simulation's: from the first state that shows the recipe
    # moving to the first that shows it at rest; planning it (before that) and storing the
    # run's record and 2 kHz trace (after) are reported on their own
    started = progress.moving_since if progress.moving_since is not None else wall0
    ended = progress.moving_until if progress.moving_until is not None else wall_end
    wall = ended - started
    planning = started - wall0
    recording = wall_end - ended
    sim_time = float(result.get("cycle_time_s") or result.get("duration_s")
                     or trace["duration_s"])
    span = (progress.virtual_span[1] - progress.virtual_span[0] if progress.virtual_span
            else sim_time)
    # the controller counts each chamber's cycles (the 20 Hz state stream is a second of
    # virtual time apart at 20x)
    chambers = dict(result.get("chambers") or {})
    return {
        "recipe": check.recipe,
        "outcome": result.get("outcome", "completed"),
        "cycle_time_s": sim_time,
        "chambers": chambers,
        "estimated_cycle_time_s": check.cycle_time_s,
        "max_following_error": trace["max_following_error"],
        "limit_violations": trace["limit_violations"],
        "violations": trace["violations"],
        "samples": trace["samples"],
        "wall_time_s": wall,
        "planning_wall_s": planning,
        "recording_wall_s": recording,
        # virtual time that passed between the two states over the wall time between them
        # (the cycle time when the start and end states are missing)
        "virtual_span_s": span,
        "real_time_factor": span / wall if wall > 0 else None,
        "real_time_factor_with_planning": (sim_time / (wall + planning + recording)
                                           if wall > 0 else None),
        "drives": "in-process" if args.inproc_drives else "7 processes",
        "units": {"length": "mm", "angle": "deg", "time": "s"},
    }


def _connect(endpoint: str, timeout: float = 30.0) -> Any:
    """A client once the controller answers ``api/state``."""
    from server.client import Agebot, AgebotApiError

    robot = Agebot(connect=endpoint, name="agebot-simulate", timeout=5.0)
    deadline = time.monotonic() + timeout
    while True:
        try:
            state = robot.state()
            if all(d.get("alive") for d in state.get("drives", [])) and state.get("drives"):
                return robot
        except AgebotApiError:
            pass
        if time.monotonic() > deadline:
            robot.close()
            raise RuntimeError(f"the cell on {endpoint} did not come up within {timeout:.0f} s")
        time.sleep(0.2)


def main(argv: list[str]) -> int:
    """Entry point of ``agebot simulate``."""
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as exc:  # --help
            return int(exc.code or 0)
        if not Path(args.recipe).is_file():
            raise UsageError(f"agebot simulate: {args.recipe}: no such file")
        # what is wrong with the command line or the recipe's YAML: before any process
        load_configs(args.config, args.cell)
        points = load_points(args.points, args.data_dir)
        start = parse_start(args.start)
        load_recipe_file(args.recipe)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except RecipeError as exc:
        print(CheckReport.from_recipe_error(exc).text())
        print("agebot simulate: the check refuses the recipe; nothing was run")
        return 1
    # the check (seconds of CPU) runs beside the cell's start and its own check of the upload
    with ThreadPoolExecutor(1, thread_name_prefix="agebot-check") as pool:
        checking = pool.submit(run_check, args)
        try:
            report = simulate(args, checking, points, start)
        except Refused as refused:
            print(refused.report.text())
            print("agebot simulate: the check refuses the recipe; nothing was run")
            return 1
        except UsageError as exc:
            print(str(exc), file=sys.stderr)
            return 2
        except Exception as exc:  # a failed run is reported, the cell is already cleaned up
            print(f"agebot simulate: the run failed: {type(exc).__name__}: {exc}",
                  file=sys.stderr)
            return 1
    if args.report:
        Path(args.report).write_text(json.dumps(report, indent=2, allow_nan=False) + "\n",
                                     encoding="utf-8")
    per = ", ".join(f"{k} {v:.1f} s" for k, v in report["chambers"].items())
    rtf = report["real_time_factor"]
    print(f"{args.recipe}: {report['outcome']}: cycle time {report['cycle_time_s']:.1f} s "
          f"({per}); planning {report['planning_wall_s']:.1f} s, then wall "
          f"{report['wall_time_s']:.1f} s, real-time factor {rtf:.1f}, then the run's record "
          f"{report['recording_wall_s']:.1f} s; limit violations "
          f"{report['limit_violations']}" if rtf else
          f"{args.recipe}: {report['outcome']}")
    ferr = ", ".join(f"{k.split('_ferr_')[0]} {v:.3g}" for k, v in
                     report["max_following_error"].items())
    print(f"  max following error (mm, deg): {ferr}")
    ok = report["outcome"] == "completed" and report["limit_violations"] == 0
    return 0 if ok else 1
