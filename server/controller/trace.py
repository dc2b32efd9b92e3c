"""2 kHz trace of the controller as CSV with unit-bearing column names (full float precision)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from agebot_core.params import AXIS_NAMES, X_NAMES
from agebot_core.units import joint_unit, joints_to_display, x_to_display, x_unit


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
        raw = np.array(self._rows)
        out = raw.copy()
        out[:, 1:8] = joints_to_display(raw[:, 1:8])
        out[:, 8:15] = joints_to_display(raw[:, 8:15])
        out[:, 15:22] = x_to_display(raw[:, 15:22])
        out[:, 22:29] = x_to_display(raw[:, 22:29])
        out[:, 29:36] = joints_to_display(raw[:, 29:36])
        return out

    def to_csv(self) -> str:
        """The trace as CSV text (``repr`` precision of every float)."""
        buf = io.StringIO()
        buf.write(",".join(trace_columns()) + "\n")
        data = self.as_array()
        for row in data:
            head = [repr(float(v)) for v in row[:36]]
            tail = [str(int(v)) for v in row[36:]]
            buf.write(",".join(head + tail) + "\n")
        return buf.getvalue()

    def save(self, path: Path | str) -> Path:
        """Write the CSV file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_csv(), encoding="utf-8")
        return path
