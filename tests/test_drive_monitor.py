"""Monitoring in the drive: following error, overcurrent, encoder, limits, watchdog, faults."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_drive_profiles import hold, limits, play, ptp

from server.bus.codecs import (
    CW_ENABLE_OPERATION,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    DriveState,
    FaultCode,
    Injection,
    state_from_statusword,
)
from server.drives.drive import Drive
from server.drives.model import Trace
from server.drives.monitor import Monitor
from server.drives.params import default_drive_params

S = DriveState
_PARAMS = {a: default_drive_params(a) for a in ("th2", "d1", "l1")}


def enabled(axis: str = "th2", position: float = 0.2) -> Drive:
    d = Drive(_PARAMS[axis], position)
    d.boot()
    for cw in (CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
        d.apply_controlword(cw)
    return d


def test_following_error_injection_trips_after_the_window_time() -> None:
    d = enabled("th2", 0.2)
    play(d, hold(0.2, 16))
    d.inject(Injection.FOLLOWING_ERROR)
    p = d.params
    n = round(p.following_error_time / 0.5e-3)
    d.advance(hold(0.2, n - 1))
    assert d.state == S.OPERATION_ENABLED
    assert d.statusword & 0x2000  # following error bit, not yet a fault
    d.advance(hold(0.2, 1))
    assert d.state == S.FAULT_REACTION_ACTIVE
    d.advance_idle(1)
    assert d.state == S.FAULT  # at standstill the quick-stop ramp ends at once
    assert d.fault == FaultCode.FOLLOWING_ERROR
    assert d.fault_detail == ("th2: following error 0.400 deg is outside the window 0.200 deg "
                              "for 5.0 ms")
    assert d.fault.text.startswith("following error")
    actual = d.actual()
    assert actual.fault == FaultCode.FOLLOWING_ERROR
    assert state_from_statusword(actual.statusword) == S.FAULT
    assert actual.injections == 1 << (Injection.FOLLOWING_ERROR - 1)


def test_following_error_fault_during_motion_ramps_down_then_faults() -> None:
    d = enabled("d1", 1.0)
    motion = ptp(1.0, 4.0, *limits("d1"))
    play(d, motion[:1000])
    d.inject(Injection.FOLLOWING_ERROR, value=-0.01)  # pushed back 10 mm and jammed
    d.advance(motion[1000:1012])
    assert d.state == S.FAULT_REACTION_ACTIVE
    assert d.fault == FaultCode.FOLLOWING_ERROR
    v0, a0 = d.model.prev[1], d.model.prev[2]
    demand = []
    for _ in range(4000):
        if d.state != S.FAULT_REACTION_ACTIVE:
            break
        d.advance_idle(1)
        demand.append(d.model.prev.copy())
    assert d.state == S.FAULT
    v, a = np.array(demand)[:, 1], np.array(demand)[:, 2]
    p = d.params
    assert v.max() <= v0 + a0**2 / (2 * p.quick_stop_jerk) + 1e-9  # jerk-limited: a goes to 0
    peak = int(np.argmax(v))
    assert np.all(np.diff(v[peak:]) <= 1e-12)  # then it only slows down
    assert np.all(np.abs(a) <= p.quick_stop_deceleration + 1e-9)
    assert np.all(np.abs(np.diff(a)) <= p.quick_stop_jerk * 0.5e-3 + 1e-9)
    assert v[-1] == 0.0


def test_overcurrent_injection_switches_off_at_once() -> None:
    d = enabled("l1", 0.05)
    play(d, hold(0.05, 8))
    d.inject(Injection.OVERCURRENT)
    d.advance(hold(0.05, 1))
    assert d.state == S.FAULT
    assert d.fault == FaultCode.OVERCURRENT
    assert d.fault_detail == ("l1: current 18.0 A is over the trip level 9.0 A "
                              "(injected short)")
    assert d.actual().current == 0.0  # power stage off


def test_encoder_freeze_trips_the_encoder_link_watchdog() -> None:
    d = enabled("th2", 0.2)
    motion = ptp(0.2, 1.0, *limits("th2"))
    play(d, motion[:400])
    d.inject(Injection.ENCODER_FREEZE)
    frozen = d.position
    n = round(d.params.encoder_timeout / 0.5e-3)
    d.advance(motion[400:400 + n - 1])
    assert d.state == S.OPERATION_ENABLED
    assert d.position == frozen  # the drive only knows its encoder
    d.advance(motion[400 + n - 1:400 + n])
    assert d.state == S.FAULT  # no feedback: the power stage goes off at once
    assert d.fault == FaultCode.ENCODER
    assert d.fault_detail == ("th2: encoder position not refreshed for 2.0 ms "
                              "(limit 2.0 ms)")
    assert d.model.position > frozen  # the axis itself went on


def test_encoder_freeze_is_seen_when_disabled_too() -> None:
    d = Drive(_PARAMS["l1"], 0.05)
    d.boot()
    d.inject(Injection.ENCODER_FREEZE)
    d.advance_idle(3)
    assert d.state == S.SWITCH_ON_DISABLED
    d.advance_idle(8)
    assert d.state == S.FAULT and d.fault == FaultCode.ENCODER


def test_watchdog_quick_stop_then_fault_and_underruns() -> None:
    d = enabled("th2", 0.2)
    motion = ptp(0.2, 1.5, *limits("th2"))
    play(d, motion[:600])
    speed = abs(d.model.velocity)
    assert speed > 1.0
    d.advance_idle(d.params.watchdog_cycles - 1)
    assert d.state == S.OPERATION_ENABLED  # extrapolating the last demand
    assert d.underruns == d.params.watchdog_cycles - 1
    d.advance_idle(1)
    assert d.state == S.FAULT_REACTION_ACTIVE and d.fault == FaultCode.WATCHDOG
    n = d.params.watchdog_cycles
    assert d.fault_detail == f"th2: no fresh setpoint for {n} cycles ({n * 0.5:.1f} ms)"
    n = 0
    while d.state == S.FAULT_REACTION_ACTIVE and n < 4000:
        d.advance_idle(8)
        n += 8
    assert d.state == S.FAULT
    t_stop = n * 0.5e-3
    assert t_stop == pytest.approx(speed / 6.0 + 6.0 / 60.0, abs=0.02)
    assert d.underruns == d.params.watchdog_cycles  # counted in Operation enabled only


def test_single_missing_samples_are_extrapolated_and_counted() -> None:
    d = enabled("th2", 0.2)
    motion = ptp(0.2, 1.5, *limits("th2"), hold=100)
    fe = []
    for s in range(0, motion.shape[0], 8):
        present = np.ones(8, dtype=bool)[: motion[s:s + 8].shape[0]]
        if (s // 8) % 5 == 4:
            present[3] = False  # one sample in 20 is late
        d.advance(motion[s:s + 8], present)
        fe.append(d.actual().max_following_error)
    assert d.state == S.OPERATION_ENABLED
    assert d.underruns == motion.shape[0] // 40
    assert max(fe) < 0.25 * d.params.following_error_window


def test_watchdog_is_armed_by_the_first_setpoint() -> None:
    d = enabled("th2", 0.2)
    d.advance_idle(400)  # enabled, nothing streamed yet: holds, no fault, nothing counted
    assert d.state == S.OPERATION_ENABLED and d.underruns == 0


def test_position_limit_of_the_demand() -> None:
    d = enabled("th2", math.radians(149.0))
    ramp = hold(math.radians(149.0), 8)
    ramp[:, 0] += np.linspace(0, math.radians(1.5), 9)[1:]  # steps to 150.5 deg
    d.advance(ramp)
    assert d.fault == FaultCode.POSITION_LIMIT
    assert d.fault_detail.startswith("th2: position demand 150.")
    assert d.fault_detail.endswith("deg is outside -150.0..150.0 deg")


def test_invalid_setpoint_faults() -> None:
    d = enabled("th2", 0.2)
    bad = hold(0.2, 8)
    bad[5, 0] = math.nan
    d.advance(bad)
    assert d.fault == FaultCode.INVALID_SETPOINT
    assert d.fault_detail == "th2: setpoint sample 5 is not finite"  # after five good ones


def test_controller_lost_quick_stops_then_faults() -> None:
    d = enabled("th2", 0.2)
    play(d, hold(0.2, 8))
    d.raise_fault(FaultCode.CONTROLLER_LOST, "th2: controller gone")
    d.advance_idle(8)
    assert d.state == S.FAULT
    assert d.fault == FaultCode.CONTROLLER_LOST and d.fault_detail == "th2: controller gone"


def _trace(peak: list[float], fe: list[float], pos: float = 0.1) -> Trace:
    k = len(peak)
    refs = np.zeros((k, 3))
    refs[:, 0] = pos
    measured = pos - np.array(fe)
    return Trace(measured, np.zeros(k), np.zeros(k), np.array(peak), np.zeros((k, 5)), refs,
                 measured, 0)


def test_monitor_overcurrent_and_following_time_across_chunks() -> None:
    p = _PARAMS["th2"]
    mon = Monitor(p)
    trip = mon.check(_trace([1.0, 2.0, 19.0, 1.0], [0.0] * 4))
    assert trip is not None and trip.index == 2 and trip.code == FaultCode.OVERCURRENT
    assert trip.detail == "th2: current 19.0 A is over the trip level 18.0 A"
    mon.reset()
    over = 2.0 * p.following_error_window
    assert mon.check(_trace([0.0] * 6, [over] * 6)) is None  # 3 ms so far
    trip = mon.check(_trace([0.0] * 8, [over] * 8))
    assert trip is not None and trip.code == FaultCode.FOLLOWING_ERROR
    assert trip.index == 3  # 10 samples = 5 ms in all
    mon.reset()
    assert mon.check(_trace([0.0] * 8, [over] * 8)) is None
    assert mon.check(_trace([0.0] * 8, [0.0] * 8)) is None  # back in the window: count reset
    assert mon.check(_trace([0.0] * 8, [over] * 8)) is None
