"""The ``recipes/*`` verbs: upload, check, list, run (with run history), pause, resume, abort.

A recipe is loaded (YAML, line numbers), checked before anything moves (reach, limits,
collisions, feasibility: ``agebot_core.checks``) and stored with its check result. Only a
recipe whose last check passed may run. A run is recorded in the store (start, end,
outcome, cycle time, trace file) and its 2 kHz trace is saved under ``<data-dir>/traces``.
Step mode runs one recipe step per ``recipes/step``.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import numpy as np

from agebot_core.checks import check_recipe
from agebot_core.checks.supervision import approach
from agebot_core.frames import Cell
from agebot_core.params import RobotParams
from agebot_core.planning import MotionProgram, compile_program
from agebot_core.recipe import RecipeError
from agebot_core.recipe.compiler import CompiledRecipe, compile_recipe
from server.api.service import EncodedJson
from server.api.validate import ApiError, flag, number, text
from server.bus.realtime import background_worker, release_free_memory
from server.controller.controller import Planned
from server.controller.trace import (
    TRACE_BUDGET_MB,
    TRACE_KEEP_RUNS,
    TraceRecorder,
    csv_from_raw,
    prune_run_traces,
    read_trace_json,
    segment_speeds,
)
from server.recipes.loader import LoadedRecipe, load_recipe_located
from server.roles import Role
from server.store import Store

Handler = Callable[[dict[str, Any]], dict[str, Any]]
MAX_RUN_WAIT_S = 3 * 3600.0
MAX_TRACE_POINTS = 5000
"""Most rows of a run's trace that ``recipes/trace`` sends."""
CHECK_TIMEOUT_S = 300.0
EXAMPLES_WHO = "examples"
"""Who the store names for the example recipes that the cell puts there."""
EXAMPLES_DIR = Path(__file__).resolve().parents[2] / "recipes"
"""The project's example recipes (``recipes/*.yaml``)."""
log = logging.getLogger(__name__)


def check_in_worker(text: str, source: str, params: RobotParams, cell: Cell,
                    points: dict[str, Any], start: Any) -> dict[str, Any]:
    """Load and check a recipe (runs in the check worker process)."""
    loaded = load_recipe_located(text, source)
    return dict(check_recipe(loaded, params, cell, points, start).as_dict())


class RecipeService:
    """Recipe verbs on top of the store and the controller."""

    def __init__(self, store: Store, params: RobotParams, cell: Cell,
                 controller: Callable[[], Any], emit: Callable[[dict[str, Any]], None],
                 data_dir: Path | None = None, trace_keep_runs: int = TRACE_KEEP_RUNS,
                 trace_budget_mb: float = TRACE_BUDGET_MB, run_traces: bool = True) -> None:
        self.store = store
        self.run_traces = run_traces
        """Write each run's 2 kHz trace CSV (its summary is kept either way)."""
        self.trace_keep_runs = trace_keep_runs
        self.trace_budget_mb = trace_budget_mb
        self.p = params
        self.cell = cell
        self._controller = controller
        self._emit = emit
        self.trace_dir = (data_dir or Path("data")) / "traces"
        self._lock = threading.Lock()
        self._stepping: dict[str, Any] | None = None
        self._pool = ProcessPoolExecutor(max_workers=1,
                                         mp_context=multiprocessing.get_context("spawn"),
                                         initializer=background_worker)

    def close(self) -> None:
        """Stop the check worker."""
        self._pool.shutdown(wait=False, cancel_futures=True)

    @property
    def ctl(self) -> Any:
        return self._controller()

    def handlers(self) -> dict[str, tuple[Handler, bool, Role]]:
        """verb -> (handler, needs the control lease, least role)."""
        return {
            "list": (self.v_list, False, "viewer"), "runs": (self.v_runs, False, "viewer"),
            "preview": (self.v_preview, False, "viewer"), "get": (self.v_get, False, "viewer"),
            "trace": (self.v_trace, False, "viewer"),
            "check": (self.v_check, False, "operator"),
            "upload": (self.v_upload, False, "engineer"),
            "run": (self.v_run, True, "operator"), "pause": (self.v_pause, True, "operator"),
            "resume": (self.v_resume, True, "operator"),
            "abort": (self.v_abort, True, "operator"), "step": (self.v_step, True, "operator"),
        }

    # -- checking ---------------------------------------------------------------------------
    def _points(self) -> dict[str, Any]:
        return {p.name: {"frame": p.frame, "pcs": p.pcs, "values": list(p.values),
                         "elbow": p.elbow} for p in self.store.list_points()}

    def _load(self, payload: dict[str, Any]) -> LoadedRecipe:
        source = text(payload, "source", default="<upload>", max_length=256)
        try:
            return load_recipe_located(text(payload, "text", max_length=256 * 1024), source)
        except RecipeError as exc:
            raise ApiError(f"recipe refused:\n{exc}", check={
                "ok": False, "errors": list(exc.errors), "warnings": []}) from exc

    def _check(self, loaded: LoadedRecipe) -> dict[str, Any]:
        # A check samples the whole recipe at 2 kHz: seconds of CPU. It runs in a worker
        # process so that it never holds the GIL that the controller's loop needs.
        future = self._pool.submit(check_in_worker, loaded.text, loaded.source, self.p,
                                   self.cell, self._points(), self.ctl.current_joints())
        return future.result(timeout=CHECK_TIMEOUT_S)

    def seed_examples(self, directory: Path, start: np.ndarray) -> list[str]:
        """Put the example recipes of ``directory`` in the store, then check them from
        ``start`` [m, rad] (runs in a thread of its own when the cell starts).

        An example goes in when the store has no recipe of its name, or when the newest
        version is an earlier text of the example (the project updated it): a recipe an
        engineer uploaded under that name is left as it is. All go in first, unchecked (the
        list shows them at once; a run waits for the check). Returns the names checked.
        """
        unchecked = []
        for path in sorted(directory.glob("*.yaml")):
            source = path.read_text()
            try:
                name = load_recipe_located(source, path.name).recipe.recipe
            except RecipeError as exc:
                log.warning("example %s not loaded: %s", path.name, exc)
                continue
            stored = self.store.get_recipe(name)
            if stored is not None and not stored.example:
                continue  # an engineer's recipe of that name
            if stored is None or stored.text != source:
                stored = self.store.upload_recipe(name, source, who=EXAMPLES_WHO, example=True)
            if stored.check is None:
                unchecked.append((stored, path.name))
        for stored, source_name in unchecked:
            future = self._pool.submit(check_in_worker, stored.text, source_name, self.p,
                                       self.cell, self._points(), start)
            check = future.result(timeout=CHECK_TIMEOUT_S)
            with self.store.transaction():
                self.store.set_recipe_check(stored.name, stored.version, check)
                self.store.audit("check", who=EXAMPLES_WHO, detail={
                    "recipe": stored.name, "ok": check["ok"], "example": True})
        return [stored.name for stored, _ in unchecked]

    def v_check(self, payload: dict[str, Any]) -> dict[str, Any]:
        loaded = self._load(payload)
        return {"recipe": loaded.recipe.recipe, "check": self._check(loaded)}

    def v_upload(self, payload: dict[str, Any]) -> dict[str, Any]:
        loaded = self._load(payload)
        check = self._check(loaded)
        who = payload["_who"]
        name = loaded.recipe.recipe
        with self.store.transaction():
            version = self.store.upload_recipe(name, payload["text"], who=who, check=check)
            self.store.audit("upload", who=who, detail={"recipe": name, "ok": check["ok"]})
        return {"name": name, "recipe": name, "version": version.version, "check": check}

    def v_list(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"recipes": [r.as_dict() for r in self.store.list_recipes()]}

    def v_get(self, payload: dict[str, Any]) -> dict[str, Any]:
        return {"recipe": self._stored(text(payload, "name", max_length=64)).as_dict()}

    def v_runs(self, payload: dict[str, Any]) -> dict[str, Any]:
        limit = int(number(payload, "limit", default=50, low=1, high=1000))
        versions: dict[str, dict[str, int]] = {}
        runs = []
        for run in self.store.list_runs(limit):
            if run.recipe_name not in versions:
                versions[run.recipe_name] = {v.sha256: v.version for v in
                                             self.store.recipe_versions(run.recipe_name)}
            runs.append({**run.as_dict(),
                         "version": versions[run.recipe_name].get(run.recipe_sha256)})
        return {"runs": runs}

    def v_trace(self, payload: dict[str, Any]) -> dict[str, Any]:
        """A past run's stored 2 kHz trace, every k-th row (at most ``points`` rows), read in
        the worker process (a run's file is up to ~120 MB of CSV)."""
        raw_id = payload.get("run")
        run_id = int(number(payload, "run", low=1, high=2**62))
        if run_id != raw_id:
            raise ApiError(f"run = {raw_id!r} must be a whole run id (recipes/runs)")
        points = int(number(payload, "points", default=1000, low=2, high=MAX_TRACE_POINTS))
        run = self.store.get_run(run_id)
        if run is None:
            raise ApiError(f"run = {run_id} is not a recorded run (recipes/runs lists them)")
        if not run.trace_path:
            why = ("it is still running" if run.outcome == "running" else
                   "its trace file was pruned or never written (--trace-keep-runs, "
                   "--trace-budget-mb)")
            raise ApiError(f"run = {run_id} has no stored trace: {why}")
        try:
            found = self._pool.submit(read_trace_json, run.trace_path, points).result(
                timeout=CHECK_TIMEOUT_S)
        except FileNotFoundError as exc:
            raise ApiError(f"run = {run_id} has no stored trace: {run.trace_path} is "
                           "gone") from exc
        version = next((v.version for v in self.store.recipe_versions(run.recipe_name)
                        if v.sha256 == run.recipe_sha256), None)
        return {"run": {**run.as_dict(), "version": version}, **found,
                "rows": EncodedJson(found["rows"])}

    def v_preview(self, payload: dict[str, Any]) -> dict[str, Any]:
        stored = self._stored(text(payload, "name", max_length=64))
        check = stored.check or {}
        return {"name": stored.name, "path_mm": check.get("path_mm", []),
                "cycle_time_s": check.get("cycle_time_s")}

    def _stored(self, name: str) -> Any:
        stored = self.store.get_recipe(name)
        if stored is None:
            raise ApiError(f"name = {name!r} is not an uploaded recipe")
        return stored

    # -- running ----------------------------------------------------------------------------
    def _compile(self, name: str) -> tuple[Any, CompiledRecipe, dict[str, int]]:
        stored = self._stored(name)
        check = stored.check or {}
        if stored.check is None:
            raise ApiError(f"recipe {name!r} is not checked yet (the cell checks its example "
                           "recipes when it starts, a few seconds each): try again shortly")
        if not check.get("ok", False):
            first = (check.get("errors") or [{}])[0]
            raise ApiError(f"recipe {name!r} did not pass its check, it is not run: "
                           f"{first.get('message', 'see recipes/check')} (line "
                           f"{first.get('line')})")
        loaded = load_recipe_located(stored.text, name)
        compiled = compile_recipe(loaded.recipe, self.cell, self.p, self._points(),
                                  self.ctl.current_joints())
        lines = {item.path: pos[0] for item in compiled.items
                 if (pos := loaded.position(item.path)) is not None}
        return stored, compiled, lines

    def v_run(self, payload: dict[str, Any]) -> dict[str, Any]:
        name = text(payload, "name", max_length=64)
        holder = payload["_holder"]
        step_mode = flag(payload, "step_mode")
        if self.ctl.mode == "t1" and not step_mode:
            raise ApiError("recipes/run refused: the cell is in T1: a recipe runs in AUTO, or "
                           "step by step in T1 (step_mode true)")
        stored, compiled, lines = self._compile(name)
        self._check_approach(name, compiled, lines)
        run_id = self.store.start_run(name, stored.sha256, who=holder,
                                      detail={"step_mode": step_mode})
        self.store.audit("run", who=holder, detail={"recipe": name, "run": run_id})
        self._emit({"schema": "agebot.event/1", "t": time.time(), "kind": "recipe_started",
                    "recipe": name, "run": run_id})
        if step_mode:
            with self._lock:
                self._stepping = {"name": name, "compiled": compiled, "next": 0,
                                  "run": run_id, "t0": time.monotonic(), "holder": holder,
                                  "lines": lines}
            return {"run": run_id, "step_mode": True, "steps": len(compiled.items)}
        motion = self._start(compiled, compiled.program(), name, holder, run_id, 0, lines)
        watcher = threading.Thread(target=self._finish, args=(motion, name, run_id, compiled),
                                   daemon=True, name=f"agebot-run-{run_id}")
        watcher.start()
        if not flag(payload, "wait"):
            return {"run": run_id, "motion_id": motion.motion_id}
        timeout = number(payload, "timeout", default=0.0, low=0.0, high=MAX_RUN_WAIT_S) \
            or MAX_RUN_WAIT_S
        watcher.join(timeout)
        run = self.store.get_run(run_id)
        result = run.as_dict() if run is not None else {}
        if motion.outcome != "done":
            raise ApiError(f"recipe {name!r} {motion.outcome}: {motion.error}", run=result)
        return {"run": run_id, "outcome": "completed", "cycle_time_s": result.get(
            "cycle_time_s"), "chambers": motion.meta.get("chamber_times", {})}

    def _check_approach(self, name: str, compiled: CompiledRecipe, lines: dict[str, int]) -> None:
        """Refuse a run whose first motion, from where the robot stands, would collide (the
        recipe's check covers the rest of its path)."""
        found = approach(compiled.program())
        if found is None:
            return
        k, first = found
        item = compiled.items[k]
        line = f", line {lines[item.path]}" if item.path in lines else ""
        self.ctl.compile(first, compiled.params,
                         refused=f"recipe {name!r} refused: its first motion "
                         f"({item.path}.{getattr(item, 'kind', 'motion')}{line}) from where the "
                         "robot stands")

    def _start(self, compiled: CompiledRecipe, program: MotionProgram, name: str, holder: str,
               run_id: int, first_item: int, lines: dict[str, int] | None = None) -> Any:
        ctl = self.ctl
        if ctl.mode == "t1":  # a step: planned whole, checked and slowed as a T1 move
            planned = ctl.compile(program, compiled.params, refused=f"recipe {name!r} step "
                                  f"{first_item} refused")
        else:
            # Targets and reach only (milliseconds): the controller's window planner plans
            # the feed tables ahead of the motion, which starts at once
            start = ctl.planning_start()
            blocks, end = compile_program(program, start, compiled.params, plan_first=False)
            planned = Planned(blocks, end, start)
        # (recipe path, chamber, line in the recipe's text) of each item
        items = [(getattr(item, "path", ""), item.chamber, (lines or {}).get(item.path))
                 for item in compiled.items]
        was_recording = ctl.trace is not None
        if not was_recording:
            ctl.call(lambda: ctl.cmd_record(True))
        return ctl.call(lambda: ctl.cmd_execute(
            planned, "recipe", name, holder, recipe=name, run=run_id, items=items,
            first_item=first_item, own_trace=not was_recording))

    def _finish(self, motion: Any, name: str, run_id: int, compiled: CompiledRecipe) -> None:
        motion.done.wait()
        outcome = {"done": "completed", "aborted": "aborted"}.get(motion.outcome, "failed")
        trace_path = None
        summary = None
        ctl = self.ctl
        if motion.meta.get("own_trace"):
            ctl.call(lambda: ctl.cmd_record(False))
            trace = ctl.last_trace
            if trace is not None:
                trace.params = compiled.params  # the recipe's tool, for the TCP columns
                trace.segment_speeds = segment_speeds(compiled.program())
                path, summary = self._save_trace(trace, self.trace_dir / f"run-{run_id}.csv")
                trace_path = None if path is None else str(path)
        self.store.finish_run(run_id, outcome, cycle_time_s=motion.ended - motion.started,  # type: ignore[arg-type]
                              trace_path=trace_path,
                              detail={"error": motion.error,
                                      "chambers": motion.meta.get("chamber_times", {}),
                                      "trace": summary})
        if trace_path is not None:
            self._prune_traces()
        self._emit({"schema": "agebot.event/1", "t": time.time(), "kind": "recipe_done",
                    "recipe": name, "run": run_id, "outcome": outcome})
        release_free_memory()  # the run's feed tables are freed, its trace blocks replaced

    def _prune_traces(self) -> None:
        """Keep the newest run traces within the count and the disk budget; the older runs
        stay in the store without a trace (a line runs a recipe hundreds of times a day)."""
        try:
            deleted = prune_run_traces(self.trace_dir, self.trace_keep_runs,
                                       self.trace_budget_mb)
        except OSError as exc:
            log.warning("run traces not pruned: %s", exc)
            return
        if deleted:
            self.store.forget_traces(deleted)
            log.info("run traces of runs %s deleted (keep %d runs, %.0f MiB)",
                     ", ".join(map(str, sorted(deleted))), self.trace_keep_runs,
                     self.trace_budget_mb)

    def _save_trace(self, trace: TraceRecorder, path: Path
                    ) -> tuple[Path | None, dict[str, Any]]:
        """Write a run's trace CSV (unless :attr:`run_traces` is off: then no path) and sum it
        up (:func:`trace_summary`): the rows are dumped here (GIL released), the CSV and the
        summary are made in the worker process; in this process if the worker is gone."""
        csv_path = path if self.run_traces else None
        raw = trace.dump_raw(path.with_suffix(".raw"))
        try:
            return self._pool.submit(csv_from_raw, raw, csv_path, trace.params,
                                     trace.segment_speeds).result(timeout=CHECK_TIMEOUT_S)
        except (BrokenProcessPool, RuntimeError, FutureTimeout) as exc:
            log.warning("trace of %s summed up in the controller's process: worker %s",
                        path.name, type(exc).__name__)
            raw.unlink(missing_ok=True)
            return (None if csv_path is None else trace.save(csv_path)), trace.summary()

    def v_step(self, payload: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            stepping = self._stepping
        if stepping is None:
            raise ApiError("recipes/step: no recipe runs in step mode (recipes/run with "
                           "step_mode true)")
        compiled: CompiledRecipe = stepping["compiled"]
        k = stepping["next"]
        program = compiled.program()
        segment = program.segments[k]
        motion = self._start(compiled, MotionProgram((segment,)), stepping["name"],
                             payload["_holder"], stepping["run"], k, stepping.get("lines"))
        motion.done.wait(MAX_RUN_WAIT_S)
        stepping["next"] = k + 1
        done = stepping["next"] >= len(program.segments)
        if motion.outcome != "done" or done:
            with self._lock:
                self._stepping = None
            outcome = "completed" if motion.outcome == "done" else "aborted"
            self.store.finish_run(stepping["run"], outcome,  # type: ignore[arg-type]
                                  cycle_time_s=time.monotonic() - stepping["t0"])
        return {"step": k, "path": getattr(compiled.items[k], "path", ""),
                "outcome": motion.outcome, "finished": done}

    def v_pause(self, payload: dict[str, Any]) -> dict[str, Any]:
        return dict(self.ctl.call(self.ctl.cmd_pause))

    def v_resume(self, payload: dict[str, Any]) -> dict[str, Any]:
        return dict(self.ctl.call(self.ctl.cmd_resume))

    def v_abort(self, payload: dict[str, Any]) -> dict[str, Any]:
        with self._lock:
            stepping, self._stepping = self._stepping, None
        if stepping is not None:
            self.store.finish_run(stepping["run"], "aborted",
                                  cycle_time_s=time.monotonic() - stepping["t0"])
            if self.ctl.motion is None:
                return {"aborting": False, "run": stepping["run"]}
        return dict(self.ctl.call(self.ctl.cmd_abort))
