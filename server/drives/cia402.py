"""CiA 402 (IEC 61800-7-201) device-control state machine: controlword in, statusword out.

Controlword bits: 0 switch on, 1 enable voltage, 2 quick stop (active low), 3 enable
operation, 7 fault reset (acts on its rising edge). Commands (bits 7, 3..0, x = any)::

    Shutdown          0xxx x110    transitions 2, 6, 8
    Switch on         0xxx 0111    transition 3 (and 5 from Operation enabled)
    Enable operation  0xxx 1111    transitions 4, 16, and 3 + 4 from Ready to switch on
    Disable voltage   0xxx xx0x    transitions 7, 9, 10, 12
    Quick stop        0xxx x01x    transitions 7, 10, 11
    Fault reset       0 -> 1 edge on bit 7, transition 15

While bit 7 is high no other command is decoded. Statusword bits: 0 ready to switch on,
1 switched on, 2 operation enabled, 3 fault, 4 voltage enabled, 5 quick stop (active low),
6 switch on disabled, 7 warning, 9 remote, 10 target reached, 11 internal limit active,
12 drive follows the command value (cyclic synchronous modes), 13 following error.

Automatic transitions: 1 (Not ready to switch on -> Switch on disabled, after the self-test),
12 (Quick stop active -> Switch on disabled when the ramp is done and the quick-stop option
code is 0..4), 13 (any state -> Fault reaction active on a fault) and 14 (Fault reaction active
-> Fault when the reaction is done). A fault never clears itself: only transition 15 leaves
Fault.
"""

from __future__ import annotations

from enum import IntEnum

from server.bus.codecs import DriveState, state_from_statusword

State = DriveState
"""The eight states of the CiA 402 power drive system (defined in ``server.bus.codecs``)."""


class Command(IntEnum):
    """Command decoded from a controlword."""

    NONE = 0
    SHUTDOWN = 1
    SWITCH_ON = 2
    ENABLE_OPERATION = 3
    DISABLE_VOLTAGE = 4
    QUICK_STOP = 5
    FAULT_RESET = 6


CW_SWITCH_ON = 0x0001
CW_ENABLE_VOLTAGE = 0x0002
CW_QUICK_STOP = 0x0004
CW_ENABLE_OPERATION = 0x0008
CW_FAULT_RESET = 0x0080

SW_READY_TO_SWITCH_ON = 0x0001
SW_SWITCHED_ON = 0x0002
SW_OPERATION_ENABLED = 0x0004
SW_FAULT = 0x0008
SW_VOLTAGE_ENABLED = 0x0010
SW_QUICK_STOP = 0x0020
SW_SWITCH_ON_DISABLED = 0x0040
SW_WARNING = 0x0080
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400
SW_INTERNAL_LIMIT = 0x0800
SW_FOLLOWS_COMMAND = 0x1000
SW_FOLLOWING_ERROR = 0x2000

CONTROLWORD_SHUTDOWN = 0x0006
CONTROLWORD_SWITCH_ON = 0x0007
CONTROLWORD_ENABLE_OPERATION = 0x000F
CONTROLWORD_DISABLE_VOLTAGE = 0x0000
CONTROLWORD_QUICK_STOP = 0x0002
CONTROLWORD_FAULT_RESET = 0x0080

_STATE_BITS = {  # bits 0..3, 5, 6 of the statusword
    State.NOT_READY_TO_SWITCH_ON: 0x0000,
    State.SWITCH_ON_DISABLED: SW_SWITCH_ON_DISABLED,
    State.READY_TO_SWITCH_ON: SW_QUICK_STOP | SW_READY_TO_SWITCH_ON,
    State.SWITCHED_ON: SW_QUICK_STOP | SW_READY_TO_SWITCH_ON | SW_SWITCHED_ON,
    State.OPERATION_ENABLED: (SW_QUICK_STOP | SW_READY_TO_SWITCH_ON | SW_SWITCHED_ON
                              | SW_OPERATION_ENABLED),
    State.QUICK_STOP_ACTIVE: SW_READY_TO_SWITCH_ON | SW_SWITCHED_ON | SW_OPERATION_ENABLED,
    State.FAULT_REACTION_ACTIVE: (SW_READY_TO_SWITCH_ON | SW_SWITCHED_ON | SW_OPERATION_ENABLED
                                  | SW_FAULT),
    State.FAULT: SW_FAULT,
}


def decode_command(controlword: int, previous: int) -> Command:
    """The command of ``controlword``; ``previous`` is the last one, for the bit-7 edge."""
    if controlword & CW_FAULT_RESET:
        return Command.FAULT_RESET if not previous & CW_FAULT_RESET else Command.NONE
    if not controlword & CW_ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not controlword & CW_QUICK_STOP:
        return Command.QUICK_STOP
    if not controlword & CW_SWITCH_ON:
        return Command.SHUTDOWN
    if not controlword & CW_ENABLE_OPERATION:
        return Command.SWITCH_ON
    return Command.ENABLE_OPERATION


def transition(state: State, controlword: int, previous: int, *, ramp_done: bool = False,
               quick_stop_option: int = 2, cause_active: bool = False) -> tuple[State, int]:
    """Next state for one controlword (no faults, no self-test: see the module docstring).

    Args:
        state: the current state.
        controlword: the controlword now received (bits 8..15 are ignored).
        previous: the controlword before it (the fault reset acts on the 0 -> 1 edge).
        ramp_done: Quick stop active: the quick-stop ramp has reached standstill.
        quick_stop_option: quick-stop option code (0x605A): 0..4 leave Quick stop active for
            Switch on disabled when the ramp is done (transition 12), 5..8 stay there and allow
            Enable operation (transition 16) once at standstill.
        cause_active: Fault: the cause of the fault is still present, so a reset is refused.

    Returns:
        The next state and the number of the transition taken (0 when none).
    """
    cmd = decode_command(controlword & 0xFFFF, previous & 0xFFFF)
    s = State
    if state == s.SWITCH_ON_DISABLED:
        if cmd == Command.SHUTDOWN:
            return s.READY_TO_SWITCH_ON, 2
    elif state == s.READY_TO_SWITCH_ON:
        if cmd == Command.SWITCH_ON:
            return s.SWITCHED_ON, 3
        if cmd == Command.ENABLE_OPERATION:
            return s.OPERATION_ENABLED, 4
        if cmd in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return s.SWITCH_ON_DISABLED, 7
    elif state == s.SWITCHED_ON:
        if cmd == Command.ENABLE_OPERATION:
            return s.OPERATION_ENABLED, 4
        if cmd == Command.SHUTDOWN:
            return s.READY_TO_SWITCH_ON, 6
        if cmd in (Command.DISABLE_VOLTAGE, Command.QUICK_STOP):
            return s.SWITCH_ON_DISABLED, 10
    elif state == s.OPERATION_ENABLED:
        if cmd == Command.SWITCH_ON:
            return s.SWITCHED_ON, 5
        if cmd == Command.SHUTDOWN:
            return s.READY_TO_SWITCH_ON, 8
        if cmd == Command.DISABLE_VOLTAGE:
            return s.SWITCH_ON_DISABLED, 9
        if cmd == Command.QUICK_STOP:
            return s.QUICK_STOP_ACTIVE, 11
    elif state == s.QUICK_STOP_ACTIVE:
        if cmd == Command.DISABLE_VOLTAGE:
            return s.SWITCH_ON_DISABLED, 12
        if ramp_done and quick_stop_option <= 4:
            return s.SWITCH_ON_DISABLED, 12
        if cmd == Command.ENABLE_OPERATION and ramp_done and quick_stop_option >= 5:
            return s.OPERATION_ENABLED, 16
    elif state == s.FAULT and cmd == Command.FAULT_RESET and not cause_active:
        return s.SWITCH_ON_DISABLED, 15
    return state, 0


def statusword(state: State, *, warning: bool = False, target_reached: bool = False,
               internal_limit: bool = False, following_error: bool = False,
               remote: bool = True) -> int:
    """The statusword of ``state`` with the mode-specific bits of cyclic synchronous position.

    Voltage enabled (bit 4) is set in the states where the power stage may carry current
    (Ready to switch on and above, Fault reaction active); bit 12 while Operation enabled.
    """
    word = _STATE_BITS[state]
    if state in (State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
                 State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
        word |= SW_VOLTAGE_ENABLED
    if warning:
        word |= SW_WARNING
    if remote:
        word |= SW_REMOTE
    if target_reached:
        word |= SW_TARGET_REACHED
    if internal_limit:
        word |= SW_INTERNAL_LIMIT
    if state == State.OPERATION_ENABLED:
        word |= SW_FOLLOWS_COMMAND
    if following_error:
        word |= SW_FOLLOWING_ERROR
    return word


__all__ = ["POWERED_STATES", "Command", "State", "decode_command", "state_from_statusword",
           "statusword", "transition"]

POWERED_STATES = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE,
                            State.FAULT_REACTION_ACTIVE})
"""States in which the drive may hold the axis under control (the brake is released)."""
