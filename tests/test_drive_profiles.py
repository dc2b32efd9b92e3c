"""Reference motions for the drive tests (jerk-limited PTPs by ruckig), and their check."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from server.drives.params import SAMPLE_PERIOD

LIMITS = {"d1": (1.5, 3.0, 30.0), "th": (2.0, 6.0, 60.0), "l": (0.5, 5.0, 100.0)}
"""Axis limits of docs/architecture.md "Axis and TCP limits": v, a, j [SI]."""


def limits(axis: str) -> tuple[float, float, float]:
    """``(max_velocity, max_acceleration, max_jerk)`` of ``axis`` [SI]."""
    return LIMITS["d1" if axis == "d1" else "th" if axis.startswith("th") else "l"]


def ptp(start: float, goal: float, v: float, a: float, j: float, hold: int = 0) -> np.ndarray:
    """Time-optimal jerk-limited PTP sampled at 2 kHz, then ``hold`` samples at the goal.

    Returns:
        Array (n, 3): position, velocity, acceleration at the end of each 0.5 ms sample.
    """
    return ptp_multi([start], [goal], [(v, a, j)], hold)[:, 0, :]


def ptp_multi(start: Sequence[float], goal: Sequence[float],
              lims: Sequence[tuple[float, float, float]], hold: int = 0) -> np.ndarray:
    """Synchronized multi-axis PTP: array (n, axes, 3)."""
    n = len(start)
    otg = Ruckig(n, SAMPLE_PERIOD)
    inp, out = InputParameter(n), OutputParameter(n)
    inp.current_position = list(start)
    inp.target_position = list(goal)
    inp.max_velocity = [x[0] for x in lims]
    inp.max_acceleration = [x[1] for x in lims]
    inp.max_jerk = [x[2] for x in lims]
    rows = []
    while True:
        res = otg.update(inp, out)
        rows.append(np.array([out.new_position, out.new_velocity, out.new_acceleration]).T)
        out.pass_to_input(inp)
        if res == Result.Finished:
            break
    rows += [np.stack([np.asarray(goal, float), np.zeros(n), np.zeros(n)], axis=1)] * hold
    return np.array(rows)


def hold(position: float, count: int) -> np.ndarray:
    """``count`` samples standing at ``position``."""
    out = np.zeros((count, 3))
    out[:, 0] = position
    return out


def play(drive: object, samples: np.ndarray, frame: int = 8) -> list[object]:
    """Feed ``samples`` to a :class:`~server.drives.drive.Drive` in frames; actuals per frame."""
    acts = []
    for s in range(0, samples.shape[0], frame):
        drive.advance(samples[s:s + frame])  # type: ignore[attr-defined]
        acts.append(drive.actual())  # type: ignore[attr-defined]
    return acts


def test_reference_profiles_respect_the_axis_limits() -> None:
    for axis in ("d1", "th2", "l3"):
        v, a, j = limits(axis)
        samples = ptp(0.0, 0.3, v, a, j, hold=10)
        assert samples[-1, 0] == 0.3 and samples[-1, 1] == 0.0
        assert np.max(np.abs(samples[:, 1])) <= v * (1 + 1e-9)
        assert np.max(np.abs(samples[:, 2])) <= a * (1 + 1e-9)
        assert np.max(np.abs(np.diff(samples[:, 2]))) <= j * SAMPLE_PERIOD * (1 + 1e-6)
        assert np.allclose(hold(0.3, 4)[:, 0], 0.3)
