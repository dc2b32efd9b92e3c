"""Run traces are kept within a count and a disk budget; older runs stay, without a trace."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from agebot_core.params import DEFAULT_PARAMS
from server.api.recipes import RecipeService
from server.bus.config import load_cell_config
from server.controller.trace import prune_run_traces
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


@pytest.mark.parametrize("bad", ["0", "-3", "x"])
def test_a_bad_retention_is_refused_on_the_command_line(bad: str,
                                                        capsys: pytest.CaptureFixture[str]
                                                        ) -> None:
    from server.controller.process import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["--trace-keep-runs", bad])
    assert "--trace-keep-runs" in capsys.readouterr().err
