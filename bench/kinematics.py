"""Kinematics benchmarks: ik_single, ik_batch, fk_single, pm_fk, pm_observer."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
from scipy.optimize import least_squares

from agebot_core.kinematics import (
    PMObserver,
    forward_kinematics,
    inverse_kinematics,
    inverse_kinematics_codes,
    pm_forward_codes,
    pm_inverse,
    pm_inverse_jacobian,
)
from agebot_core.params import DEFAULT_PARAMS

_POSE = np.array([-1.3, 0.7, 1.7, math.pi / 2, 0.15, -0.1, 0.2])


def per_call_us(fn: Callable[[], object], number: int, repeat: int = 5) -> float:
    """Median over ``repeat`` runs of the mean time of one call [µs]."""
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        runs.append((time.perf_counter() - t0) / number * 1e6)
    return float(np.median(runs))


def reachable_poses(n: int, seed: int = 0) -> np.ndarray:
    """``n`` random X in the working volume (both sides of the chambers), shape (n, 7)."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([
        rng.uniform(-1.5, -0.3, n), rng.uniform(0.3, 1.5, n), rng.uniform(0.2, 5.8, n),
        rng.uniform(1.2, 2.0, n), rng.uniform(-0.25, 0.25, n), rng.uniform(-0.25, 0.25, n),
        rng.uniform(-0.4, 0.4, n),
    ])
    _, status = inverse_kinematics_codes(x)
    return x[status == 0]


def run() -> list[dict]:
    p = DEFAULT_PARAMS
    rows: list[dict] = []
    rows.append({"name": "ik_single", "value": per_call_us(lambda: inverse_kinematics(_POSE),
                                                           20000), "unit": "us", "target": 10})
    batch = np.tile(reachable_poses(20000), (6, 1))[:100_000]
    t_batch = per_call_us(lambda: inverse_kinematics_codes(batch), 5, repeat=3) * 1e-6
    rows.append({"name": "ik_batch", "value": len(batch) / t_batch, "unit": "poses/s",
                 "batch": len(batch), "target": 1e6})
    theta = inverse_kinematics(_POSE)
    rows.append({"name": "fk_single", "value": per_call_us(lambda: forward_kinematics(theta),
                                                           5000), "unit": "us", "target": 30})

    lengths = pm_inverse(_POSE[4:])
    ours = pm_forward_codes(lengths)

    def peer() -> np.ndarray:
        return least_squares(lambda x: pm_inverse(x, p) - lengths, np.zeros(3),
                             jac=lambda x: pm_inverse_jacobian(x, p), xtol=1e-15, ftol=1e-15,
                             gtol=1e-15, method="lm").x

    t_ours = per_call_us(lambda: pm_forward_codes(lengths), 5000)
    t_peer = per_call_us(peer, 200)
    peer_res = float(np.max(np.abs(pm_inverse(peer()) - lengths)))
    rows.append({"name": "pm_fk", "value": t_ours, "unit": "us", "iterations": ours.iterations,
                 "residual_m": float(ours.residual), "peer": "scipy.optimize.least_squares(lm)",
                 "peer_value": t_peer, "peer_residual_m": peer_res, "ratio": t_ours / t_peer,
                 "target": "ratio <= 0.1 and <= 50 us"})

    rows.append({"name": "pm_observer", **observer_tracking(p), "unit": "rad", "target": 1e-8})
    return rows


def observer_tracking(p=DEFAULT_PARAMS, seconds: float = 10.0, dt: float = 0.0005) -> dict:
    """Max error of :class:`PMObserver` tracking a moving wrist sampled at 2 kHz."""
    t = np.arange(0.0, seconds, dt)
    amp, freq = np.array([0.3, 0.2, 0.4]), np.array([0.5, 0.7, 0.3]) * 2 * np.pi
    truth = amp * np.sin(np.outer(t, freq))
    rate = amp * freq * np.cos(np.outer(t, freq))
    lengths = pm_inverse(truth, p)
    rates = np.einsum("nij,nj->ni", pm_inverse_jacobian(truth, p), rate)
    obs = PMObserver(p, x0=(0.05, -0.05, 0.05), dt=dt)
    errors = np.empty(len(t))
    t0 = time.perf_counter()
    for k in range(len(t)):
        est = obs.update(tuple(lengths[k]), tuple(rates[k]))
        errors[k] = np.max(np.abs(np.asarray(est) - truth[k]))
    step_us = (time.perf_counter() - t0) / len(t) * 1e6
    settle = int(0.01 / dt)
    return {"value": float(errors[settle:].max()), "initial_error": float(errors[0]),
            "max_speed_rad_s": float(np.abs(rate).max()), "step_us": step_us}
