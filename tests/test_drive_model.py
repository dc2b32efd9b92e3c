"""PMSM cascade model: interpolation, closed form against the 16 kHz tick loop, tracking,
current saturation with anti-windup, brake."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_drive_profiles import hold, limits, ptp

from server.drives.model import AxisModel, hermite_matrix
from server.drives.params import (
    AXIS_NAMES,
    SAMPLE_PERIOD,
    TICK,
    DriveConfigError,
    default_drive_params,
    drive_params_from_config,
    with_changes,
)

_MODELS: dict[str, AxisModel] = {}
_Z_TOL = np.array([1e-6, 1e-6, 1e-9, 1e-6, 1e-4])
"""Rounding floor of the state [A, rad/s, rad, A, V]: the current loop amplifies 1e-12 rad
of position rounding by its gains (~1e3 A/rad)."""


def model(axis: str, position: float = 0.0) -> AxisModel:
    """A fresh model (the matrices of each axis are built once per test session)."""
    if axis not in _MODELS:
        _MODELS[axis] = AxisModel(default_drive_params(axis))
    m = _MODELS[axis]
    m.set_position(position)
    return m


def run_all(m: AxisModel, samples: np.ndarray, frame: int = 8, **kw: object) -> np.ndarray:
    """Play ``samples``; returns the position after each sample."""
    out = []
    for s in range(0, samples.shape[0], frame):
        out.append(m.run(samples[s:s + frame], **kw).position)  # type: ignore[arg-type]
    return np.concatenate(out)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-10, 10), min_size=6, max_size=6))
def test_quintic_interpolation_is_exact_for_quintics(coef: list[float]) -> None:
    poly = np.polynomial.Polynomial(coef) * 1e-3
    scale = SAMPLE_PERIOD  # evaluate the polynomial in units of one sample
    p = [poly(0.0), poly.deriv(1)(0.0) / scale, poly.deriv(2)(0.0) / scale**2,
         poly(1.0), poly.deriv(1)(1.0) / scale, poly.deriv(2)(1.0) / scale**2]
    h = hermite_matrix()
    for j in range(8):
        tau = j / 8
        pos, vel, acc = h[j] @ np.array(p)
        assert pos == pytest.approx(poly(tau), abs=1e-9)
        assert vel * scale == pytest.approx(poly.deriv(1)(tau), abs=1e-7)
        assert acc * scale**2 == pytest.approx(poly.deriv(2)(tau), abs=1e-6)


@settings(max_examples=12, deadline=None)
@given(axis=st.sampled_from(AXIS_NAMES), frac=st.floats(0.05, 0.9), frame=st.integers(1, 8))
def test_closed_form_matches_the_tick_loop(axis: str, frac: float, frame: int) -> None:
    """The closed-form chunks and the 16 kHz tick-by-tick loop compute the same system."""
    p = default_drive_params(axis)
    start = p.min_position + 0.05 * (p.max_position - p.min_position)
    goal = start + frac * 0.9 * (p.max_position - p.min_position) * 0.25
    samples = ptp(start, goal, *limits(axis), hold=40)[:1200]
    fast = model(axis, start)
    pos_fast = run_all(fast, samples, frame)
    z_fast = fast.z.copy()
    slow = model(axis, start)
    pos_slow = run_all(slow, samples, frame, closed_form=False)
    assert np.max(np.abs(pos_fast - pos_slow)) * p.ratio < 1e-9  # motor rad
    assert np.all(np.abs(z_fast - slow.z) <= _Z_TOL)


def test_try_fast_equals_run_and_leaves_state_alone_when_refused() -> None:
    m = model("th3", 0.2)
    samples = ptp(0.2, 0.6, *limits("th3"), hold=16)
    ref = AxisModel(default_drive_params("th3"), 0.2)
    refused = 0
    for s in range(0, samples.shape[0], 8):
        block = samples[s:s + 8]
        z0 = m.z.copy()
        quiet = m.try_fast(block)
        if quiet is None:
            refused += 1
            assert np.array_equal(m.z, z0)
            m.run(block)
        ref.run(block)
        assert np.all(np.abs(m.z - ref.z) <= _Z_TOL)
        if quiet is not None:
            fe_max, position = quiet
            assert position == pytest.approx(ref.position, abs=1e-12)
            assert 0.0 <= fe_max < 1e-4
    assert 1 <= refused <= 6  # friction regime changes at the start and the end


@pytest.mark.parametrize("axis", AXIS_NAMES)
def test_reference_motions_track_well_inside_the_window(axis: str) -> None:
    """A PTP over most of the range at the axis limits: following error < 5 % of the window;
    at standstill the axis settles on the target (1e-9 m or rad)."""
    p = default_drive_params(axis)
    lo, hi = p.min_position, p.max_position
    start, goal = lo + 0.1 * (hi - lo), hi - 0.1 * (hi - lo)
    samples = ptp(start, goal, *limits(axis), hold=400)
    m = model(axis, start)
    pos = run_all(m, samples)
    fe = samples[:, 0] - pos
    assert np.max(np.abs(fe)) < 0.05 * p.following_error_window
    assert abs(fe[-1]) < 1e-9
    assert abs(m.velocity) < 1e-8
    assert np.all(np.isfinite(pos))


def test_constant_load_torque_is_rejected_at_standstill() -> None:
    p = with_changes(default_drive_params("th2"), load_torque=0.5)
    m = AxisModel(p, 0.0)
    pos = run_all(m, hold(0.0, 1000))
    assert abs(pos[-1]) < 1e-9  # the speed integrator carries the load
    assert m.current == pytest.approx(-0.5 / p.torque_constant, rel=1e-6)
    assert np.max(np.abs(pos)) < 0.1 * p.following_error_window


def test_current_saturation_with_anti_windup() -> None:
    """A PTP that needs more current than allowed: the current is clamped, the integrator
    stays bounded, and the axis still lands on the target without overshoot."""
    p = with_changes(default_drive_params("th2"), max_current=0.7)  # the profile needs 0.74 A
    m = AxisModel(p, 0.0)
    samples = ptp(0.0, 0.5, *limits("th2"), hold=1000)
    peaks, xv, pos, ticked = [], [], [], 0
    for s in range(0, samples.shape[0], 8):
        tr = m.run(samples[s:s + 8])
        peaks.append(tr.peak_current.max())
        xv.append(np.abs(tr.states[:, 3]).max())
        pos.append(tr.position)
        ticked += tr.ticked
    position = np.concatenate(pos)
    assert 0.999 * p.max_current <= max(peaks) <= 1.01 * p.max_current
    assert ticked > 100  # the saturated samples ran tick by tick
    assert max(xv) <= p.max_current
    assert np.max(np.abs(samples[:, 0] - position)) > 0.5 * p.following_error_window
    assert position.max() - 0.5 < math.radians(0.01)
    assert abs(position[-1] - 0.5) < 1e-9


def test_integrator_limit_keeps_a_step_bounded() -> None:
    """A position step (infinite feed-forward in between): the integrators stop at their
    limits instead of winding up."""
    p = with_changes(default_drive_params("th2"), max_current=2.0)
    m = AxisModel(p, 0.0)
    step = hold(0.05, 80)
    xv = [np.abs(m.run(step[s:s + 8]).states[:, 3]).max() for s in range(0, 80, 8)]
    assert max(xv) == pytest.approx(p.max_current)
    assert np.all(np.isfinite(m.z))


def test_voltage_saturation_falls_back_to_ticks_and_matches_them() -> None:
    p = with_changes(default_drive_params("d1"), max_voltage=150.0)
    samples = ptp(1.0, 4.0, *limits("d1"), hold=40)
    a, b = AxisModel(p, 1.0), AxisModel(p, 1.0)
    ticked = 0
    for s in range(0, samples.shape[0], 8):
        ticked += a.run(samples[s:s + 8]).ticked
        b.run(samples[s:s + 8], closed_form=False)
    assert ticked > 20  # back-EMF at 1.5 m/s needs more than 150 V: saturated
    assert np.all(np.abs(a.z - b.z) <= _Z_TOL)


def test_brake_stops_a_coasting_axis() -> None:
    p = default_drive_params("th1")
    m = AxisModel(p, 0.0)
    m.z[1] = 100.0  # motor rad/s
    t_stop = p.total_inertia * 100.0 / (p.brake_torque + p.coulomb_friction)
    tr = m.run_unpowered(int(t_stop / SAMPLE_PERIOD) + 2)
    assert tr.velocity[-1] == 0.0
    assert m.z[2] / p.ratio == pytest.approx(0.5 * 100.0 * t_stop / p.ratio, rel=1e-9)
    assert np.all(np.diff(tr.position) >= 0.0)


def test_parameters_defaults_and_config_errors() -> None:
    th = default_drive_params("th1")
    assert th.rotary and th.ratio == 100.0
    assert th.quick_stop_deceleration == pytest.approx(6.0)
    assert th.max_position == pytest.approx(math.radians(150.0))
    d1 = default_drive_params("d1")
    assert d1.ratio == pytest.approx(2 * math.pi / 0.040)
    assert pytest.approx(62.5e-6) == TICK
    cfg = {"axes": {"l1": {"max_acceleration": 2500.0}},
           "drives": {"common": {"following_error_time": 0.01},
                      "l1": {"following_error_window": 0.5, "travel_per_rev": 5.0}}}
    l1 = drive_params_from_config(cfg, "l1")
    assert l1.following_error_window == pytest.approx(0.5e-3)
    assert l1.following_error_time == 0.01
    assert l1.ratio == pytest.approx(2 * math.pi / 0.005)
    assert l1.quick_stop_deceleration == pytest.approx(2.5)
    with pytest.raises(DriveConfigError, match=r"drives.th2.gear_ratio = -3.0 must be > 0"):
        drive_params_from_config({"drives": {"th2": {"gear_ratio": -3.0}}}, "th2")
    with pytest.raises(DriveConfigError, match=r"drives.l2.wobble: unknown parameter"):
        drive_params_from_config({"drives": {"l2": {"wobble": 1.0}}}, "l2")
    with pytest.raises(DriveConfigError, match=r"drives.d1.gear_ratio: a linear axis takes"):
        drive_params_from_config({"drives": {"d1": {"gear_ratio": 10.0}}}, "d1")
    with pytest.raises(DriveConfigError, match=r"drives.th1.max_current = 'x' must be a number"):
        drive_params_from_config({"drives": {"th1": {"max_current": "x"}}}, "th1")
    with pytest.raises(DriveConfigError, match=r"th1.watchdog_cycles = 0 is outside 1..20000"):
        drive_params_from_config({"drives": {"common": {"watchdog_cycles": 0}}}, "th1")
    with pytest.raises(DriveConfigError, match=r"speed_bandwidth = 400.0 Hz must stay below"):
        drive_params_from_config({"drives": {"th3": {"speed_bandwidth": 400.0}}}, "th3")
    with pytest.raises(DriveConfigError, match=r"drives.d7: unknown axis"):
        drive_params_from_config({"drives": {"d7": {}}}, "d1")
    with pytest.raises(DriveConfigError, match=r"axis = 'x1' is not one of"):
        default_drive_params("x1")


@pytest.mark.parametrize("axis", ["d1", "th2", "l1"])
def test_try_fast_chunks_advances_what_try_fast_advances_chunk_by_chunk(axis: str) -> None:
    """Frames of 240 samples of a PTP out and back (friction regime changes, a reversal):
    the lifted product accepts the same chunks as try_fast one by one, with the same
    following error and state (to rounding)."""
    p = default_drive_params(axis)
    start = p.min_position + 0.1 * (p.max_position - p.min_position)
    out = ptp(start, start + 0.3 * (p.max_position - p.min_position), *limits(axis), hold=200)
    back = out[::-1] * np.array([1.0, -1.0, 1.0])
    samples = np.vstack([out, back])
    one, bulk = AxisModel(p, start), AxisModel(p, start)
    taken = {"one": 0, "bulk": 0}
    for f in range(0, samples.shape[0] - 240, 240):
        frame = samples[f:f + 240]
        fe_one = fe_bulk = 0.0
        for d in range(0, 240, 8):
            quiet = one.try_fast(frame[d:d + 8])
            if quiet is None:
                one.run(frame[d:d + 8])
            else:
                fe_one = max(fe_one, quiet[0])
                taken["one"] += 8
        d = 0
        while d < 240:
            k, fe = bulk.try_fast_chunks(frame[d:])
            assert k % 8 == 0 and (k == 0 or fe > 0.0)
            fe_bulk, d, taken["bulk"] = max(fe_bulk, fe), d + k, taken["bulk"] + k
            if d < 240:
                z0 = bulk.z.copy()
                assert bulk.try_fast(frame[d:d + 8]) is None  # it stopped at a busy chunk
                assert np.array_equal(bulk.z, z0)
                bulk.run(frame[d:d + 8])
                d += 8
        assert fe_bulk == pytest.approx(fe_one, abs=1e-12)  # a difference of positions
        assert np.all(np.abs(bulk.z - one.z) <= _Z_TOL)
    assert taken["one"] == taken["bulk"] and 0 < taken["bulk"] < samples.shape[0]


@pytest.mark.parametrize("axis", ["d1", "th2", "l1"])
def test_remembered_quiet_chunks_give_what_the_product_gives(axis: str) -> None:
    """An axis standing on a constant setpoint, in the chunk lengths of real-time wake-ups
    (8 samples, now and then the 1 or 7 of a late or early one): the chunks that try_fast takes
    from its memory leave the same state, bit for bit, as the product in a model that
    remembers nothing."""
    p = default_drive_params(axis)
    start = p.min_position + 0.3 * (p.max_position - p.min_position)
    kept, fresh = AxisModel(p, start), AxisModel(p, start)
    rng = np.random.default_rng(3)
    hits = 0
    for _ in range(600):
        k = int(rng.choice([8] * 10 + [1, 7]))
        chunk = np.tile([start, 0.0, 0.0], (k, 1))
        remembered = len(kept._quiet_memo)
        quiet = kept.try_fast(chunk)
        hits += len(kept._quiet_memo) == remembered
        fresh._quiet_memo.clear()
        assert quiet is not None and quiet == fresh.try_fast(chunk)
        assert kept.z.tobytes() == fresh.z.tobytes()
        assert kept.prev.tobytes() == fresh.prev.tobytes()
    assert hits > 200  # the state soon cycles through a few hundred values at most
