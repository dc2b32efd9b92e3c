"""Binary payloads of the drive bus: round trips, layout, and refusal of malformed input."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.bus import codecs
from server.bus.codecs import (
    ActualReason,
    CodecError,
    ControlMessage,
    DriveActual,
    DriveState,
    FaultCode,
    Injection,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=100, deadline=None)
@given(seq=st.integers(0, 2**32 - 1), first=st.integers(-(2**62), 2**62),
       t_ns=st.integers(-(2**62), 2**62), n=st.integers(1, codecs.MAX_VIRTUAL_SAMPLES),
       data=st.data())
def test_setpoint_round_trip(seq: int, first: int, t_ns: int, n: int,
                             data: st.DataObject) -> None:
    samples = np.array(data.draw(st.lists(st.tuples(finite, finite, finite), min_size=n,
                                          max_size=n)), dtype=float)
    payload = codecs.encode_setpoint(seq, first, t_ns, samples)
    assert len(payload) == 24 + 24 * n
    frame = codecs.decode_setpoint(payload)
    assert (frame.seq, frame.first_sample, frame.t_ns) == (seq, first, t_ns)
    assert np.array_equal(frame.samples, samples)


def test_setpoint_values_and_block_encoding_are_the_same_frames() -> None:
    rng = np.random.default_rng(7)
    block = rng.normal(size=(8, 7, 3)) * 10.0 ** rng.integers(-300, 300, size=(8, 7, 3))
    block[0, 0, 0] = -0.0
    payloads = codecs.encode_setpoints(9, 40, 123, block, flags=codecs.SETPOINT_MONOTONIC)
    assert payloads == [codecs.encode_setpoint(9, 40, 123, block[:, i],
                                               flags=codecs.SETPOINT_MONOTONIC)
                        for i in range(7)]
    seq, first, t_ns, flags, values = codecs.decode_setpoint_values(payloads[3])
    assert (seq, first, t_ns, flags) == (9, 40, 123, codecs.SETPOINT_MONOTONIC)
    assert np.array_equal(np.array(values), block[:, 3].ravel())
    huge = codecs.encode_setpoint(1, 0, 0, np.full((2, 3), 1e308))  # the sum overflows: finite
    assert codecs.decode_setpoint_values(huge)[4] == (1e308,) * 6
    nan = huge[:24] + struct.pack("<6d", 0, 0, 0, 0, math.inf, 0)
    with pytest.raises(CodecError, match="setpoint samples must be finite"):
        codecs.decode_setpoint_values(nan)
    with pytest.raises(CodecError, match="setpoint length = 71 bytes, expected 72 for count"):
        codecs.decode_setpoint_values(huge[:-1])
    with pytest.raises(CodecError, match=r"samples shape = \(0, 7, 3\) must be \(n, axes, 3\)"):
        codecs.encode_setpoints(1, 0, 0, np.zeros((0, 7, 3)))
    with pytest.raises(CodecError, match="samples must be finite"):
        codecs.encode_setpoints(1, 0, 0, np.full((1, 7, 3), math.nan))


def test_setpoint_layout_is_the_documented_one() -> None:
    payload = codecs.encode_setpoint(7, 1000, 500_000_000, np.array([[0.1, 0.2, 0.3]]))
    assert payload[:24] == struct.pack("<BBHIqq", 1, 1, 0, 7, 1000, 500_000_000)
    assert struct.unpack("<3d", payload[24:]) == (0.1, 0.2, 0.3)


def test_setpoint_timestamp_flag() -> None:
    payload = codecs.encode_setpoint(1, 5, 123, np.zeros((1, 3)), flags=codecs.SETPOINT_MONOTONIC)
    assert payload[2:4] == b"\x01\x00"
    assert codecs.decode_setpoint(payload).flags == codecs.SETPOINT_MONOTONIC
    assert codecs.decode_setpoint(codecs.encode_setpoint(1, 5, 123, np.zeros((1, 3)))).flags == 0
    with pytest.raises(CodecError, match="setpoint flags = 0x0002 has unknown bits"):
        codecs.encode_setpoint(1, 5, 123, np.zeros((1, 3)), flags=2)
    with pytest.raises(CodecError, match="setpoint flags = 0x8001 has unknown bits"):
        codecs.decode_setpoint(payload[:2] + b"\x01\x80" + payload[4:])


def test_setpoint_errors() -> None:
    good = codecs.encode_setpoint(1, 0, 0, np.zeros((2, 3)))
    with pytest.raises(CodecError, match=r"samples shape = \(0, 3\) must be \(n, 3\)"):
        codecs.encode_setpoint(1, 0, 0, np.zeros((0, 3)))
    with pytest.raises(CodecError, match=r"samples shape = \(241, 3\)"):
        codecs.encode_setpoint(1, 0, 0, np.zeros((241, 3)))
    with pytest.raises(CodecError, match="samples must be finite"):
        codecs.encode_setpoint(1, 0, 0, np.array([[0.0, math.nan, 0.0]]))
    with pytest.raises(CodecError, match=r"first_sample = 9223372036854775808"):
        codecs.encode_setpoint(1, 2**63, 0, np.zeros((1, 3)))
    with pytest.raises(CodecError, match="setpoint length = 10 bytes is below"):
        codecs.decode_setpoint(good[:10])
    with pytest.raises(CodecError, match="setpoint version = 2 is not 1"):
        codecs.decode_setpoint(b"\x02" + good[1:])
    with pytest.raises(CodecError, match=r"setpoint count = 0 is outside 1\.\.240"):
        codecs.decode_setpoint(good[:1] + b"\x00" + good[2:])
    with pytest.raises(CodecError, match="setpoint length = 71 bytes, expected 72 for count"):
        codecs.decode_setpoint(good[:-1])
    nan = good[:24] + struct.pack("<6d", 0, 0, 0, 0, math.inf, 0)
    with pytest.raises(CodecError, match="setpoint samples must be finite"):
        codecs.decode_setpoint(nan)


@settings(max_examples=100, deadline=None)
@given(seq=st.integers(0, 2**32 - 1), cw=st.none() | st.integers(0, 0xFFFF),
       inj=st.sampled_from(Injection), value=finite, clear=st.booleans())
def test_control_round_trip(seq: int, cw: int | None, inj: Injection, value: float,
                            clear: bool) -> None:
    msg = ControlMessage(seq, cw, inj, value, clear)
    payload = codecs.encode_control(msg)
    assert len(payload) == 20
    assert codecs.decode_control(payload) == msg


def test_control_errors() -> None:
    good = codecs.encode_control(ControlMessage(1, 0x0F))
    with pytest.raises(CodecError, match=r"controlword = 65536 is outside 0..0xFFFF"):
        codecs.encode_control(ControlMessage(1, 0x10000))
    with pytest.raises(CodecError, match="value = nan must be finite"):
        codecs.encode_control(ControlMessage(1, None, Injection.FOLLOWING_ERROR, math.nan))
    with pytest.raises(CodecError, match="control length = 19 bytes, expected 20"):
        codecs.decode_control(good[:-1])
    with pytest.raises(CodecError, match=r"control flags = 0x08 has unknown bits"):
        codecs.decode_control(good[:1] + b"\x08" + good[2:])
    bad_inj = bytearray(codecs.encode_control(ControlMessage(1, None, Injection.OVERCURRENT)))
    bad_inj[8] = 9
    with pytest.raises(CodecError, match=r"injection = 9 is not one of 0 \(none\), 1 "):
        codecs.decode_control(bytes(bad_inj))
    bad_inj[8] = 0
    with pytest.raises(CodecError, match="injection = 0 with the inject flag set"):
        codecs.decode_control(bytes(bad_inj))


def _actual(**kw: object) -> DriveActual:
    base: dict[str, object] = dict(reason=ActualReason.FRAME, state=DriveState.OPERATION_ENABLED,
                statusword=0x1637, fault=FaultCode.NONE, injections=0, seq=5, control_seq=3,
                sample=1234, t_ns=617_000_000, position=0.1, velocity=-0.2, current=1.5,
                demand=0.1000001, following_error=1e-7, max_following_error=2e-7,
                underruns=4, late=1)
    base.update(kw)
    return DriveActual(**base)  # type: ignore[arg-type]


@settings(max_examples=100, deadline=None)
@given(state=st.sampled_from(DriveState), fault=st.sampled_from(FaultCode),
       reason=st.sampled_from(ActualReason), sample=st.integers(-1, 2**62),
       values=st.lists(finite, min_size=6, max_size=6), under=st.integers(0, 2**32 - 1))
def test_actual_round_trip(state: DriveState, fault: FaultCode, reason: ActualReason,
                           sample: int, values: list[float], under: int) -> None:
    a = _actual(state=state, fault=fault, reason=reason, sample=sample, position=values[0],
                velocity=values[1], current=values[2], demand=values[3],
                following_error=values[4], max_following_error=values[5], underruns=under)
    payload = codecs.encode_actual(a)
    assert len(payload) == codecs.ACTUAL_FORMAT.size == 88
    assert codecs.decode_actual(payload) == a


def test_actual_errors() -> None:
    good = codecs.encode_actual(_actual())
    with pytest.raises(CodecError, match="actual length = 87 bytes, expected 88"):
        codecs.decode_actual(good[:-1])
    with pytest.raises(CodecError, match="actual version = 0 is not 1"):
        codecs.decode_actual(b"\x00" + good[1:])
    with pytest.raises(CodecError, match=r"actual state = 9 is not a CiA 402 state"):
        codecs.decode_actual(good[:2] + b"\x09" + good[3:])
    with pytest.raises(CodecError, match=r"actual fault = 0x1234 is not a known fault code"):
        codecs.decode_actual(good[:6] + struct.pack("<H", 0x1234) + good[8:])
    with pytest.raises(CodecError, match=r"actual position = nan must be finite"):
        codecs.decode_actual(good[:32] + struct.pack("<d", math.nan) + good[40:])


def test_fault_codes_have_texts_and_labels() -> None:
    assert set(codecs.FAULT_TEXT) == set(FaultCode)
    assert FaultCode.FOLLOWING_ERROR == 0x8611 and FaultCode.OVERCURRENT == 0x2310
    assert DriveState.OPERATION_ENABLED.label == "Operation enabled"
    assert DriveState.NOT_READY_TO_SWITCH_ON.label == "Not ready to switch on"
    assert (codecs.CW_SHUTDOWN, codecs.CW_SWITCH_ON, codecs.CW_ENABLE_OPERATION) == (6, 7, 15)
