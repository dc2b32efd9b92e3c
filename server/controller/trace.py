"""2 kHz trace of the controller as CSV with unit-bearing column names (full float precision)."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import TextIO

import numpy as np

from agebot_core.params import AXIS_NAMES, X_NAMES
from agebot_core.units import joint_unit, joints_to_display, x_to_display, x_unit

CSV_CHUNK_ROWS = 200
"""Rows formatted between two hand-overs of the GIL."""


def trace_columns() -> list[str]:
    """``t_s``, commanded and actual joints, X commanded and measured, following errors,
    drive states."""
    cols = ["t_s"]
    cols += [f"{a}_cmd_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{a}_act_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{n}_cmd_{x_unit(i)}" for i, n in enumerate(X_NAMES)]
    cols += [f"{n}_act_{x_unit(i)}" for i, n in enumerate(X_NAMES)]
    cols += [f"{a}_ferr_{joint_unit(i)}" for i, a in enumerate(AXIS_NAMES)]
    cols += [f"{a}_state" for a in AXIS_NAMES]
    return cols


class TraceRecorder:
    """Collects one row per 0.5 ms cycle in SI and writes CSV in mm/deg."""

    def __init__(self, max_rows: int = 2_000_000) -> None:
        self.max_rows = max_rows
        self._rows: list[np.ndarray] = []
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, t: float, cmd: np.ndarray, act: np.ndarray, x_cmd: np.ndarray,
            x_act: np.ndarray, ferr: np.ndarray, states: np.ndarray) -> None:
        """One cycle: joints [m, rad], X [m, rad], following errors [m, rad], CiA 402 states."""
        if len(self._rows) >= self.max_rows:
            self.dropped += 1
            return
        self._rows.append(np.concatenate([[t], cmd, act, x_cmd, x_act, ferr, states]))

    def as_array(self) -> np.ndarray:
        """Rows in display units (mm, deg), shape (n, columns)."""
        if not self._rows:
            return np.zeros((0, len(trace_columns())))
        return _to_display(np.array(self._rows))

    def to_csv(self) -> str:
        """The trace as CSV text (17 significant digits: every float round-trips)."""
        buf = io.StringIO()
        self.write_csv(buf)
        return buf.getvalue()

    def write_csv(self, out: TextIO) -> None:
        """Write the CSV to ``out``, a chunk of rows at a time, giving the GIL back in between.

        This runs in an API thread of the controller's process, beside the 2 kHz loop:
        formatting float by float in Python, then writing one 11 MB string, held the loop up
        for 200-450 ms at the end of a 10 s recipe run.
        """
        columns = trace_columns()
        out.write(",".join(columns) + "\n")
        fmt = ",".join(["%.17g"] * 36 + ["%d"] * (len(columns) - 36))
        for start in range(0, len(self._rows), CSV_CHUNK_ROWS):
            chunk = _to_display(np.array(self._rows[start:start + CSV_CHUNK_ROWS]))
            np.savetxt(out, chunk, fmt=fmt)
            time.sleep(0)  # let the loop thread take the GIL

    def save(self, path: Path | str) -> Path:
        """Write the CSV file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", encoding="utf-8") as f:
            self.write_csv(f)
        return path


def _to_display(raw: np.ndarray) -> np.ndarray:
    """Trace rows (SI units) to display units (mm, deg); states stay as they are."""
    out = raw.copy()
    out[:, 1:8] = joints_to_display(raw[:, 1:8])
    out[:, 8:15] = joints_to_display(raw[:, 8:15])
    out[:, 15:22] = x_to_display(raw[:, 15:22])
    out[:, 22:29] = x_to_display(raw[:, 22:29])
    out[:, 29:36] = joints_to_display(raw[:, 29:36])
    return out
