"""2 kHz trace of the controller as CSV with unit-bearing column names (full float precision)."""

from __future__ import annotations

import argparse
import io
import json
import math
import re
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from agebot_core.checks.limits import check_trajectory
from agebot_core.checks.preflight import DT
from agebot_core.kinematics import pm_forward_codes, tcp_pose
from agebot_core.kinematics._xp import ARRAY
from agebot_core.kinematics.sm import sm_forward_xp
from agebot_core.params import AXIS_NAMES, DEFAULT_PARAMS, X_NAMES, RobotParams
from agebot_core.planning import MotionProgram
from agebot_core.planning.program import CP_SEGMENTS, Dwell
from agebot_core.units import joint_unit, joints_to_display, x_to_display, x_unit

TRACE_KEEP_RUNS = 100
"""Most recipe runs whose 2 kHz trace file is kept (``agebot serve --trace-keep-runs``)."""
TRACE_BUDGET_MB = 2048.0
"""Most disk space [MiB] that the kept run traces may take (``--trace-budget-mb``); a trace
is ~1.3 MB per second of run (the degreasing example's 94 s: 120 MB)."""
_RUN_TRACE = re.compile(r"run-(\d+)\.csv")


def add_trace_arguments(parser: argparse.ArgumentParser) -> None:
    """``--trace-keep-runs`` and ``--trace-budget-mb`` (``agebot serve`` and the controller)."""
    def at_least(kind: type[int] | type[float], low: float) -> Callable[[str], float]:
        def parse(text: str) -> float:
            try:
                value = kind(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
            if not value >= low or not math.isfinite(value):
                raise argparse.ArgumentTypeError(f"{text} must be a number >= {low:g}")
            return value
        return parse

    parser.add_argument("--trace-keep-runs", type=at_least(int, 1), default=TRACE_KEEP_RUNS,
                        metavar="N", help="keep the 2 kHz traces of the last N recipe runs "
                                          "(default %(default)s)")
    parser.add_argument("--trace-budget-mb", type=at_least(float, 1.0),
                        default=TRACE_BUDGET_MB, metavar="MB",
                        help="most disk space of the kept run traces (default %(default)s MiB)")


def prune_run_traces(trace_dir: Path, keep_runs: int = TRACE_KEEP_RUNS,
                     budget_mb: float = TRACE_BUDGET_MB) -> list[int]:
    """Delete the oldest run traces (``run-<id>.csv``) beyond ``keep_runs`` files or
    ``budget_mb`` in all; the newest one always stays. Returns the run ids deleted."""
    found = []
    for path in trace_dir.glob("run-*.csv"):
        match = _RUN_TRACE.fullmatch(path.name)
        if match is not None:
            found.append((int(match.group(1)), path))
    found.sort(reverse=True)  # newest run first
    budget = budget_mb * 1024.0 * 1024.0
    used = 0.0
    deleted = []
    for k, (run_id, path) in enumerate(found):
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            continue
        used += size
        if k == 0 or (k < keep_runs and used <= budget):
            continue
        path.unlink(missing_ok=True)
        deleted.append(run_id)
    return deleted


CSV_CHUNK_ROWS = 200
"""Rows formatted between two hand-overs of the GIL."""


def raw_columns() -> list[str]:
    """Columns of a recorded row (the recorder's layout, SI): ``t_s``, commanded and actual
    joints, X commanded and measured, following errors, drive states, ``segment`` (the program
    segment being executed, -1 when none)."""
    cols = ["t_s"]
    cols += [f"{a}_cmd_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{a}_act_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{n}_cmd_{x_unit(i)}" for i, n in enumerate(X_NAMES)]
    cols += [f"{n}_act_{x_unit(i)}" for i, n in enumerate(X_NAMES)]
    cols += [f"{a}_ferr_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{a}_state" for a in AXIS_NAMES]
    return [*cols, "segment"]


def trace_columns() -> list[str]:
    """Columns of the CSV: :func:`raw_columns`, then the programmed TCP speed of the segment
    (``prog_speed_mm_s``, empty (NaN) outside a CP move) and the TCP position commanded and
    measured (``tcp_x_cmd_mm`` ... ``tcp_z_act_mm``, with the trace's tool). Columns only
    ever come at the end: a reader that takes them by name reads older traces too."""
    tcp = [f"tcp_{c}_{kind}_mm" for kind in ("cmd", "act") for c in "xyz"]
    return [*raw_columns(), "prog_speed_mm_s", *tcp]


RAW_COLUMNS = len(raw_columns())
SEGMENT = RAW_COLUMNS - 1
"""Index of the ``segment`` column."""


def segment_speeds(program: MotionProgram) -> np.ndarray:
    """Programmed TCP speed [mm/s] of each segment of ``program``: a CP move's ``speed``, 0 for
    a dwell, NaN for a PTP (a fraction of the axis limits, no TCP speed) and a marker."""
    out = np.full(len(program.segments), np.nan)
    for k, seg in enumerate(program.segments):
        if isinstance(seg, CP_SEGMENTS):
            out[k] = float(seg.speed) * 1e3
        elif isinstance(seg, Dwell):
            out[k] = 0.0
    return out


BLOCK_ROWS = 8192
"""Rows per preallocated block of the recorder (about 2.8 MB)."""


class TraceRecorder:
    """Collects one row per 0.5 ms cycle in SI and writes CSV in mm/deg.

    The measured part of a row (joints, X measured, following errors, drive states) changes
    only when actuals come in: :meth:`measured` keeps it, and :meth:`add` (every frame) writes
    the time and the commanded joints beside it into a preallocated block. X commanded is not
    computed in the 2 kHz cycle either: a row keeps a start for the wrist's Newton iteration
    (the controller's last X commanded, at most one loop old), and the forward kinematics of
    every row runs in batch when the trace is read.
    """

    def __init__(self, params: RobotParams = DEFAULT_PARAMS, max_rows: int = 2_000_000) -> None:
        self.params = params
        self.max_rows = max_rows
        self._blocks: list[np.ndarray] = []
        self._rows = 0
        self._measured = np.zeros(RAW_COLUMNS)
        self._measured[36:43] = -1.0
        self._measured[SEGMENT] = -1.0
        self.dropped = 0
        self.segment_speeds: np.ndarray | None = None
        """Programmed speed [mm/s] per program segment (:func:`segment_speeds`) for the CSV's
        ``prog_speed_mm_s``; None: that column stays empty."""

    def __len__(self) -> int:
        return self._rows

    def measured(self, act: np.ndarray, wrist_hint: np.ndarray, x_act: np.ndarray,
                 ferr: Sequence[float] | np.ndarray, states: Sequence[int] | np.ndarray,
                 segment: int = -1) -> None:
        """The measured part of the next rows: joints [m, rad], a start of the wrist FK of the
        commanded joints (``[alpha, beta, gamma]`` or a whole X [rad]: its last three values),
        X measured [m, rad], following errors [m, rad], CiA 402 states (-1: no actual), the
        program segment being executed (-1: none; given once per frame, so it changes up to a
        frame late)."""
        m = self._measured
        m[8:15] = act
        m[19:22] = np.asarray(wrist_hint, dtype=float)[-3:]
        m[22:29] = x_act
        m[29:36] = ferr
        m[36:43] = states
        m[SEGMENT] = segment

    def add(self, t: np.ndarray, cmd: np.ndarray) -> None:
        """Cycles: times [s] (m,) and commanded joints [m, rad] (m, 7), beside the last
        measured part."""
        m = int(t.shape[0])
        done = 0
        while done < m:
            n = self._rows
            if n >= self.max_rows:
                self.dropped += m - done
                return
            k = n % BLOCK_ROWS
            if k == 0:
                self._blocks.append(np.empty((BLOCK_ROWS, self._measured.shape[0])))
            take = min(m - done, BLOCK_ROWS - k, self.max_rows - n)
            rows = self._blocks[-1][k:k + take]
            rows[:] = self._measured
            rows[:, 0] = t[done:done + take]
            rows[:, 1:8] = cmd[done:done + take]
            self._rows = n + take
            done += take

    def _raw(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` in SI, X commanded still empty (a copy)."""
        stop = self._rows if stop is None else min(stop, self._rows)
        if stop <= start:
            return np.zeros((0, RAW_COLUMNS))
        parts = []
        for b in range(start // BLOCK_ROWS, (stop - 1) // BLOCK_ROWS + 1):
            lo = max(start - b * BLOCK_ROWS, 0)
            hi = min(stop - b * BLOCK_ROWS, BLOCK_ROWS)
            parts.append(self._blocks[b][lo:hi])
        return np.concatenate(parts)

    def summary(self) -> dict[str, Any]:
        """:func:`trace_summary` of the rows recorded so far."""
        return trace_summary(self._raw(), self.params)

    def as_array(self) -> np.ndarray:
        """Rows as in the CSV (display units: mm, deg), shape (n, len(trace_columns()))."""
        return _csv_rows(self._raw(), self.params, self.segment_speeds)

    def dump_raw(self, path: Path | str) -> Path:
        """Write the rows as they are (SI, X commanded still empty) to a binary file of
        float64, block by block; :func:`csv_from_raw` makes the CSV from it in another process.

        ``ndarray.tofile`` writes with the GIL released, so the 2 kHz loop beside it keeps
        its cycle: formatting the CSV here (FK of every row, then text) took it from the loop
        for 10-14 ms at a time at the end of each recipe run.
        """
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            for b, block in enumerate(self._blocks):
                block[:min(BLOCK_ROWS, self._rows - b * BLOCK_ROWS)].tofile(f)
        return path

    def to_csv(self) -> str:
        """The trace as CSV text (17 significant digits: every float round-trips)."""
        buf = io.StringIO()
        self.write_csv(buf)
        return buf.getvalue()

    def write_csv(self, out: TextIO) -> None:
        """Write the CSV to ``out``, a chunk of rows at a time, giving the GIL back in between
        (in the controller's process, beside the 2 kHz loop: formatting float by float, then
        writing one 11 MB string, held the loop up for 200-450 ms after a 10 s run). A recipe
        run's trace goes through :meth:`dump_raw` and :func:`csv_from_raw` instead."""
        _write_rows(out, self._raw, self._rows, self.params, self.segment_speeds)

    def save(self, path: Path | str) -> Path:
        """Write the CSV file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", encoding="utf-8") as f:
            self.write_csv(f)
        return path


def trace_summary(rows: np.ndarray, params: RobotParams = DEFAULT_PARAMS) -> dict[str, Any]:
    """What a run's trace says in a few numbers, from its SI rows (the recorder's layout).

    Returns:
        ``samples``; ``duration_s`` (first to last row [s]); ``max_following_error``: the
        largest |following error| of each axis, keyed by its CSV column (``th2_ferr_deg``),
        in mm or deg; ``limit_violations`` and ``violations``: what
        :func:`~agebot_core.checks.limits.check_trajectory` finds in the commanded joints
        (one entry per kind and axis).
    """
    columns = trace_columns()
    if rows.shape[0] < 1:
        return {"samples": 0, "duration_s": 0.0, "max_following_error": {},
                "limit_violations": 0, "violations": []}
    peak = np.max(np.abs(joints_to_display(rows[:, 29:36])), axis=0)
    violations = check_trajectory(rows[:, 1:8], DT, params)
    return {"samples": int(rows.shape[0]), "duration_s": float(rows[-1, 0] - rows[0, 0]),
            "max_following_error": {columns[29 + i]: float(v) for i, v in enumerate(peak)},
            "limit_violations": len(violations),
            "violations": [v.as_dict() for v in violations]}


def csv_from_raw(raw_path: Path | str, csv_path: Path | str | None,
                 params: RobotParams = DEFAULT_PARAMS,
                 speeds: np.ndarray | None = None) -> tuple[Path | None, dict[str, Any]]:
    """Write the CSV of a :meth:`TraceRecorder.dump_raw` file to ``csv_path`` (none when it
    is None) and delete the raw file (runs in the recipe worker process); returns the path
    and the :func:`trace_summary` of the rows. ``params`` carry the run's tool (the TCP
    columns), ``speeds`` the programmed speed per segment (:func:`segment_speeds`)."""
    raw_path = Path(raw_path)
    rows = np.fromfile(raw_path, dtype=np.float64).reshape(-1, RAW_COLUMNS)
    summary = trace_summary(rows, params)
    if csv_path is not None:
        csv_path = Path(csv_path)
        csv_path.parent.mkdir(parents=True, exist_ok=True)
        with csv_path.open("w", encoding="utf-8") as f:
            _write_rows(f, lambda start, stop: rows[start:stop].copy(), rows.shape[0], params,
                        speeds)
    raw_path.unlink()
    return csv_path, summary


def _write_rows(out: TextIO, raw: Callable[[int, int], np.ndarray], count: int,
                params: RobotParams, speeds: np.ndarray | None = None) -> None:
    """The CSV header and ``count`` rows; ``raw(start, stop)`` gives a copy of SI rows."""
    columns = trace_columns()
    out.write(",".join(columns) + "\n")
    ints = RAW_COLUMNS - 36  # drive states and the segment
    fmt = ",".join(["%.17g"] * 36 + ["%d"] * ints + ["%.17g"] * (len(columns) - 36 - ints))
    for start in range(0, count, CSV_CHUNK_ROWS):
        chunk = _csv_rows(raw(start, start + CSV_CHUNK_ROWS), params, speeds)
        np.savetxt(out, chunk, fmt=fmt)
        time.sleep(0)  # in the controller's process: let the loop thread take the GIL


def _csv_rows(raw: np.ndarray, params: RobotParams, speeds: np.ndarray | None) -> np.ndarray:
    """SI rows (the recorder's layout) to the CSV's rows: X commanded filled in, display
    units, the programmed speed of each row's segment and the TCP positions."""
    rows = _to_display(_with_x_cmd(raw, params))
    prog = np.full(len(rows), np.nan)
    if speeds is not None and len(speeds) and len(rows):
        seg = rows[:, SEGMENT].astype(int)
        known = (seg >= 0) & (seg < len(speeds))
        prog[known] = speeds[seg[known]]
    tcp = np.zeros((len(rows), 6))
    if len(rows):
        tcp[:, :3] = tcp_pose(raw[:, 15:22], params)[:, :3, 3] * 1e3
        tcp[:, 3:] = tcp_pose(raw[:, 22:29], params)[:, :3, 3] * 1e3
    return np.column_stack([rows, prog, tcp])


def _with_x_cmd(raw: np.ndarray, params: RobotParams) -> np.ndarray:
    """Fill the X commanded columns of ``raw`` (SI rows, in place) from their commanded joints.

    Where the wrist's Newton does not converge (never on a planned path), the row keeps its
    start, as the controller's own X commanded would.
    """
    if raw.shape[0] == 0:
        return raw
    cmd = raw[:, 1:8]
    x, y, z, phi = sm_forward_xp(cmd[:, 0], cmd[:, 1], cmd[:, 2], cmd[:, 3], params, ARRAY)
    hint = raw[:, 19:22]
    result = pm_forward_codes(cmd[:, 4:7], params, x0=hint)
    ok = (np.asarray(result.status) == 0)[:, None]
    raw[:, 15:22] = np.column_stack([x, y, z, phi, np.where(ok, result.x_p, hint)])
    return raw


def _to_display(raw: np.ndarray) -> np.ndarray:
    """Trace rows (SI units) to display units (mm, deg); states stay as they are."""
    out = raw.copy()
    out[:, 1:8] = joints_to_display(raw[:, 1:8])
    out[:, 8:15] = joints_to_display(raw[:, 8:15])
    out[:, 15:22] = x_to_display(raw[:, 15:22])
    out[:, 22:29] = x_to_display(raw[:, 22:29])
    out[:, 29:36] = joints_to_display(raw[:, 29:36])
    return out


READ_CHUNK_BYTES = 1 << 20


def read_trace_rows(path: Path | str, points: int) -> dict[str, Any]:
    """Every k-th row of a trace CSV, so that at most ``points`` remain (the first and the
    last row always), for a client to plot and replay; runs in the recipe worker process.

    Only the kept lines are parsed: the degreasing example's 120 MB file is counted and read
    in about a second. Columns are those of the file's header (an older trace has fewer).

    Returns:
        ``columns``, ``rows`` (lists of floats in the file's units; None where the file has
        no finite number, e.g. ``prog_speed_mm_s`` outside a CP move: JSON has no NaN),
        ``samples`` (rows in the file) and ``every`` (k).
    """
    path = Path(path)
    with path.open("rb") as f:
        header = f.readline().decode("utf-8").strip()
        lines = 0
        last_newline = True
        while chunk := f.read(READ_CHUNK_BYTES):
            lines += chunk.count(b"\n")
            last_newline = chunk.endswith(b"\n")
        samples = lines + (0 if last_newline else 1)
    columns = header.split(",") if header else []
    every = max(1, math.ceil(max(samples - 1, 0) / max(points - 1, 1)))
    rows: list[list[float | None]] = []
    with path.open("rb") as f:
        f.readline()
        for k, line in enumerate(f):
            if k % every == 0 or k == samples - 1:
                rows.append([_finite(v) for v in line.decode("utf-8").split(",")])
    return {"columns": columns, "rows": rows, "samples": samples, "every": every}


def _finite(field: str) -> float | None:
    """A CSV field as a float, None when it is empty or not finite."""
    try:
        value = float(field)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def read_trace_json(path: Path | str, points: int) -> dict[str, Any]:
    """:func:`read_trace_rows` with the rows as JSON text, rounded to 6 decimals (1 nm,
    1 µdeg): made in the worker process, so that the API's reply never formats ~10^5 floats
    beside the controller's loop."""
    out = read_trace_rows(path, points)
    rows = [[None if v is None else round(v, 6) for v in row] for row in out["rows"]]
    out["rows"] = json.dumps(rows, allow_nan=False, separators=(",", ":"))
    return out
