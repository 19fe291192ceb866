"""Serial framing: CRC-16, streaming decode in any chunks, resynchronisation after garbage."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.serial_framing import (
    MAX_PAYLOAD,
    SOF,
    FrameDecoder,
    SerialFrame,
    crc16_ccitt_false,
    encode_frame,
)
from drivers.serial_messages import (
    TYPE_COMMAND,
    TYPE_SAMPLE,
    SerialCodec,
    SerialError,
)
from rig.backend import Command, Sample
from rig.errors import ProtocolError

frames = st.builds(SerialFrame, st.integers(0, 255), st.binary(max_size=MAX_PAYLOAD))
CODEC = SerialCodec()


def _chunks(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    out, last = [], 0
    for p in points + [len(data)]:
        out.append(data[last:p])
        last = p
    return out


def _feed(dec: FrameDecoder, data: bytes, cuts: list[int]) -> list[SerialFrame]:
    out = []
    for chunk in _chunks(data, cuts):
        out += dec.feed(chunk)
    return out


def test_crc16_check_value_and_frame_layout():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    raw = encode_frame(0x02, b"\x01\x02\x03")
    assert raw[:2] == SOF and raw[2] == 3 and raw[3] == 0x02 and raw[4:7] == b"\x01\x02\x03"
    assert int.from_bytes(raw[7:], "big") == crc16_ccitt_false(raw[2:7])


def test_encode_refuses_what_cannot_be_framed():
    with pytest.raises(ProtocolError, match="payload"):
        encode_frame(1, bytes(MAX_PAYLOAD + 1))
    with pytest.raises(ProtocolError, match="type"):
        encode_frame(256, b"")


@given(st.lists(frames, max_size=20), st.lists(st.integers(0, 10_000), max_size=30))
def test_frames_in_any_chunks_decode_in_order(fs, cuts):
    dec = FrameDecoder()
    got = _feed(dec, b"".join(encode_frame(f.type, f.payload) for f in fs), cuts)
    assert got == fs
    assert dec.resyncs == 0 and dec.bad_frames == 0 and dec.buffered == 0


@settings(max_examples=300)
@given(st.binary(max_size=600), st.lists(st.integers(0, 10_000), max_size=30))
def test_random_bytes_never_crash_the_decoder(data, cuts):
    dec = FrameDecoder()
    for f in _feed(dec, data, cuts):
        assert isinstance(f, SerialFrame) and len(f.payload) <= MAX_PAYLOAD
    assert dec.buffered <= len(data)


# Garbage rich in start sequences and plausible lengths: the hard case for a length-prefixed format.
garbage = st.lists(
    st.one_of(
        st.binary(max_size=8),
        st.just(SOF),
        st.just(SOF + bytes([MAX_PAYLOAD])),
        st.just(SOF + b"\x05\x01"),
        st.just(b"\xa5"),
    ),
    max_size=20,
).map(b"".join)


@settings(max_examples=300)
@given(garbage, st.lists(frames, min_size=1, max_size=8), st.lists(st.integers(0, 10_000), max_size=20))
def test_decoder_resynchronises_after_garbage_and_finds_every_frame_that_follows(junk, fs, cuts):
    dec = FrameDecoder()
    got = _feed(dec, junk + b"".join(encode_frame(f.type, f.payload) for f in fs), cuts)
    assert got[len(got) - len(fs) :] == fs
    if junk:
        assert dec.resyncs >= 1
    assert dec.buffered == 0


@given(st.lists(frames, min_size=1, max_size=6), st.data())
def test_a_damaged_frame_is_dropped_counted_and_the_rest_found(fs, data):
    k = data.draw(st.integers(0, len(fs) - 1))
    raw = [bytearray(encode_frame(f.type, f.payload)) for f in fs]
    pos = data.draw(st.integers(2, len(raw[k]) - 1))  # anywhere after the start sequence
    raw[k][pos] ^= data.draw(st.integers(1, 255))
    tail = SerialFrame(9, b"end")
    dec = FrameDecoder()
    got = dec.feed(b"".join(bytes(r) for r in raw) + encode_frame(tail.type, tail.payload))
    assert got == fs[:k] + fs[k + 1 :] + [tail]
    assert dec.bad_frames >= 1 and dec.resyncs >= 1 and dec.buffered == 0


def test_decoder_counts_resyncs_per_loss_of_sync_and_resets():
    dec = FrameDecoder()
    f = encode_frame(1, b"abc")
    assert dec.feed(b"xyz" + f + b"\x00\x00" + f) == [SerialFrame(1, b"abc")] * 2
    assert dec.resyncs == 2 and dec.discarded_bytes == 5
    dec.feed(f[:5])
    assert dec.buffered == 5
    dec.reset()
    assert dec.buffered == 0 and dec.feed(f) == [SerialFrame(1, b"abc")]


def test_a_start_sequence_in_garbage_does_not_hold_back_the_frames_behind_it():
    dec = FrameDecoder()
    f = encode_frame(7, b"\x10\x20")
    got = dec.feed(SOF + bytes([MAX_PAYLOAD, 1]) + f)  # announces 64 bytes that never come
    assert got == [SerialFrame(7, b"\x10\x20")] and dec.bad_frames == 1


# -- messages ---------------------------------------------------------------------------------


def _in_range(sc, *, nan=True):
    lo = sc.lo * sc.scale + sc.offset - 0.49 * sc.scale
    hi = sc.hi * sc.scale + sc.offset + 0.49 * sc.scale
    finite = st.floats(lo, hi, allow_nan=False)
    return st.one_of(finite, st.just(math.nan)) if nan else finite


samples = st.builds(
    Sample,
    seq=st.integers(0, 2**40),
    t_s=st.just(0.0),
    p1_Pa=_in_range(CODEC.p1),
    p2_Pa=_in_range(CODEC.p2),
    velocity_m_s=_in_range(CODEC.velocity),
    position_m=_in_range(CODEC.position),
    supply_pressure_Pa=_in_range(CODEC.supply),
    valve_command=_in_range(CODEC.echo),
    solenoid_energised=st.booleans(),
    bypass_open=st.booleans(),
    status=st.integers(0, 7),
)


@given(samples)
def test_serial_sample_round_trip_within_one_step(s):
    (frame,) = FrameDecoder().feed(CODEC.encode_sample(s))
    got = CODEC.decode_sample(frame, rate_Hz=1000.0)
    assert got.seq == s.seq % 2**32
    for name, sc in (
        ("p1_Pa", CODEC.p1),
        ("p2_Pa", CODEC.p2),
        ("supply_pressure_Pa", CODEC.supply),
        ("velocity_m_s", CODEC.velocity),
        ("position_m", CODEC.position),
        ("valve_command", CODEC.echo),
    ):
        a, b = getattr(got, name), getattr(s, name)
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= sc.scale, name
    assert (got.solenoid_energised, got.bypass_open, got.status) == (s.solenoid_energised, s.bypass_open, s.status)


@given(
    st.builds(
        Command,
        seq=st.integers(0, 2**40),
        valve_command=_in_range(CODEC.valve, nan=False),
        solenoid_energise=st.booleans(),
        position_setpoint_m=_in_range(CODEC.setpoint, nan=False),
    ),
    st.booleans(),
)
def test_serial_command_round_trip_within_one_step(c, enable):
    (frame,) = FrameDecoder().feed(CODEC.encode_command(c, enable))
    got, got_enable = CODEC.decode_command(frame)
    assert got.seq == c.seq % 2**32 and got_enable == enable and got.solenoid_energise == c.solenoid_energise
    assert abs(got.valve_command - c.valve_command) <= CODEC.valve.scale
    assert abs(got.position_setpoint_m - c.position_setpoint_m) <= CODEC.setpoint.scale


@given(frames)
def test_random_frames_decode_as_messages_or_raise_protocol_error(f):
    for fn in (
        lambda fr: CODEC.decode_sample(fr, 1000.0),
        CODEC.decode_command,
        CODEC.decode_sync,
        CODEC.decode_heartbeat,
        CODEC.decode_error,
    ):
        try:
            fn(f)
        except ProtocolError:
            pass


def test_message_types_and_lengths_are_checked():
    (frame,) = FrameDecoder().feed(CODEC.encode_sync(5))
    assert CODEC.decode_sync(frame) == 5
    with pytest.raises(ProtocolError, match="expected 1"):
        CODEC.decode_sample(frame, 1000.0)
    with pytest.raises(ProtocolError, match="payload"):
        CODEC.decode_command(SerialFrame(TYPE_COMMAND, b"\x00"))
    with pytest.raises(ProtocolError, match="finite"):
        CODEC.encode_command(Command(1, math.inf, True, 0.0), True)
    hb = CODEC.decode_heartbeat(FrameDecoder().feed(CODEC.encode_heartbeat(5, True))[0])
    assert hb.state == 5 and hb.lockstep
    err = SerialError(0x8130, 3, 1)
    assert CODEC.decode_error(FrameDecoder().feed(CODEC.encode_error(err))[0]) == err
    assert TYPE_SAMPLE != TYPE_COMMAND
