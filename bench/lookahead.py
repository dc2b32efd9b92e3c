"""The look-ahead motion core (docs/benchmarks.md): ``check_rtf``, ``plan_memory_mb`` and
``run_start_latency_ms``.

- ``check_rtf``: the example recipes' and a long program's cycle time over the wall time of
  their pre-flight check (``agebot check``'s code, each in a process of its own, which also
  gives the check's peak memory).
- ``plan_memory_mb``: the feed tables the interpolator holds at most while it runs a program
  compiled as the controller compiles a recipe run (its windows planned when needed), for the
  degreasing example and the long program; and the check's peak memory for both.
- ``run_start_latency_ms``: in a real cell, from the call to the first moving setpoint on the
  drive bus: ``recipes/run`` from a pose other than the one the examples were checked from, a
  ``move`` and a jog.

The long program is the degreasing example with its washing pattern repeated
:data:`LONG_TIMES` times instead of 3.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"
EXAMPLES = ("degrease-housing", "rinse-dry", "paint-strip")
LONG_TIMES = 60
"""Repeats of the degreasing example's washing pattern in the long program (3 in the
example)."""
TARGETS = {"check_rtf": ">= 30", "plan_memory_mb": "long / short <= 1.5",
           "run_start_latency_ms": "<= 500 (run), <= 50 (move, jog)"}


def long_recipe(directory: Path) -> Path:
    """The long program's recipe file, written into ``directory``."""
    text = (RECIPES / "degrease-housing.yaml").read_text(encoding="utf-8")
    assert "            times: 3\n" in text and "      max_time: 120\n" in text
    text = text.replace("            times: 3\n", f"            times: {LONG_TIMES}\n", 1)
    text = text.replace("      max_time: 120\n", "      max_time: 3600\n", 1)
    path = directory / "degrease-long.yaml"
    path.write_text(text, encoding="utf-8")
    return path


# -- check_rtf and the check's memory ------------------------------------------------------------


def _check_here(path: Path) -> dict[str, Any]:
    """Check one recipe file in this process: cycle time, wall time, peak memory."""
    import resource

    from agebot_core.checks.preflight import check_recipe
    from server.bus.config import load_cell_config, load_robot_config
    from server.recipes import load_recipe_file

    params, _ = load_robot_config()
    cell = load_cell_config()
    loaded = load_recipe_file(path)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    t0 = time.perf_counter()
    report = check_recipe(loaded, params, cell)
    wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    cycle = float(report.as_dict().get("cycle_time_s") or 0.0)
    return {"ok": report.ok, "cycle_time_s": cycle, "wall_s": wall, "peak_rss_mb": peak,
            "imported_rss_mb": base}


def _check(path: Path) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, "-m", "bench.lookahead", "--check", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=3600)
    if proc.returncode != 0:
        return {"error": (proc.stderr or proc.stdout).strip().splitlines()[-1:]}
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def _check_rows(long_path: Path) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]]]:
    rows = []
    checks = {}
    for name, path in [*((n, RECIPES / f"{n}.yaml") for n in EXAMPLES), ("long", long_path)]:
        got = checks[name] = _check(path)
        rtf = got["cycle_time_s"] / got["wall_s"] if "wall_s" in got else None
        rows.append({"name": "check_rtf", "program": name, "value": rtf, "unit": "x",
                     "target": TARGETS["check_rtf"], **got})
    return rows, checks


# -- the interpolator's plan -----------------------------------------------------------------


def _nbytes(obj: Any, seen: set[int]) -> int:
    """Bytes of the arrays an object holds (tables, range minima), each array once."""
    if id(obj) in seen:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return int(obj.nbytes) if obj.base is None else _nbytes(obj.base, seen)
    if isinstance(obj, tuple | list):
        return sum(_nbytes(o, seen) for o in obj)
    if hasattr(obj, "__dict__"):
        return sum(_nbytes(o, seen) for o in vars(obj).values())
    return 0


def plan_held_mb(path: Path) -> tuple[float, float]:
    """``(most MB of feed tables alive, program duration [s])`` while the interpolator runs
    the recipe compiled as a controller's run is (no window planned up front)."""
    from agebot_core.planning import Interpolator, InterpStatus, compile_program
    from agebot_core.planning.interpolator import SAMPLE_BATCH, _CpBlock, _plan_window
    from agebot_core.planning.lookahead import Window
    from agebot_core.recipe.compiler import compile_recipe
    from server.bus.config import load_cell_config, load_robot_config
    from server.recipes import load_recipe_file

    params, _ = load_robot_config()
    compiled = compile_recipe(load_recipe_file(path).recipe, load_cell_config(), params)
    start = compiled.start.joints_array
    blocks, end = compile_program(compiled.program(), start, compiled.params, plan_first=False)
    alive: list[weakref.ref[Window]] = []
    most = 0.0

    def held() -> float:
        seen: set[int] = set()
        return sum(_nbytes(w.table, seen) for ref in alive if (w := ref()) is not None) / 1e6

    def source(blk: _CpBlock, k: int) -> Window:
        nonlocal most
        window = _plan_window(blk, k)
        alive.append(weakref.ref(window))
        most = max(most, held())
        return window

    ip = Interpolator(compiled.params, 0.0005, start, windows=source)
    ip.hold_at_waits = False
    ip.load_compiled(blocks, end, start)
    cycles = 0
    while ip.busy:
        cycles += ip.step_many(SAMPLE_BATCH).cycles
        most = max(most, held())
        if ip.status == InterpStatus.ERROR:
            raise RuntimeError(ip.error)
    return most, cycles * 0.0005


def _memory_rows(long_path: Path, checks: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    short_mb, short_s = plan_held_mb(RECIPES / "degrease-housing.yaml")
    long_mb, long_s = plan_held_mb(long_path)
    rows = [{"name": "plan_memory_mb", "part": "interpolator", "value": long_mb, "unit": "MB",
             "short_mb": short_mb, "ratio": long_mb / short_mb, "short_program_s": short_s,
             "long_program_s": long_s, "target": TARGETS["plan_memory_mb"]}]
    short, long = checks["degrease-housing"], checks["long"]
    if "peak_rss_mb" in short and "peak_rss_mb" in long:
        rows.append({"name": "plan_memory_mb", "part": "check", "value": long["peak_rss_mb"],
                     "unit": "MB", "short_mb": short["peak_rss_mb"],
                     "ratio": long["peak_rss_mb"] / short["peak_rss_mb"],
                     "imported_mb": short["imported_rss_mb"],
                     "target": TARGETS["plan_memory_mb"]})
    return rows


# -- run_start_latency_ms ------------------------------------------------------------------


class _FirstMotion:
    """Rx time of the first setpoint frame on the drive bus whose commanded speed is not
    zero, after :meth:`arm`."""

    def __init__(self, endpoint: str, robot_id: str) -> None:
        from server.bus import keys
        from server.bus.zenoh_session import open_session

        self._lock = threading.Lock()
        self._armed = False
        self.first: float | None = None
        self.session = open_session("client", connect=[endpoint])
        self.subs = [self.session.declare_subscriber(keys.drive_setpoint_key(robot_id, axis),
                                                     self._on_setpoint)
                     for axis in ("d1", "th1", "th2", "th3", "l1", "l2", "l3")]

    def arm(self) -> float:
        with self._lock:
            self._armed, self.first = True, None
        return time.monotonic()

    def _on_setpoint(self, sample: Any) -> None:
        from server.bus.codecs import decode_setpoint_values

        now = time.monotonic()
        values = decode_setpoint_values(sample.payload.to_bytes())[4]
        if any(abs(v) > 1e-9 for v in values[1::3]):
            with self._lock:
                if self._armed and self.first is None:
                    self.first = now

    def wait(self, t0: float, timeout: float = 30.0) -> float | None:
        """Milliseconds from ``t0`` to the first moving setpoint (None: none came)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with self._lock:
                if self.first is not None:
                    self._armed = False
                    return (self.first - t0) * 1e3
            time.sleep(0.002)
        return None

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


def _latency_rows(tries: int = 3) -> list[dict[str, Any]]:
    sys.path.insert(0, str(ROOT / "tests"))
    from cellproc import CLEAR_POSE, Cell, wait_for

    other = [700.0, 10.0, 62.0, 28.0, 63.6387, 63.6387, 63.6387]
    """A pose over the load station, not home (where the examples are checked)."""
    runs: list[float | None] = []
    moves: list[float | None] = []
    jogs: list[float | None] = []
    with tempfile.TemporaryDirectory() as tmp:
        cell = Cell(Path(tmp), examples=True)
        probe = None
        try:
            robot = cell.wait_ready(120.0)
            wait_for(lambda: all(r.get("check") for r in robot.list_recipes()
                                 if r.get("example")), 300.0, 0.5)
            robot.acquire()
            robot.enable()
            probe = _FirstMotion(cell.endpoint, cell.robot_id)
            for k in range(tries):
                robot.move_ptp(other if k % 2 == 0 else CLEAR_POSE, speed=0.5)
                time.sleep(0.5)
                t0 = probe.arm()
                robot.run_recipe("rinse-dry")
                runs.append(probe.wait(t0))
                time.sleep(1.0)
                robot.abort()
                wait_for(lambda: robot.state()["state"] == "standby", 30.0)
                time.sleep(0.5)
                target = CLEAR_POSE if k % 2 == 0 else other
                t0 = probe.arm()
                motion = robot.move_ptp(target, speed=0.5, wait=False)
                moves.append(probe.wait(t0))
                robot.wait_motion(motion["motion_id"])
                time.sleep(0.5)
                robot.set_mode("t1")  # jogging is a T1 function
                t0 = probe.arm()
                with robot.jog("d1", -0.3 if k % 2 == 0 else 0.3):
                    jogs.append(probe.wait(t0, 5.0))
                time.sleep(1.0)
                robot.set_mode("auto")
            robot.close()
        finally:
            if probe is not None:
                probe.close()
            cell.stop()
    rows = []
    for what, values in (("run", runs), ("move", moves), ("jog", jogs)):
        got = [v for v in values if v is not None]
        rows.append({"name": "run_start_latency_ms", "command": what,
                     "value": max(got) if got else None, "unit": "ms",
                     "p50": float(np.median(got)) if got else None, "tries": len(values),
                     "missing": len(values) - len(got), "all_ms": got,
                     "target": TARGETS["run_start_latency_ms"]})
    return rows


def run() -> list[dict[str, Any]]:
    """The three rows' measurements (the checks first, the real cell last)."""
    with tempfile.TemporaryDirectory() as tmp:
        long_path = long_recipe(Path(tmp))
        rows, checks = _check_rows(long_path)
        rows += _memory_rows(long_path, checks)
    return rows + _latency_rows()


if __name__ == "__main__":
    if sys.argv[1:2] == ["--check"]:
        print(json.dumps(_check_here(Path(sys.argv[2]))))
    else:
        for row in run():
            print(json.dumps(row))
