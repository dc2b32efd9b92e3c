"""A past run's trace: the programmed speed and TCP columns of the CSV, reading every k-th
row (``recipes/trace``), and the HMI's conversion to charts and replay poses (pure)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agebot_core.kinematics import forward_kinematics, tcp_pose
from agebot_core.params import DEFAULT_PARAMS
from agebot_core.planning import MotionProgram
from agebot_core.planning.program import Dwell, Lin, Ptp
from server.controller.trace import (
    TraceRecorder,
    raw_columns,
    read_trace_json,
    read_trace_rows,
    segment_speeds,
    trace_columns,
)
from server.hmi.link import H_POS, H_T, H_VEL
from server.hmi.plots import MAX_POINTS
from server.hmi.runs import joints_at, rate, replay_pose, run_trace, runs_table, trace_charts

Q0 = np.array([0.6, 0.2, 1.0, 0.5, 0.0636, 0.0636, 0.0636])
D1_SPEED = 0.1
"""The belt axis of the recorded motion [m/s]: the TCP moves along MCS z at 100 mm/s."""
FRAME = 4
"""Rows per frame (the measured part and the segment are given once per frame)."""


def _recorded(rows: int = 4000) -> TraceRecorder:
    """2 s at 2 kHz: d1 at 0.1 m/s, segment 0 for the first half, segment 1 after."""
    rec = TraceRecorder(DEFAULT_PARAMS.with_tool((0.0, 0.0, 0.12, 0.0, 0.0, 0.0)))
    for k in range(0, rows, FRAME):
        t = (k + np.arange(FRAME)) * 0.0005
        cmd = np.tile(Q0, (FRAME, 1))
        cmd[:, 0] += D1_SPEED * t
        x = forward_kinematics(cmd[0])
        rec.measured(cmd[0], x, x, np.full(7, 1e-5), np.full(7, 0x27),
                     segment=0 if k < rows // 2 else 1)
        rec.add(t, cmd)
    return rec


def test_segment_speeds_are_the_programmed_tcp_speeds() -> None:
    program = MotionProgram((Ptp(tuple(Q0), speed=0.5), Lin(tuple(forward_kinematics(Q0)),
                                                             speed=0.15), Dwell(1.0)))
    speeds = segment_speeds(program)
    assert math.isnan(speeds[0]) and speeds[1] == pytest.approx(150.0) and speeds[2] == 0.0


def test_the_csv_has_the_programmed_speed_and_the_tcp_after_the_old_columns(tmp_path: Path
                                                                           ) -> None:
    rec = _recorded()
    rec.segment_speeds = np.array([120.0, np.nan])
    columns = trace_columns()
    assert columns[:len(raw_columns())] == raw_columns()  # older columns keep their place
    assert columns[43:] == ["segment", "prog_speed_mm_s", "tcp_x_cmd_mm", "tcp_y_cmd_mm",
                            "tcp_z_cmd_mm", "tcp_x_act_mm", "tcp_y_act_mm", "tcp_z_act_mm"]
    path = rec.save(tmp_path / "run-1.csv")
    found = read_trace_rows(path, 101)
    assert found["columns"] == columns and found["samples"] == 4000
    rows = np.array([[np.nan if v is None else v for v in r] for r in found["rows"]])
    every = found["every"]
    assert len(rows) <= 101 and every == math.ceil(3999 / 100)
    # the first and the last row are always there, the others every k-th
    assert rows[0, 0] == 0.0 and rows[-1, 0] == pytest.approx(3999 * 0.0005)
    np.testing.assert_allclose(rows[1:-1, 0], np.arange(1, len(rows) - 1) * every * 0.0005)
    seg = rows[:, columns.index("segment")]
    prog = rows[:, columns.index("prog_speed_mm_s")]
    assert set(seg) == {0, 1}
    assert (prog[seg == 0] == 120.0).all() and np.isnan(prog[seg == 1]).all()
    # the TCP of X commanded, with the recorder's tool (12 cm beyond the wrist)
    x_cmd = rows[:, columns.index("x_cmd_mm"):columns.index("x_cmd_mm") + 7]
    x_si = np.concatenate([x_cmd[:, :3] / 1e3, np.radians(x_cmd[:, 3:])], axis=1)
    tcp = rows[:, columns.index("tcp_x_cmd_mm"):columns.index("tcp_x_cmd_mm") + 3]
    np.testing.assert_allclose(tcp, tcp_pose(x_si, rec.params)[:, :3, 3] * 1e3, atol=1e-6)
    assert np.linalg.norm(tcp[0] - x_cmd[0, :3]) == pytest.approx(120.0, abs=1e-6)


def test_a_trace_becomes_charts_and_replay_poses(tmp_path: Path) -> None:
    rec = _recorded()
    rec.segment_speeds = np.array([100.0, 100.0])
    reply = read_trace_json(rec.save(tmp_path / "run-2.csv"), 2000)
    reply["rows"] = json.loads(reply["rows"])  # as the API client receives it
    trace = run_trace({**reply, "run": {"id": 2, "recipe_name": "r", "version": 3}})
    assert trace.duration == pytest.approx(3999 * 0.0005)
    assert trace.samples == 4000 and len(trace.rows) <= 2000
    # measured velocities from the positions; the feed measured, commanded and programmed
    middle = len(trace.rows) // 2
    assert trace.rows[middle, H_VEL][0] == pytest.approx(D1_SPEED * 1e3, rel=0.05)
    assert trace.feed[middle] == pytest.approx([100.0, 100.0, 100.0], rel=0.05)
    charts = trace_charts(trace, [0, 2])
    assert set(charts) == {"position", "velocity", "ferr", "feed"}
    for kind, data in charts.items():
        assert len(data[0]) <= MAX_POINTS and data[0][-1] == pytest.approx(trace.duration), kind
        assert all(len(series) == len(data[0]) for series in data), kind
    assert len(charts["position"]) == 1 + 2 * 2 and len(charts["feed"]) == 4
    np.testing.assert_allclose(charts["position"][1][-1], trace.rows[-1, H_POS][0])
    # the replay: joints between rows, clamped at the ends; the ghost's pose moves along
    theta, x = joints_at(trace, 1.0)
    assert theta[0] == pytest.approx((Q0[0] + D1_SPEED * 1.0) * 1e3, abs=0.2)
    assert x is not None and x[2] == pytest.approx(theta[0], abs=1e-6)  # X z = d1
    assert joints_at(trace, 99.0)[0][0] == pytest.approx(trace.rows[-1, H_POS][0])
    early, late = (replay_pose(trace, t, DEFAULT_PARAMS) for t in (0.0, 1.5))
    assert late.carriage[2] - early.carriage[2] == pytest.approx(0.15, abs=1e-3)


def test_an_older_trace_without_the_new_columns_is_still_shown() -> None:
    old = raw_columns()[:-1]  # up to the drive states
    rows = [[k * 0.01, *[600.0 + k] * 7, *[600.0 + k] * 7, *[0.0] * 28] for k in range(50)]
    trace = run_trace({"columns": old, "rows": rows, "samples": 50, "every": 1, "run": {}})
    assert np.isnan(trace.feed).all() and trace.x_act is not None
    charts = trace_charts(trace, [0])
    assert np.all(charts["feed"][1] == 0.0)  # nothing to draw: no TCP columns
    assert trace.rows[25, H_VEL][0] == pytest.approx(100.0)  # 1 mm per 10 ms
    with pytest.raises(ValueError, match="no rows"):
        run_trace({"columns": old, "rows": []})
    with pytest.raises(ValueError, match="lacks t_s or the joints"):
        run_trace({"columns": ["t_s"], "rows": [[0.0]]})


def test_rate_is_the_slope_over_the_window() -> None:
    t = np.arange(0.0, 1.0, 0.0005)
    y = np.column_stack([3.0 * t, -2.0 * t])
    np.testing.assert_allclose(rate(t, y), np.tile([3.0, -2.0], (len(t), 1)), rtol=1e-9)
    assert rate(t[:1], y[:1]).tolist() == [[0.0, 0.0]]
    assert H_T == 0


def test_the_run_list_names_recipe_version_start_who_outcome_and_cycle() -> None:
    html = runs_table([{"id": 7, "recipe_name": "hmi-short", "version": 2,
                        "started_unix_s": 1.7e9, "who": "hmi-1", "outcome": "completed",
                        "cycle_time_s": 6.25, "trace_path": "/x/run-7.csv"}], shown=7)
    for text in ("hmi-short", "<td>2</td>", "hmi-1", "completed", "6.2 s", "yes",
                 'data-run="7" class="ag-picked"'):
        assert text in html
