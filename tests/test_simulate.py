"""``agebot simulate``: refusals before anything starts, the trace analysis, the full run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from cellproc import trace_array

from agebot_core.kinematics import forward_kinematics
from agebot_core.params import DEFAULT_PARAMS
from agebot_core.units import joints_to_display, x_to_display
from server.cli import simulate
from server.controller.trace import TraceRecorder, csv_from_raw, raw_columns
from server.recipes import RECIPES_DIR

SMALL = """\
recipe: small
tool: {z: 120}
points:
  home: {frame: ACS, joints: [600, 0, 60, 30, 63.639, 63.639, 63.639]}
  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}
steps:
  - ptp: {to: above_wash, speed: 60%}
  - chamber:
      name: washing
      steps:
        - lin: {to: {frame: PCS, X: [0, -150, 0, 90, 0, 0, 0]}, speed: 200}
        - dwell: 1.0
        - lin: {to: above_wash, speed: 200}
  - ptp: {to: home}
"""


def test_a_refused_recipe_runs_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                       ) -> None:
    """The check (beside the cell's start) refuses a recipe that hits a wall: exit 1, the
    report, no run and no report file."""
    path = RECIPES_DIR / "broken" / "check" / "wall-collision.yaml"
    report = tmp_path / "report.json"
    assert simulate.main([str(path), "--inproc-drives", "--no-progress",
                          "--report", str(report)]) == 1
    out = capsys.readouterr().out
    assert "collision" in out and "nothing was run" in out
    assert not report.exists()


def test_a_recipe_error_starts_nothing(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    started: list[object] = []
    monkeypatch.setattr(simulate, "Cell", lambda *a, **k: started.append(a))
    bad = tmp_path / "bad.yaml"
    bad.write_text(SMALL.replace("speed: 200}", "sped: 200}", 1), encoding="utf-8")
    assert simulate.main([str(bad)]) == 1
    out = capsys.readouterr().out
    assert "sped" in out and "nothing was run" in out
    assert started == []


def test_usage_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert simulate.main([str(tmp_path / "missing.yaml")]) == 2
    assert simulate.main(["--port", "x", "r.yaml"]) == 2
    recipe = tmp_path / "small.yaml"
    recipe.write_text(SMALL, encoding="utf-8")
    assert simulate.main([str(recipe), "--points", str(tmp_path / "none.json")]) == 2
    assert simulate.main([str(recipe), "--start", "1,2,3"]) == 2
    assert capsys.readouterr().err


def test_trace_summary_finds_following_errors_and_violations() -> None:
    rec = TraceRecorder()
    q0 = np.array([0.6, 0.0, 1.0, 0.5, 0.0636, 0.0636, 0.0636])
    for k in range(400):
        cmd = q0.copy()
        cmd[0] += 0.1 * k * 0.0005  # d1 at 0.1 m/s
        ferr = np.zeros(7)
        ferr[2] = 1e-4 * np.sin(k / 50)
        rec.measured(cmd, np.zeros(3), np.zeros(7), ferr, np.full(7, 5))
        rec.add(np.array([k * 0.0005]), cmd[None])
    out = rec.summary()
    assert out["samples"] == 400 and out["duration_s"] == pytest.approx(0.1995)
    assert out["limit_violations"] == 0
    assert out["max_following_error"]["th2_ferr_deg"] == pytest.approx(
        np.degrees(1e-4), rel=1e-3)
    fast = TraceRecorder()
    for k in range(400):
        cmd = q0.copy()
        cmd[0] += 2.0 * k * 0.0005  # 2 m/s: over the 1.5 m/s of d1
        fast.measured(cmd, np.zeros(3), np.zeros(7), np.zeros(7), np.full(7, 5))
        fast.add(np.array([k * 0.0005]), cmd[None])
    bad = fast.summary()
    assert bad["limit_violations"] >= 1
    assert any(v["kind"] == "velocity" and v["axis"] == "d1" for v in bad["violations"])


def test_a_small_recipe_runs_through_the_stack(tmp_path: Path) -> None:
    recipe = tmp_path / "small.yaml"
    recipe.write_text(SMALL, encoding="utf-8")
    report_path, trace_path = tmp_path / "report.json", tmp_path / "trace.csv"
    code = simulate.main([str(recipe), "--inproc-drives", "--no-progress", "--timeout", "120",
                          "--report", str(report_path), "--trace", str(trace_path)])
    assert code == 0
    report = json.loads(report_path.read_text())
    assert report["limit_violations"] == 0 and report["outcome"] == "completed"
    assert report["cycle_time_s"] > 2.0 and report["real_time_factor"] > 1.0
    # the factor's window is the motion: the whole cycle, without planning and recording
    assert report["virtual_span_s"] == pytest.approx(report["cycle_time_s"], abs=0.13)  # a frame
    assert report["planning_wall_s"] >= 0.0 and report["recording_wall_s"] >= 0.0
    assert report["real_time_factor_with_planning"] < report["real_time_factor"]
    assert set(report["max_following_error"]) == {f"{a}_ferr_{u}" for a, u in zip(
        ("d1", "th1", "th2", "th3", "l1", "l2", "l3"),
        ("mm", "deg", "deg", "deg", "mm", "mm", "mm"), strict=True)}
    assert trace_path.read_text().startswith("t_s,")


def test_trace_x_commanded_is_the_forward_kinematics_of_every_row(tmp_path: Path) -> None:
    # X commanded is computed in batch when the trace is read, from a wrist start per row
    rec = TraceRecorder(DEFAULT_PARAMS)
    q0 = np.array([0.6, 0.2, 1.0, 0.5, 0.060, 0.066, 0.0636])
    rows = []
    rec.measured(q0, forward_kinematics(q0), np.zeros(7), np.zeros(7), np.full(7, 5))
    for k in range(8200):  # more than one CSV chunk and one block of rows
        cmd = q0 + np.array([1e-4, 1e-3, -1e-3, 2e-3, 1e-5, -1e-5, 2e-5]) * (k % 450)
        rows.append(cmd)
        rec.add(np.array([k * 0.0005]), cmd[None])
        if k % 8 == 7:  # the controller's X commanded lags by up to one loop
            rec.measured(cmd, forward_kinematics(cmd), np.zeros(7), np.zeros(7), np.full(7, 5))
    header, table = trace_array(rec.to_csv())
    expected = x_to_display(forward_kinematics(np.array(rows)))
    cols = [i for i, name in enumerate(header) if "_cmd_" in name][7:14]
    assert header[cols[0]] == "x_cmd_mm" and len(cols) == 7
    np.testing.assert_allclose(table[:, cols], expected, atol=1e-9)
    np.testing.assert_allclose(rec.as_array()[:, cols], expected, atol=1e-9)
    np.testing.assert_allclose(table[:, 1:8], joints_to_display(np.array(rows)), rtol=1e-15)
    states = [header.index(f"{a}_state") for a in ("d1", "th1", "th2", "th3", "l1", "l2",
                                                      "l3")]
    assert len(rec) == 8200 and (table[:, states] == 5).all()
    # a recipe run's trace: rows dumped by the controller, the CSV made from them elsewhere
    raw = rec.dump_raw(tmp_path / "run.raw")
    assert raw.stat().st_size == 8200 * len(raw_columns()) * 8
    summary = rec.summary()
    csv, from_raw = csv_from_raw(raw, tmp_path / "run.csv", DEFAULT_PARAMS)
    assert csv.read_text(encoding="utf-8") == rec.to_csv() and not raw.exists()
    assert from_raw == summary and summary["samples"] == 8200


def test_taught_points_reach_the_simulated_cell(tmp_path: Path) -> None:
    """A recipe that names a taught point (``--points``) runs: the cell's own check of the
    upload finds the point in its scratch store."""
    recipe = tmp_path / "taught.yaml"
    recipe.write_text(SMALL.replace(
        "  above_wash: {frame: PCS, pcs: washing, X: [0, 150, 0, 90, 0, 0, 0]}\n", ""),
        encoding="utf-8")
    points = tmp_path / "points.json"
    points.write_text(json.dumps({"above_wash": {
        "frame": "PCS", "pcs": "washing", "values": [0, 150, 0, 90, 0, 0, 0], "elbow": 1}}))
    report_path = tmp_path / "report.json"
    code = simulate.main([str(recipe), "--points", str(points), "--inproc-drives",
                          "--no-progress", "--timeout", "120", "--report", str(report_path)])
    assert code == 0
    assert json.loads(report_path.read_text())["outcome"] == "completed"
