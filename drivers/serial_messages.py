"""Payloads of the serial link's frames: samples, commands, sync, heartbeats, errors.

Analogue values use the same converter codes as the CAN protocol (scalings from drivers/rig.dbc,
one source of truth), except that the valve command echo keeps the D/A's 16 bits here. All
fields are little-endian; layouts are in docs/protocol.md ("Serial messages").
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from drivers.can_codec import RigCodec
from drivers.serial_framing import SerialFrame, encode_frame
from rig.backend import STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Command, Sample
from rig.errors import ProtocolError

TYPE_SAMPLE = 0x01  # node -> supervisor, one per control period
TYPE_COMMAND = 0x02  # supervisor -> node, one per control period
TYPE_SYNC = 0x03  # supervisor -> node: lockstep, sample one period
TYPE_HEARTBEAT = 0x04  # both ways, 10 Hz
TYPE_ERROR = 0x05  # node -> supervisor: fault appeared or cleared

_SAMPLE = struct.Struct("<IHHHhhhB")  # seq, p1, p2, supply, velocity, position, echo, flags
_COMMAND = struct.Struct("<IhhB")  # seq, valve, setpoint, flags
_SYNC = struct.Struct("<I")  # sync counter
_HEARTBEAT = struct.Struct("<BB")  # state, lockstep
_ERROR = struct.Struct("<HHB")  # error code, bad frames, detail

SAMPLE_SOLENOID = 1 << 0
SAMPLE_BYPASS = 1 << 1
SAMPLE_WATCHDOG = 1 << 2
SAMPLE_SENSOR_FAULT = 1 << 3
SAMPLE_OUTPUTS_DISABLED = 1 << 4
COMMAND_SOLENOID = 1 << 0
COMMAND_ENABLE = 1 << 1

PAYLOAD_BYTES = {
    TYPE_SAMPLE: _SAMPLE.size,
    TYPE_COMMAND: _COMMAND.size,
    TYPE_SYNC: _SYNC.size,
    TYPE_HEARTBEAT: _HEARTBEAT.size,
    TYPE_ERROR: _ERROR.size,
}
SEQ_MODULO = 1 << 32


@dataclass(frozen=True, slots=True)
class SerialHeartbeat:
    state: int
    lockstep: bool


@dataclass(frozen=True, slots=True)
class SerialError:
    error_code: int
    bad_frames: int
    detail: int


def _check(frame: SerialFrame, expected_type: int) -> None:
    if frame.type != expected_type:
        raise ProtocolError(f"serial frame type {frame.type}: expected {expected_type}")
    n = PAYLOAD_BYTES[expected_type]
    if len(frame.payload) != n:
        raise ProtocolError(f"serial frame type {frame.type}: payload {len(frame.payload)} bytes, expected {n}")


class SerialCodec:
    """Sample/Command <-> serial frames, with the CAN protocol's scalings."""

    def __init__(self, can_codec: RigCodec | None = None) -> None:
        c = can_codec or RigCodec()
        self.p1, self.p2, self.supply = c.p1, c.p2, c.supply
        self.velocity, self.position = c.velocity, c.position
        self.echo = c.valve  # 16-bit, as the D/A
        self.valve, self.setpoint = c.valve, c.setpoint

    def encode_sample(self, s: Sample) -> bytes:
        flags = (
            (SAMPLE_SOLENOID if s.solenoid_energised else 0)
            | (SAMPLE_BYPASS if s.bypass_open else 0)
            | (SAMPLE_WATCHDOG if s.status & STATUS_WATCHDOG else 0)
            | (SAMPLE_SENSOR_FAULT if s.status & STATUS_SENSOR_FAULT else 0)
            | (SAMPLE_OUTPUTS_DISABLED if s.status & STATUS_OUTPUTS_DISABLED else 0)
        )
        payload = _SAMPLE.pack(
            s.seq % SEQ_MODULO,
            self.p1.code(s.p1_Pa),
            self.p2.code(s.p2_Pa),
            self.supply.code(s.supply_pressure_Pa),
            self.velocity.code(s.velocity_m_s),
            self.position.code(s.position_m),
            self.echo.code(s.valve_command),
            flags,
        )
        return encode_frame(TYPE_SAMPLE, payload)

    def decode_sample(self, frame: SerialFrame, rate_Hz: float) -> Sample:
        """The Sample; ``seq`` is the 32-bit wire sequence and ``t_s`` = seq / rate."""
        _check(frame, TYPE_SAMPLE)
        seq, p1, p2, ps, v, x, e, flags = _SAMPLE.unpack(frame.payload)
        status = (
            (STATUS_WATCHDOG if flags & SAMPLE_WATCHDOG else 0)
            | (STATUS_SENSOR_FAULT if flags & SAMPLE_SENSOR_FAULT else 0)
            | (STATUS_OUTPUTS_DISABLED if flags & SAMPLE_OUTPUTS_DISABLED else 0)
        )
        return Sample(
            seq=seq,
            t_s=seq / rate_Hz,
            p1_Pa=self.p1.value(p1),
            p2_Pa=self.p2.value(p2),
            velocity_m_s=self.velocity.value(v),
            position_m=self.position.value(x),
            supply_pressure_Pa=self.supply.value(ps),
            valve_command=self.echo.value(e),
            solenoid_energised=bool(flags & SAMPLE_SOLENOID),
            bypass_open=bool(flags & SAMPLE_BYPASS),
            status=status,
        )

    def encode_command(self, c: Command, enable: bool) -> bytes:
        for label, v in (("valve_command", c.valve_command), ("position_setpoint_m", c.position_setpoint_m)):
            if not math.isfinite(v):
                raise ProtocolError(f"command seq {c.seq}: {label} = {v!r}: must be finite to be sent")
        flags = (COMMAND_SOLENOID if c.solenoid_energise else 0) | (COMMAND_ENABLE if enable else 0)
        payload = _COMMAND.pack(
            c.seq % SEQ_MODULO, self.valve.code(c.valve_command), self.setpoint.code(c.position_setpoint_m), flags
        )
        return encode_frame(TYPE_COMMAND, payload)

    def decode_command(self, frame: SerialFrame) -> tuple[Command, bool]:
        _check(frame, TYPE_COMMAND)
        seq, valve, setpoint, flags = _COMMAND.unpack(frame.payload)
        if valve == self.valve.invalid or setpoint == self.setpoint.invalid:
            raise ProtocolError("serial command: reserved code in valve command or setpoint")
        cmd = Command(
            seq=seq,
            valve_command=self.valve.value(valve),
            solenoid_energise=bool(flags & COMMAND_SOLENOID),
            position_setpoint_m=self.setpoint.value(setpoint),
        )
        return cmd, bool(flags & COMMAND_ENABLE)

    @staticmethod
    def encode_sync(counter: int) -> bytes:
        return encode_frame(TYPE_SYNC, _SYNC.pack(counter % SEQ_MODULO))

    @staticmethod
    def decode_sync(frame: SerialFrame) -> int:
        _check(frame, TYPE_SYNC)
        (counter,) = _SYNC.unpack(frame.payload)
        return int(counter)

    @staticmethod
    def encode_heartbeat(state: int, lockstep: bool) -> bytes:
        return encode_frame(TYPE_HEARTBEAT, _HEARTBEAT.pack(state & 0xFF, int(lockstep)))

    @staticmethod
    def decode_heartbeat(frame: SerialFrame) -> SerialHeartbeat:
        _check(frame, TYPE_HEARTBEAT)
        state, lockstep = _HEARTBEAT.unpack(frame.payload)
        return SerialHeartbeat(state, bool(lockstep))

    @staticmethod
    def encode_error(e: SerialError) -> bytes:
        return encode_frame(TYPE_ERROR, _ERROR.pack(e.error_code & 0xFFFF, min(e.bad_frames, 0xFFFF), e.detail & 0xFF))

    @staticmethod
    def decode_error(frame: SerialFrame) -> SerialError:
        _check(frame, TYPE_ERROR)
        return SerialError(*_ERROR.unpack(frame.payload))
