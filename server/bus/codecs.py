"""Binary payloads of the internal drive bus (``agebot/<id>/drives/<axis>/...``).

All payloads are little-endian, packed without padding (``struct`` format in brackets), in SI
at the joint (m, m/s, m/s^2 for d1 and l1..l3; rad, rad/s, rad/s^2 for th1..th3). Every message
starts with a version byte (:data:`VERSION`); a decoder refuses any other version, a wrong
length and non-finite numbers, with a :class:`CodecError` that names the field.

**Setpoint frame** (controller -> drive, key ``.../drives/<axis>/setpoint``), 24 + 24 n bytes
``<BBHIqq`` + n x ``ddd``::

    0  u8   version        1
    1  u8   count n        samples in the frame, 1..8 in real time (up to 240 in virtual
                           time, :data:`MAX_VIRTUAL_SAMPLES`)
    2  u16  flags          bit 0 (:data:`SETPOINT_MONOTONIC`): ``t_ns`` is the sender's
                           CLOCK_MONOTONIC (``time.monotonic_ns()``) at which the first sample
                           is due; other bits reserved, 0
    4  u32  seq            frame sequence number (wraps at 2^32)
    8  i64  first_sample   index of the first sample; sample k is due at k x 0.5 ms
    16 i64  t_ns           controller time of the first sample [ns] (virtual time in
                           virtual-time mode)
    24 n x (f64 position, f64 velocity, f64 acceleration)   one 0.5 ms sample each

    Sample k is the position demand at the end of its 0.5 ms; velocity and acceleration are
    the feed-forwards and the slopes of the drive's quintic interpolation (they must be
    consistent with the positions). Samples are consecutive: first_sample .. first_sample+n-1.
    Frames may overlap (a later copy of a sample replaces one not yet played). The drive
    interpolates from the previous sample to sample k over the 8 ticks of 62.5 us before it.
    In real time, with :data:`SETPOINT_MONOTONIC` set, a drive on the same host plays each
    sample at its due time ``t_ns + (k - first_sample) x 0.5 ms`` (so the controller's
    look-ahead is the drive's slack); without it, the drive plays a stream ``jitter_buffer``
    after the arrival of its first frame.

**Control message** (controller or test tool -> drive, key ``.../drives/<axis>/control``),
20 bytes ``<BBHIB3xd``::

    0  u8   version        1
    1  u8   flags          bit 0: controlword valid, bit 1: inject ``injection``,
                           bit 2: clear all injections (the cause of the fault is gone)
    2  u16  controlword    CiA 402 controlword (0x06 shutdown, 0x07 switch on, 0x0F enable
                           operation, 0x02 quick stop, 0x00 disable voltage, 0x80 fault reset)
    4  u32  seq            message sequence number, echoed in the actual
    8  u8   injection      :class:`Injection` code
    9  3 x pad
    12 f64  value          injection argument, SI (0 = the default); following_error: the
                           displacement of the jammed load [m or rad], default 2 windows
                           against the direction of motion

    A drive applies clear, then inject, then the controlword, and answers every control
    message with an actual (reason 2).

**Actual** (drive -> controller, key ``.../drives/<axis>/actual``), 88 bytes
``<BBBBHHIIqqddddddII``::

    0  u8   version        1
    1  u8   reason         :class:`ActualReason`: 0 periodic (real time, and once at start),
                           1 answer to a setpoint frame, 2 answer to a control message
    2  u8   state          :class:`DriveState` (also encoded in the statusword)
    3  u8   injections     bit mask of active injections, bit (code - 1)
    4  u16  statusword     CiA 402 statusword
    6  u16  fault          :class:`FaultCode`, 0 when none (kept until a fault reset)
    8  u32  seq            echo: seq of the last setpoint frame received
    12 u32  control_seq    echo: seq of the last control message applied
    16 i64  sample         index of the last sample played (-1 before the first)
    24 i64  t_ns           drive time [ns]: monotonic clock in real time, (sample + 1) x 0.5 ms
                           in virtual time
    32 f64  position       encoder position
    40 f64  velocity       speed at the joint
    48 f64  current        q-axis current [A]
    56 f64  demand         position demand of the drive's interpolator
    64 f64  following_error      demand - position, now
    72 f64  max_following_error  largest |following error| since the previous actual
    80 u32  underruns      samples not in the buffer when the drive's clock needed them,
                           counted in Operation enabled (cumulative)
    84 u32  late           samples that arrived after their play-out time and were dropped
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np

VERSION = 1
"""Version byte of every drive-bus payload."""
MAX_SAMPLES = 8
"""Most samples in one real-time setpoint frame (4 ms; docs/architecture.md "Periods")."""
MAX_VIRTUAL_SAMPLES = 240
"""Most samples in one frame in virtual time (120 ms; the header's count is one byte): larger
frames spread the lockstep round trip through Zenoh over more simulated time. The degreasing
example over Zenoh ran at 2.9x real time with 64-sample frames and 5.0x with 240, where the
controller waited for the drives' answers 40 % of its time. The decoder accepts up to this many."""
SAMPLE_PERIOD_NS = 500_000
"""Period of the setpoint samples [ns] (2 kHz)."""

SETPOINT_HEADER = struct.Struct("<BBHIqq")
CONTROL_FORMAT = struct.Struct("<BBHIB3xd")
ACTUAL_FORMAT = struct.Struct("<BBBBHHIIqqddddddII")

SETPOINT_MONOTONIC = 0x0001
"""Setpoint flag: ``t_ns`` is the sender's CLOCK_MONOTONIC due time of the first sample."""

CONTROL_HAS_CONTROLWORD = 0x01
CONTROL_INJECT = 0x02
CONTROL_CLEAR = 0x04

# CiA 402 commands (controlword values) the controller sends.
CW_DISABLE_VOLTAGE = 0x0000
CW_QUICK_STOP = 0x0002
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080


class CodecError(ValueError):
    """A drive-bus payload is malformed; the message names the field."""


class DriveState(IntEnum):
    """CiA 402 states of a drive (byte ``state`` of the actual)."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7

    @property
    def label(self) -> str:
        """Name as in CiA 402, e.g. ``Operation enabled``."""
        return self.name.capitalize().replace("_", " ")


class FaultCode(IntEnum):
    """Fault codes of the drive (CiA 402 / 301 error codes; 0xFFxx manufacturer specific)."""

    NONE = 0x0000
    OVERCURRENT = 0x2310
    INVALID_SETPOINT = 0x6320
    ENCODER = 0x7305
    WATCHDOG = 0x8130
    FOLLOWING_ERROR = 0x8611
    POSITION_LIMIT = 0x8612
    CONTROLLER_LOST = 0xFF01

    @property
    def text(self) -> str:
        """Short description for alarms."""
        return FAULT_TEXT[self]


FAULT_TEXT: dict[FaultCode, str] = {
    FaultCode.NONE: "no fault",
    FaultCode.OVERCURRENT: "overcurrent: motor current above the trip level",
    FaultCode.INVALID_SETPOINT: "invalid setpoint frame",
    FaultCode.ENCODER: "encoder fault: position value no longer refreshed",
    FaultCode.WATCHDOG: "setpoint watchdog: no fresh setpoint for too many cycles",
    FaultCode.FOLLOWING_ERROR: "following error outside the window for too long",
    FaultCode.POSITION_LIMIT: "position outside the axis range",
    FaultCode.CONTROLLER_LOST: "controller lost (liveliness token gone)",
}


class Injection(IntEnum):
    """Faults that can be injected through the control key."""

    NONE = 0
    OVERCURRENT = 1
    """A short in the output stage: the current sensor reads twice the trip level."""
    ENCODER_FREEZE = 2
    """The encoder's position word stops being refreshed (the axis itself keeps moving)."""
    FOLLOWING_ERROR = 3
    """A collision: the load is pushed by ``value`` (default 2 windows) and jammed there."""


class ActualReason(IntEnum):
    """Why an actual was published."""

    PERIODIC = 0
    FRAME = 1
    CONTROL = 2


def state_from_statusword(word: int) -> DriveState:
    """Decode the CiA 402 state from a statusword (bits 0..3, 5, 6).

    Raises:
        CodecError: if the bits match no state.
    """
    low = word & 0x6F
    if low & 0x4F == 0x00:
        return DriveState.NOT_READY_TO_SWITCH_ON
    if low & 0x4F == 0x40:
        return DriveState.SWITCH_ON_DISABLED
    if low == 0x21:
        return DriveState.READY_TO_SWITCH_ON
    if low == 0x23:
        return DriveState.SWITCHED_ON
    if low == 0x27:
        return DriveState.OPERATION_ENABLED
    if low == 0x07:
        return DriveState.QUICK_STOP_ACTIVE
    if low & 0x4F == 0x0F:
        return DriveState.FAULT_REACTION_ACTIVE
    if low & 0x4F == 0x08:
        return DriveState.FAULT
    raise CodecError(f"statusword = 0x{word:04X} matches no CiA 402 state")


@dataclass(frozen=True)
class SetpointFrame:
    """Up to 8 consecutive 0.5 ms samples for one axis."""

    seq: int
    """Frame sequence number (u32)."""
    first_sample: int
    """Index of the first sample (i64)."""
    t_ns: int
    """Controller time of the first sample [ns]."""
    samples: np.ndarray
    """Shape (n, 3), n = 1..8: position, velocity, acceleration [SI at the joint]."""
    flags: int = 0
    """Header flags (:data:`SETPOINT_MONOTONIC`)."""


def _setpoint_head(seq: int, first_sample: int, t_ns: int, arr: np.ndarray, flags: int
                   ) -> bytes:
    """The header of setpoint frames of ``arr``'s ``shape[0]`` samples, once ``arr``'s values
    are checked finite and ``flags`` known (:func:`encode_setpoint`, :func:`encode_setpoints`)."""
    if not np.isfinite(arr).all():
        raise CodecError("samples must be finite (NaN or infinity found)")
    if flags & ~SETPOINT_MONOTONIC:
        raise CodecError(f"setpoint flags = 0x{flags:04X} has unknown bits")
    try:
        head = SETPOINT_HEADER.pack(VERSION, arr.shape[0], flags, seq & 0xFFFFFFFF,
                                    first_sample, t_ns)
    except struct.error as exc:
        raise CodecError(f"setpoint header out of range (first_sample = {first_sample!r}, "
                         f"t_ns = {t_ns!r}): {exc}") from exc
    return head


def encode_setpoint(seq: int, first_sample: int, t_ns: int, samples: np.ndarray, *,
                    flags: int = 0) -> bytes:
    """Pack a setpoint frame; ``samples`` has shape (n, 3) with n = 1..8 (64 in virtual time).

    Args:
        seq: frame sequence number.
        first_sample: index of the first sample.
        t_ns: time of the first sample [ns]; with ``flags = SETPOINT_MONOTONIC`` the
            sender's ``time.monotonic_ns()`` at which it is due.
        samples: position, velocity, acceleration per sample [SI].
        flags: header flags.

    Raises:
        CodecError: on a wrong shape, a non-finite value or an out-of-range integer.
    """
    arr = np.ascontiguousarray(samples, dtype="<f8")
    if arr.ndim == 1:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2 or arr.shape[1] != 3 or not 1 <= arr.shape[0] <= MAX_VIRTUAL_SAMPLES:
        raise CodecError(f"samples shape = {tuple(np.shape(samples))} must be (n, 3) with "
                         f"n = 1..{MAX_VIRTUAL_SAMPLES}")
    head = _setpoint_head(seq, first_sample, t_ns, arr, flags)
    return head + arr.tobytes()


def encode_setpoints(seq: int, first_sample: int, t_ns: int, samples: np.ndarray, *,
                     flags: int = 0) -> list[bytes]:
    """:func:`encode_setpoint` for every axis of ``samples``, shape (n, axes, 3), at once: the
    same payloads, with one check and one copy for all (the controller sends seven a frame).

    Raises:
        CodecError: as :func:`encode_setpoint`.
    """
    arr = np.asarray(samples, dtype="<f8")
    if arr.ndim != 3 or arr.shape[2] != 3 or not 1 <= arr.shape[0] <= MAX_VIRTUAL_SAMPLES:
        raise CodecError(f"samples shape = {tuple(np.shape(samples))} must be (n, axes, 3) "
                         f"with n = 1..{MAX_VIRTUAL_SAMPLES}")
    head = _setpoint_head(seq, first_sample, t_ns, arr, flags)
    data = arr.transpose(1, 0, 2).tobytes()  # axis by axis, each (n, 3) in C order
    size = 24 * arr.shape[0]
    return [head + data[size * i:size * (i + 1)] for i in range(arr.shape[1])]


def decode_setpoint(payload: bytes | bytearray | memoryview) -> SetpointFrame:
    """Unpack a setpoint frame.

    Raises:
        CodecError: naming the field that is wrong.
    """
    data = bytes(payload)
    count, flags, seq, first, t_ns = _setpoint_header(data)
    samples = np.frombuffer(data, dtype="<f8", offset=SETPOINT_HEADER.size).reshape(count, 3)
    if not np.isfinite(samples).all():
        raise CodecError("setpoint samples must be finite (NaN or infinity found)")
    return SetpointFrame(seq, first, t_ns, samples.astype(float), flags)


def decode_setpoint_values(payload: bytes | bytearray | memoryview
                           ) -> tuple[int, int, int, int, tuple[float, ...]]:
    """Unpack a setpoint frame without numpy (the real-time drive loop: after each sleep the
    caches are cold, and every numpy call there costs several microseconds).

    Returns:
        ``(seq, first_sample, t_ns, flags, values)``, ``values`` the 3 n numbers in frame order
        (position, velocity, acceleration of each sample).

    Raises:
        CodecError: as :func:`decode_setpoint`.
    """
    data = bytes(payload)
    count, flags, seq, first, t_ns = _setpoint_header(data)
    values_format = _SAMPLES_FORMATS.get(count)
    if values_format is None:
        values_format = _SAMPLES_FORMATS[count] = struct.Struct(f"<{3 * count}d")
    values: tuple[float, ...] = values_format.unpack_from(data, SETPOINT_HEADER.size)
    total = sum(values)  # finite if every value is; else maybe only an overflow: look closer
    if total - total != 0.0 and not all(map(math.isfinite, values)):
        raise CodecError("setpoint samples must be finite (NaN or infinity found)")
    return seq, first, t_ns, flags, values


def _setpoint_header(data: bytes) -> tuple[int, int, int, int, int]:
    """``(count, flags, seq, first_sample, t_ns)`` of a setpoint frame, its length checked.

    Raises:
        CodecError: naming the field that is wrong.
    """
    if len(data) < SETPOINT_HEADER.size:
        raise CodecError(f"setpoint length = {len(data)} bytes is below the "
                         f"{SETPOINT_HEADER.size}-byte header")
    version, count, flags, seq, first, t_ns = SETPOINT_HEADER.unpack_from(data)
    if version != VERSION:
        raise CodecError(f"setpoint version = {version} is not {VERSION}")
    if flags & ~SETPOINT_MONOTONIC:
        raise CodecError(f"setpoint flags = 0x{flags:04X} has unknown bits")
    if not 1 <= count <= MAX_VIRTUAL_SAMPLES:
        raise CodecError(f"setpoint count = {count} is outside 1..{MAX_VIRTUAL_SAMPLES}")
    expect = SETPOINT_HEADER.size + 24 * count
    if len(data) != expect:
        raise CodecError(f"setpoint length = {len(data)} bytes, expected {expect} for "
                         f"count = {count}")
    return count, flags, seq, first, t_ns


_SAMPLES_FORMATS: dict[int, struct.Struct] = {}
"""The ``struct`` of a frame's samples by count."""


@dataclass(frozen=True)
class ControlMessage:
    """Controlword and/or fault injection for one drive."""

    seq: int = 0
    """Message sequence number (u32), echoed in the actual."""
    controlword: int | None = None
    """CiA 402 controlword, or None to leave it unchanged."""
    injection: Injection = Injection.NONE
    """Fault to inject (``NONE``: none)."""
    value: float = 0.0
    """Injection argument, SI (0 = default)."""
    clear: bool = False
    """Clear every injection (the cause of the fault is gone)."""


def encode_control(msg: ControlMessage) -> bytes:
    """Pack a control message.

    Raises:
        CodecError: on a controlword outside 0..0xFFFF or a non-finite value.
    """
    flags = 0
    cw = 0
    if msg.controlword is not None:
        if not 0 <= msg.controlword <= 0xFFFF:
            raise CodecError(f"controlword = {msg.controlword!r} is outside 0..0xFFFF")
        flags |= CONTROL_HAS_CONTROLWORD
        cw = msg.controlword
    if msg.injection != Injection.NONE:
        flags |= CONTROL_INJECT
    if msg.clear:
        flags |= CONTROL_CLEAR
    if not math.isfinite(msg.value):
        raise CodecError(f"value = {msg.value!r} must be finite")
    return CONTROL_FORMAT.pack(VERSION, flags, cw, msg.seq & 0xFFFFFFFF, int(msg.injection),
                               float(msg.value))


def decode_control(payload: bytes | bytearray | memoryview) -> ControlMessage:
    """Unpack a control message.

    Raises:
        CodecError: naming the field that is wrong.
    """
    data = bytes(payload)
    if len(data) != CONTROL_FORMAT.size:
        raise CodecError(f"control length = {len(data)} bytes, expected {CONTROL_FORMAT.size}")
    version, flags, cw, seq, inj, value = CONTROL_FORMAT.unpack(data)
    if version != VERSION:
        raise CodecError(f"control version = {version} is not {VERSION}")
    if flags & ~(CONTROL_HAS_CONTROLWORD | CONTROL_INJECT | CONTROL_CLEAR):
        raise CodecError(f"control flags = 0x{flags:02X} has unknown bits")
    try:
        injection = Injection(inj) if flags & CONTROL_INJECT else Injection.NONE
    except ValueError as exc:
        raise CodecError(f"injection = {inj} is not one of "
                         f"{', '.join(f'{i.value} ({i.name.lower()})' for i in Injection)}"
                         ) from exc
    if flags & CONTROL_INJECT and injection == Injection.NONE:
        raise CodecError("injection = 0 with the inject flag set")
    if not math.isfinite(value):
        raise CodecError(f"value = {value!r} must be finite")
    return ControlMessage(seq, cw if flags & CONTROL_HAS_CONTROLWORD else None, injection,
                          value, bool(flags & CONTROL_CLEAR))


class DriveActual(NamedTuple):
    """What a drive reports every frame (SI at the joint).

    A named tuple rather than a frozen dataclass: it is built for every actual on both sides
    of the bus (7 drives x 125 per second in real time), and a frozen dataclass of 18 fields
    takes six times as long to build (5 us against 0.8 us here, warm).
    """

    reason: ActualReason
    """Why it was published."""
    state: DriveState
    """CiA 402 state."""
    statusword: int
    """CiA 402 statusword."""
    fault: FaultCode
    """Active fault code (``NONE`` when none)."""
    injections: int
    """Bit mask of active injections, bit (code - 1)."""
    seq: int
    """Echo of the last setpoint frame's seq."""
    control_seq: int
    """Echo of the last control message's seq."""
    sample: int
    """Index of the last sample played (-1 before the first)."""
    t_ns: int
    """Drive time [ns]."""
    position: float
    """Encoder position [m or rad]."""
    velocity: float
    """Speed at the joint [m/s or rad/s]."""
    current: float
    """q-axis current [A]."""
    demand: float
    """Position demand of the interpolator [m or rad]."""
    following_error: float
    """Demand - position [m or rad]."""
    max_following_error: float
    """Largest |following error| since the previous actual [m or rad]."""
    underruns: int
    """Samples missing at play-out time (Operation enabled), cumulative."""
    late: int
    """Samples that arrived after their play-out time, cumulative."""


def encode_actual(a: DriveActual) -> bytes:
    """Pack an actual."""
    return ACTUAL_FORMAT.pack(
        VERSION, int(a.reason), int(a.state), a.injections & 0xFF, a.statusword & 0xFFFF,
        int(a.fault), a.seq & 0xFFFFFFFF, a.control_seq & 0xFFFFFFFF, a.sample, a.t_ns,
        a.position, a.velocity, a.current, a.demand, a.following_error, a.max_following_error,
        min(a.underruns, 0xFFFFFFFF), min(a.late, 0xFFFFFFFF),
    )


def decode_actual(payload: bytes | bytearray | memoryview) -> DriveActual:
    """Unpack an actual.

    Raises:
        CodecError: naming the field that is wrong.
    """
    data = bytes(payload)
    if len(data) != ACTUAL_FORMAT.size:
        raise CodecError(f"actual length = {len(data)} bytes, expected {ACTUAL_FORMAT.size}")
    (version, reason, state, inj, sw, fault, seq, cseq, sample, t_ns, pos, vel, cur, dem, fe,
     fe_max, under, late) = ACTUAL_FORMAT.unpack(data)
    if version != VERSION:
        raise CodecError(f"actual version = {version} is not {VERSION}")
    try:
        reason_e = ActualReason(reason)
    except ValueError as exc:
        raise CodecError(f"actual reason = {reason} is not 0, 1 or 2") from exc
    try:
        state_e = DriveState(state)
    except ValueError as exc:
        raise CodecError(f"actual state = {state} is not a CiA 402 state (0..7)") from exc
    try:
        fault_e = FaultCode(fault)
    except ValueError as exc:
        raise CodecError(f"actual fault = 0x{fault:04X} is not a known fault code") from exc
    for name, value in (("position", pos), ("velocity", vel), ("current", cur),
                        ("demand", dem), ("following_error", fe),
                        ("max_following_error", fe_max)):
        if not math.isfinite(value):
            raise CodecError(f"actual {name} = {value!r} must be finite")
    return DriveActual(reason_e, state_e, sw, fault_e, inj, seq, cseq, sample, t_ns, pos, vel,
                       cur, dem, fe, fe_max, under, late)
