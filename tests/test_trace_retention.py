"""Run traces are kept within a count and a disk budget; older runs stay, without a trace."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from agebot_core.params import DEFAULT_PARAMS
from server.api.recipes import RecipeService
from server.bus.config import load_cell_config
from server.controller.trace import TraceRecorder, prune_run_traces
from server.store import Store

SHA = hashlib.sha256(b"recipe").hexdigest()


def _traces(folder: Path, sizes: dict[int, int]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for run_id, size in sizes.items():
        (folder / f"run-{run_id}.csv").write_bytes(b"x" * size)


def _left(folder: Path) -> set[str]:
    return {p.name for p in folder.iterdir()}


def test_the_newest_traces_within_the_count_stay(tmp_path: Path) -> None:
    _traces(tmp_path, {k: 10 for k in range(1, 13)})
    (tmp_path / "notes.csv").write_text("kept")  # not a run trace: never touched
    assert sorted(prune_run_traces(tmp_path, keep_runs=5)) == [1, 2, 3, 4, 5, 6, 7]
    assert _left(tmp_path) == {"notes.csv", *(f"run-{k}.csv" for k in range(8, 13))}
    assert prune_run_traces(tmp_path, keep_runs=5) == []  # nothing more to do


def test_the_budget_deletes_from_the_oldest_and_keeps_the_newest_always(tmp_path: Path
                                                                         ) -> None:
    mib = 1024 * 1024
    _traces(tmp_path, {1: mib, 2: mib, 3: mib, 10: 2 * mib})  # numeric order, not by name
    assert sorted(prune_run_traces(tmp_path, keep_runs=100, budget_mb=3.0)) == [1, 2]
    assert _left(tmp_path) == {"run-3.csv", "run-10.csv"}
    assert prune_run_traces(tmp_path, keep_runs=100, budget_mb=1.0) == [3]
    assert _left(tmp_path) == {"run-10.csv"}  # over the budget alone, but the newest


def test_the_service_forgets_the_deleted_traces_in_the_store(tmp_path: Path) -> None:
    store = Store(tmp_path / "data")
    service = RecipeService(store, DEFAULT_PARAMS, load_cell_config(), lambda: None,
                            lambda event: None, data_dir=tmp_path / "data",
                            trace_keep_runs=2)
    try:
        ids = []
        for _ in range(4):
            run = store.start_run("degrease", SHA)
            path = service.trace_dir / f"run-{run}.csv"
            _traces(service.trace_dir, {run: 100})
            store.finish_run(run, "completed", cycle_time_s=1.0, trace_path=path)
            ids.append(run)
        service._prune_traces()
        runs = {r.id: r for r in store.list_runs()}
        assert set(runs) == set(ids)  # every run is still recorded
        assert [runs[r].trace_path is None for r in ids] == [True, True, False, False]
        assert _left(service.trace_dir) == {f"run-{r}.csv" for r in ids[2:]}
    finally:
        service.close()
        store.close()


@pytest.mark.parametrize("run_traces", [True, False])
def test_a_run_trace_is_summed_up_in_the_worker_with_or_without_its_file(
        tmp_path: Path, run_traces: bool) -> None:
    rec = TraceRecorder(DEFAULT_PARAMS)
    q0 = np.array([0.6, 0.0, 1.0, 0.5, 0.0636, 0.0636, 0.0636])
    for k in range(300):
        cmd = q0 + np.array([2.0, 0, 0, 0, 0, 0, 0]) * k * 0.0005  # d1 at 2 m/s: over 1.5
        ferr = np.zeros(7)
        ferr[4] = 2e-5 * (k % 7)
        rec.measured(cmd, np.zeros(3), np.zeros(7), ferr, np.full(7, 5))
        rec.add(np.array([k * 0.0005]), cmd[None])
    service = RecipeService(Store(tmp_path / "data"), DEFAULT_PARAMS, load_cell_config(),
                            lambda: None, lambda event: None, data_dir=tmp_path / "data",
                            run_traces=run_traces)
    try:
        path, summary = service._save_trace(rec, service.trace_dir / "run-1.csv")
    finally:
        service.close()
        service.store.close()
    assert summary == rec.summary()
    assert summary["samples"] == 300 and summary["duration_s"] == pytest.approx(0.1495)
    assert summary["max_following_error"]["l1_ferr_mm"] == pytest.approx(0.12)
    assert any(v["kind"] == "velocity" and v["axis"] == "d1" for v in summary["violations"])
    assert summary["limit_violations"] == len(summary["violations"]) >= 1
    if run_traces:
        assert path == service.trace_dir / "run-1.csv"
        assert path.read_text(encoding="utf-8") == rec.to_csv()
    else:
        assert path is None
    assert _left(service.trace_dir) == ({"run-1.csv"} if run_traces else set())  # no .raw


@pytest.mark.parametrize("bad", ["0", "-3", "x"])
def test_a_bad_retention_is_refused_on_the_command_line(bad: str,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    from server.controller.process import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["--trace-keep-runs", bad])
    assert "--trace-keep-runs" in capsys.readouterr().err
