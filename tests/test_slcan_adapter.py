"""The SLCAN (Lawicel) adapter emulation: commands, answers and frame lines."""

from __future__ import annotations

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim_backend.slcan_adapter import ERROR, OK, SlcanAdapter, decode_frame, encode_frame


class _Port:
    slave_path = "/dev/null"

    def write(self, data: bytes) -> None:
        pass


@pytest.fixture
def adapter():
    with (
        can.Bus(interface="virtual", channel="slcan-unit") as bus,
        can.Bus(interface="virtual", channel="slcan-unit") as far,
    ):
        yield SlcanAdapter(_Port(), bus), far


def test_commands_are_answered_as_a_lawicel_adapter_does(adapter):
    a, far = adapter
    assert a.handle_line(b"t1232AABB") == ERROR  # channel closed
    assert a.handle_line(b"S8") == OK and a.bitrate_bit_s == 1_000_000
    assert a.handle_line(b"") == OK
    assert a.handle_line(b"O") == OK and a.is_open
    assert a.handle_line(b"S6") == ERROR  # bit rate only while closed
    assert a.handle_line(b"V").startswith(b"V") and a.handle_line(b"F") == b"F00\r"
    assert a.handle_line(b"t1232AABB") == b"z\r"
    msg = far.recv(1.0)
    assert msg.arbitration_id == 0x123 and bytes(msg.data) == b"\xaa\xbb" and not msg.is_extended_id
    assert a.handle_line(b"T1ABCDEF01FF") == b"Z\r"
    assert far.recv(1.0).is_extended_id
    assert a.handle_line(b"t12") == ERROR and a.handle_line(b"t1239") == ERROR and a.handle_line(b"?") == ERROR
    assert a.handle_line(b"C") == OK and not a.is_open


@given(st.integers(0, 0x7FF), st.binary(max_size=8), st.booleans())
def test_frame_lines_round_trip(arb, data, extended):
    if extended:
        arb |= 0x1000_0000
    msg = can.Message(arbitration_id=arb, data=data, is_extended_id=extended)
    line = encode_frame(msg)
    assert line.endswith(b"\r")
    back = decode_frame(line[:-1])
    assert (back.arbitration_id, bytes(back.data), back.is_extended_id) == (arb, data, extended)


def test_error_frames_are_not_sent_to_the_host():
    assert encode_frame(can.Message(is_error_frame=True)) is None
