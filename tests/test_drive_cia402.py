"""CiA 402 state machine: the transition table exhaustively, statusword, and the drive's use."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_drive_profiles import play, ptp

from server.bus.codecs import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE_OPERATION,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    CodecError,
    DriveState,
    FaultCode,
    Injection,
    state_from_statusword,
)
from server.drives import cia402
from server.drives.drive import Drive
from server.drives.params import default_drive_params, with_changes

S = DriveState


def _expected(state: S, cw: int, prev: int, ramp_done: bool, option: int,
              cause: bool) -> tuple[S, int]:
    """The transition table of CiA 402 (IEC 61800-7-201, figure and table of 'device control'),
    written from the command patterns, independently of the implementation."""
    low = cw & 0x0F
    cmd: str | None
    if cw & 0x80:
        cmd = "reset" if not prev & 0x80 else None
    elif low & 0b0010 == 0:
        cmd = "disable_voltage"  # 0xxx xx0x
    elif low & 0b0110 == 0b0010:
        cmd = "quick_stop"  # 0xxx x01x
    elif low & 0b0111 == 0b0110:
        cmd = "shutdown"  # 0xxx x110
    elif low == 0b0111:
        cmd = "switch_on"  # 0xxx 0111
    else:
        assert low == 0b1111
        cmd = "enable_operation"  # 0xxx 1111
    if state == S.QUICK_STOP_ACTIVE and ramp_done and option <= 4:
        return S.SWITCH_ON_DISABLED, 12
    table: dict[tuple[S, str | None], tuple[S, int]] = {
        (S.SWITCH_ON_DISABLED, "shutdown"): (S.READY_TO_SWITCH_ON, 2),
        (S.READY_TO_SWITCH_ON, "switch_on"): (S.SWITCHED_ON, 3),
        (S.READY_TO_SWITCH_ON, "enable_operation"): (S.OPERATION_ENABLED, 4),  # 3 + 4
        (S.READY_TO_SWITCH_ON, "disable_voltage"): (S.SWITCH_ON_DISABLED, 7),
        (S.READY_TO_SWITCH_ON, "quick_stop"): (S.SWITCH_ON_DISABLED, 7),
        (S.SWITCHED_ON, "enable_operation"): (S.OPERATION_ENABLED, 4),
        (S.SWITCHED_ON, "shutdown"): (S.READY_TO_SWITCH_ON, 6),
        (S.SWITCHED_ON, "disable_voltage"): (S.SWITCH_ON_DISABLED, 10),
        (S.SWITCHED_ON, "quick_stop"): (S.SWITCH_ON_DISABLED, 10),
        (S.OPERATION_ENABLED, "switch_on"): (S.SWITCHED_ON, 5),
        (S.OPERATION_ENABLED, "shutdown"): (S.READY_TO_SWITCH_ON, 8),
        (S.OPERATION_ENABLED, "disable_voltage"): (S.SWITCH_ON_DISABLED, 9),
        (S.OPERATION_ENABLED, "quick_stop"): (S.QUICK_STOP_ACTIVE, 11),
        (S.QUICK_STOP_ACTIVE, "disable_voltage"): (S.SWITCH_ON_DISABLED, 12),
    }
    if (state, cmd) in table:
        return table[(state, cmd)]
    if (state == S.QUICK_STOP_ACTIVE and cmd == "enable_operation" and ramp_done
            and option >= 5):
        return S.OPERATION_ENABLED, 16
    if state == S.FAULT and cmd == "reset" and not cause:
        return S.SWITCH_ON_DISABLED, 15
    return state, 0


def test_transition_table_exhaustive() -> None:
    """Every state x every controlword low byte x bit-7 history x ramp x option x cause."""
    cases = 0
    for state, cw, prev, ramp_done, option, cause in itertools.product(
            S, range(256), (0x00, 0x80), (False, True), (2, 6), (False, True)):
        got = cia402.transition(state, cw, prev, ramp_done=ramp_done, quick_stop_option=option,
                                cause_active=cause)
        assert got == _expected(state, cw, prev, ramp_done, option, cause), (
            state, hex(cw), hex(prev), ramp_done, option, cause)
        cases += 1
    assert cases == 8 * 256 * 2 * 2 * 2 * 2


@pytest.mark.parametrize("high", [0x0100, 0x0F00, 0xFF00])
def test_high_controlword_bits_are_ignored(high: int) -> None:
    for state, cw in itertools.product(S, range(256)):
        assert cia402.transition(state, cw | high, 0) == cia402.transition(state, cw, 0)


def test_no_command_leaves_fault_reaction_or_not_ready() -> None:
    for state in (S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON):
        for cw, prev in itertools.product(range(256), (0, 0x80)):
            assert cia402.transition(state, cw, prev, ramp_done=True) == (state, 0)


_LOW_BITS = {S.NOT_READY_TO_SWITCH_ON: 0x00, S.SWITCH_ON_DISABLED: 0x40,
             S.READY_TO_SWITCH_ON: 0x21, S.SWITCHED_ON: 0x23, S.OPERATION_ENABLED: 0x27,
             S.QUICK_STOP_ACTIVE: 0x07, S.FAULT_REACTION_ACTIVE: 0x0F, S.FAULT: 0x08}


@pytest.mark.parametrize("state", list(S))
def test_statusword_patterns_and_decode(state: S) -> None:
    for flags in itertools.product((False, True), repeat=5):
        warning, target, limit, fe, remote = flags
        word = cia402.statusword(state, warning=warning, target_reached=target,
                                 internal_limit=limit, following_error=fe, remote=remote)
        assert word & 0x6F == _LOW_BITS[state]
        assert bool(word & 0x80) == warning
        assert bool(word & 0x0200) == remote
        assert bool(word & 0x0400) == target
        assert bool(word & 0x0800) == limit
        assert bool(word & 0x2000) == fe
        assert bool(word & 0x1000) == (state == S.OPERATION_ENABLED)
        powered = state not in (S.NOT_READY_TO_SWITCH_ON, S.SWITCH_ON_DISABLED, S.FAULT)
        assert bool(word & 0x10) == powered
        assert state_from_statusword(word) == state


def test_statusword_decode_refuses_unknown_pattern() -> None:
    with pytest.raises(CodecError, match="statusword = 0x0003 matches no CiA 402 state"):
        state_from_statusword(0x0003)


def test_decode_command_priority() -> None:
    assert cia402.decode_command(0x0000, 0) == cia402.Command.DISABLE_VOLTAGE
    assert cia402.decode_command(0x000D, 0) == cia402.Command.DISABLE_VOLTAGE  # bit 1 low wins
    assert cia402.decode_command(0x000B, 0) == cia402.Command.QUICK_STOP
    assert cia402.decode_command(0x000E, 0) == cia402.Command.SHUTDOWN
    assert cia402.decode_command(0x0080, 0x0000) == cia402.Command.FAULT_RESET
    assert cia402.decode_command(0x008F, 0x0080) == cia402.Command.NONE


def _enabled_drive(**changes: object) -> Drive:
    params = default_drive_params("th2")
    if changes:
        params = with_changes(params, **changes)
    d = Drive(params, 0.3)
    d.boot()
    for cw in (CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION):
        d.apply_controlword(cw)
    assert d.state == S.OPERATION_ENABLED
    return d


def test_drive_boots_and_enables_with_the_standard_sequence() -> None:
    d = Drive(default_drive_params("d1"), 1.0)
    assert d.state == S.NOT_READY_TO_SWITCH_ON
    assert d.apply_controlword(CW_SHUTDOWN) == 0  # ignored before the self-test
    d.boot()
    assert d.state == S.SWITCH_ON_DISABLED
    assert [d.apply_controlword(cw) for cw in (CW_SHUTDOWN, CW_SWITCH_ON,
                                               CW_ENABLE_OPERATION)] == [2, 3, 4]
    assert state_from_statusword(d.statusword) == S.OPERATION_ENABLED
    assert d.statusword & 0x1000
    assert [t[0] for t in d.transitions] == [1, 2, 3, 4]
    assert d.demand == pytest.approx(1.0)


def test_fault_reset_acts_on_the_rising_edge_only_and_never_by_itself() -> None:
    d = _enabled_drive()
    d.advance(np.tile([0.3, 0.0, 0.0], (8, 1)))
    d.advance_idle(d.params.watchdog_cycles + 20)  # setpoints stop: watchdog
    assert d.state == S.FAULT and d.fault == FaultCode.WATCHDOG
    d.advance_idle(4000)  # two seconds later: still latched
    assert d.state == S.FAULT and d.fault == FaultCode.WATCHDOG
    for cw in (CW_SHUTDOWN, CW_SWITCH_ON, CW_ENABLE_OPERATION, CW_DISABLE_VOLTAGE):
        assert d.apply_controlword(cw) == 0
    assert d.apply_controlword(CW_FAULT_RESET) == 15
    assert d.state == S.SWITCH_ON_DISABLED and d.fault == FaultCode.NONE
    d.apply_controlword(CW_FAULT_RESET | CW_SHUTDOWN)  # bit 7 held: no command decoded
    assert d.state == S.SWITCH_ON_DISABLED
    d.raise_fault(FaultCode.CONTROLLER_LOST, "test")
    assert d.state == S.FAULT
    assert d.apply_controlword(CW_FAULT_RESET) == 0  # bit 7 still high: no edge
    assert d.state == S.FAULT
    d.apply_controlword(CW_DISABLE_VOLTAGE)
    assert d.apply_controlword(CW_FAULT_RESET) == 15


def test_fault_reset_is_refused_while_the_cause_is_injected() -> None:
    d = _enabled_drive()
    d.inject(Injection.OVERCURRENT)
    d.advance(np.tile([0.3, 0.0, 0.0], (8, 1)))
    assert d.state == S.FAULT and d.fault == FaultCode.OVERCURRENT
    d.apply_controlword(CW_DISABLE_VOLTAGE)
    assert d.apply_controlword(CW_FAULT_RESET) == 0
    assert d.state == S.FAULT
    d.clear_injections()
    d.apply_controlword(CW_DISABLE_VOLTAGE)
    assert d.apply_controlword(CW_FAULT_RESET) == 15


def test_quick_stop_option_2_ends_in_switch_on_disabled() -> None:
    d = _enabled_drive()
    motion = ptp(0.3, 2.0, 2.0, 6.0, 60.0)
    play(d, motion[:800])  # at full speed
    assert abs(d.model.velocity) > 1.9
    d.apply_controlword(CW_QUICK_STOP)
    assert d.state == S.QUICK_STOP_ACTIVE
    assert state_from_statusword(d.statusword) == S.QUICK_STOP_ACTIVE
    for _ in range(200):
        if d.state != S.QUICK_STOP_ACTIVE:
            break
        d.advance(motion[800:808])  # ignored during the ramp
    assert d.state == S.SWITCH_ON_DISABLED
    assert d.transitions[-1][0] == 12
    assert d.fault == FaultCode.NONE


def test_quick_stop_option_6_stays_and_allows_transition_16_after_the_ramp() -> None:
    d = _enabled_drive(quick_stop_option=6)
    d.advance(np.array([[0.3 + 0.5e-3 * 0.2 * (i + 1), 0.2, 0.0] for i in range(8)]))
    d.apply_controlword(CW_QUICK_STOP)
    assert d.apply_controlword(CW_ENABLE_OPERATION) == 0  # still ramping
    for _ in range(200):
        d.advance_idle(8)
        if d.ramp_done:
            break
    assert d.state == S.QUICK_STOP_ACTIVE and d.ramp_done
    d.advance_idle(80)  # holds position, stays there
    assert d.state == S.QUICK_STOP_ACTIVE
    assert d.apply_controlword(CW_ENABLE_OPERATION) == 16
    assert d.state == S.OPERATION_ENABLED


_TH2 = default_drive_params("th2")
_ACTIONS = st.lists(st.one_of(
    st.tuples(st.just("cw"), st.sampled_from([0x00, 0x02, 0x06, 0x07, 0x0F, 0x80, 0x8F,
                                              0x0B, 0x03])),
    st.tuples(st.just("cw"), st.integers(0, 255)),
    st.tuples(st.just("hold"), st.integers(1, 40)),
    st.tuples(st.just("idle"), st.integers(1, 40)),
    st.tuples(st.just("inject"), st.sampled_from([Injection.OVERCURRENT,
                                                  Injection.ENCODER_FREEZE,
                                                  Injection.FOLLOWING_ERROR])),
    st.tuples(st.just("clear"), st.just(0)),
), max_size=40)


@settings(max_examples=40, deadline=None)
@given(_ACTIONS)
def test_random_command_sequences_keep_the_invariants(actions: list[tuple[str, int]]) -> None:
    """Whatever the controller and the injections do: the statusword shows the state, the
    numbers stay finite, a fault is left only by a fault-reset edge with the cause gone."""
    d = Drive(_TH2, 0.3)
    d.boot()
    for kind, arg in actions:
        was_fault = d.state == S.FAULT
        previous = d.controlword
        injected = bool(d.injections)
        if kind == "cw":
            d.apply_controlword(arg)
        elif kind == "hold":
            d.advance(np.tile([d.position, 0.0, 0.0], (arg, 1)))
        elif kind == "idle":
            d.advance_idle(arg)
        elif kind == "inject":
            d.inject(Injection(arg))
        else:
            d.clear_injections()
        assert state_from_statusword(d.statusword) == d.state
        assert np.all(np.isfinite(d.model.z)) and np.isfinite(d.position)
        if d.state == S.FAULT:
            assert d.fault != FaultCode.NONE and d.fault_detail
        if was_fault and d.state != S.FAULT:
            assert kind == "cw" and arg & 0x80 and not previous & 0x80 and not injected
            assert d.state == S.SWITCH_ON_DISABLED and d.fault == FaultCode.NONE
