"""Encode and decode the rig's CAN frames (``drivers/rig.dbc``) with cantools.

One :class:`RigCodec` turns a :class:`rig.backend.Sample` into the I/O node's two sensor frames
and a :class:`rig.backend.Command` into the supervisor's command frame, and back. Every frame
carries a 4-bit rolling counter and ends with a CRC-8 SAE J1850 over the identifier and the data;
a frame with an unknown identifier, a wrong length or a bad checksum raises
:class:`rig.errors.ProtocolError`, and so does a repeated or backwards counter
(:class:`CounterCheck`). Analogue values travel as converter codes (scaling in the DBC); a
reserved code means "invalid" and decodes as NaN. The layout is documented in docs/protocol.md.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import cantools
from cantools.database.can import Database, Message

from rig.backend import STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Command, Sample
from rig.errors import ProtocolError

DBC_PATH = Path(__file__).with_name("rig.dbc")

# Default node ids the DBC's identifiers are written for (CANopen: function code + node id).
DBC_IO_NODE_ID = 1
DBC_SUPERVISOR_NODE_ID = 127

SAMPLE_SEQ_BITS = 11  # IO_MOTION.SeqHigh (7) * 16 + Counter (4)
COMMAND_SEQ_BITS = 16  # SV_COMMAND.SeqHigh (12) * 16 + Counter (4)
COUNTER_MODULO = 16
RESYNC_AFTER_S = 0.05  # a counter after this much silence starts afresh (the far end restarted)

# Heartbeat states (CANopen NMT codes).
STATE_BOOT = 0
STATE_STOPPED = 4  # outputs disabled
STATE_OPERATIONAL = 5  # armed
STATE_PRE_OPERATIONAL = 127

# Emergency error codes (IO_EMCY.ErrorCode).
EMCY_NO_ERROR = 0x0000
EMCY_GENERIC = 0x1000
EMCY_SENSOR_FAULT = 0x5000
EMCY_COMMAND_TIMEOUT = 0x8130
EMCY_PROTOCOL_ERROR = 0x8200

# Messages sent by the I/O node and by the supervisor, and those sent only in lockstep.
IO_MESSAGES = ("IO_EMCY", "IO_PRESSURES", "IO_MOTION", "IO_HEARTBEAT")
SUPERVISOR_MESSAGES = ("SYNC", "SV_COMMAND", "SV_HEARTBEAT")
LOCKSTEP_ONLY = ("SYNC",)


@lru_cache(maxsize=1)
def load_database() -> Database:
    """The rig's DBC, parsed once."""
    db = cantools.database.load_file(str(DBC_PATH), strict=True)
    if not isinstance(db, Database):
        raise ProtocolError(f"{DBC_PATH.name}: not a CAN database (cantools read {type(db).__name__})")
    return db


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8 = _crc8_table()


def crc8_sae_j1850(data: bytes, crc: int = 0xFF) -> int:
    """CRC-8 SAE J1850: polynomial 0x1D, initial 0xFF, final XOR 0xFF (check "123456789" = 0x4B)."""
    for b in data:
        crc = _CRC8[crc ^ b]
    return crc ^ 0xFF


def frame_crc(arbitration_id: int, data: bytes) -> int:
    """The checksum a frame carries in its last byte: over the id (2 bytes LE) and data[:-1]."""
    return crc8_sae_j1850(bytes((arbitration_id & 0xFF, (arbitration_id >> 8) & 0x07)) + data[:-1])


@dataclass(frozen=True, slots=True)
class Frame:
    """A classic CAN data frame with an 11-bit identifier, independent of python-can."""

    arbitration_id: int
    data: bytes


@dataclass(frozen=True, slots=True)
class Decoded:
    """A frame that passed the identifier, length and checksum checks; signals as raw codes."""

    name: str
    arbitration_id: int
    counter: int
    signals: Mapping[str, int]


@dataclass(frozen=True, slots=True)
class Heartbeat:
    state: int
    lockstep: bool
    counter: int


@dataclass(frozen=True, slots=True)
class Emergency:
    error_code: int
    error_register: int
    bad_frames: int
    detail: int


@dataclass(frozen=True, slots=True)
class _Scaling:
    """Raw-code conversion of one analogue signal: code = round(value / scale)."""

    scale: float
    offset: float
    lo: int  # lowest valid code
    hi: int  # highest valid code
    invalid: int  # code that means "no valid value" (NaN)

    def code(self, value: float) -> int:
        if math.isnan(value):
            return self.invalid
        if math.isinf(value):
            return self.hi if value > 0 else self.lo
        c = round((value - self.offset) / self.scale)
        return self.lo if c < self.lo else self.hi if c > self.hi else c

    def value(self, code: int) -> float:
        if code == self.invalid:
            return math.nan
        return code * self.scale + self.offset


def _scaling(message: Message, name: str) -> _Scaling:
    sig = message.get_signal_by_name(name)
    invalid = [int(k) for k, v in (sig.choices or {}).items() if str(v) == "INVALID"]
    if len(invalid) != 1:
        raise ProtocolError(f"{DBC_PATH.name}: {message.name}.{name}: needs exactly one INVALID value")
    if sig.minimum is None or sig.maximum is None:
        raise ProtocolError(f"{DBC_PATH.name}: {message.name}.{name}: needs a minimum and a maximum")
    lo = round((sig.minimum - sig.offset) / sig.scale)
    hi = round((sig.maximum - sig.offset) / sig.scale)
    return _Scaling(float(sig.scale), float(sig.offset), lo, hi, invalid[0])


def _raw_code(message: str, signal: str, value: object) -> int:
    """A signal's raw code (decoded without scaling or choices, so cantools gives a whole number)."""
    if isinstance(value, int | float) and not isinstance(value, bool) and float(value).is_integer():
        return int(value)
    raise ProtocolError(f"{message}.{signal} = {value!r}: not a raw code")


def _id_for(name: str, dbc_id: int, io_node_id: int, supervisor_node_id: int) -> int:
    if name == "SYNC":
        return dbc_id
    if name == "SV_HEARTBEAT":
        return dbc_id - DBC_SUPERVISOR_NODE_ID + supervisor_node_id
    return dbc_id - DBC_IO_NODE_ID + io_node_id  # functions addressed to or sent by the I/O node


class RigCodec:
    """Frames of the rig protocol for one I/O node and one supervisor (node ids as configured)."""

    def __init__(
        self,
        io_node_id: int = DBC_IO_NODE_ID,
        supervisor_node_id: int = DBC_SUPERVISOR_NODE_ID,
        database: Database | None = None,
    ) -> None:
        for label, nid in (("io_node_id", io_node_id), ("supervisor_node_id", supervisor_node_id)):
            if not 1 <= nid <= 127:
                raise ProtocolError(f"{label} = {nid!r}: allowed 1..127 (CANopen node id)")
        if io_node_id == supervisor_node_id:
            raise ProtocolError(f"io_node_id and supervisor_node_id are both {io_node_id}: must differ")
        self.db = database or load_database()
        self.ids: dict[str, int] = {}
        self._by_id: dict[int, Message] = {}
        for m in self.db.messages:
            arb = _id_for(m.name, m.frame_id, io_node_id, supervisor_node_id)
            self.ids[m.name] = arb
            self._by_id[arb] = m
        self._msg = {m.name: m for m in self.db.messages}
        pr, mo, cmd = self._msg["IO_PRESSURES"], self._msg["IO_MOTION"], self._msg["SV_COMMAND"]
        self.p1 = _scaling(pr, "P1")
        self.p2 = _scaling(pr, "P2")
        self.supply = _scaling(pr, "SupplyPressure")
        self.velocity = _scaling(mo, "Velocity")
        self.position = _scaling(mo, "Position")
        self.echo = _scaling(mo, "ValveEcho")
        self.valve = _scaling(cmd, "ValveCommand")
        self.setpoint = _scaling(cmd, "PositionSetpoint")

    # -- generic frames --------------------------------------------------------------------

    def name_of(self, arbitration_id: int) -> str | None:
        m = self._by_id.get(arbitration_id)
        return m.name if m else None

    def encode(self, name: str, signals: Mapping[str, int], counter: int) -> Frame:
        """A frame from raw signal codes; fills in Counter and CRC."""
        m = self._msg[name]
        raw = dict(signals)
        raw["Counter"] = counter % COUNTER_MODULO
        raw["CRC"] = 0
        data = bytearray(m.encode(raw, scaling=False, strict=False))
        arb = self.ids[name]
        data[-1] = frame_crc(arb, bytes(data))
        return Frame(arb, bytes(data))

    def decode(self, frame: Frame) -> Decoded:
        """Check identifier, length and checksum; raise ProtocolError on any mismatch."""
        m = self._by_id.get(frame.arbitration_id)
        if m is None:
            raise ProtocolError(f"CAN id 0x{frame.arbitration_id:03X}: not a rig message")
        data = bytes(frame.data)
        if len(data) != m.length:
            raise ProtocolError(
                f"CAN id 0x{frame.arbitration_id:03X} ({m.name}): length {len(data)}, expected {m.length}"
            )
        crc = frame_crc(frame.arbitration_id, data)
        if data[-1] != crc:
            raise ProtocolError(
                f"CAN id 0x{frame.arbitration_id:03X} ({m.name}): checksum 0x{data[-1]:02X}, expected 0x{crc:02X}"
            )
        signals = m.decode(data, decode_choices=False, scaling=False)
        if not isinstance(signals, Mapping):  # only a multiplexed container message decodes to a list
            raise ProtocolError(f"CAN id 0x{frame.arbitration_id:03X} ({m.name}): not a plain message")
        raw = {k: _raw_code(m.name, k, v) for k, v in signals.items()}
        return Decoded(m.name, frame.arbitration_id, raw["Counter"], raw)

    # -- samples ---------------------------------------------------------------------------

    def encode_sample(self, s: Sample) -> tuple[Frame, Frame]:
        """IO_PRESSURES and IO_MOTION for one period; the wire sequence is s.seq mod 2**11."""
        seq = s.seq % (1 << SAMPLE_SEQ_BITS)
        pressures = self.encode(
            "IO_PRESSURES",
            {
                "P1": self.p1.code(s.p1_Pa),
                "P2": self.p2.code(s.p2_Pa),
                "SupplyPressure": self.supply.code(s.supply_pressure_Pa),
                "Solenoid": int(s.solenoid_energised),
                "Bypass": int(s.bypass_open),
                "Watchdog": int(bool(s.status & STATUS_WATCHDOG)),
                "SensorFault": int(bool(s.status & STATUS_SENSOR_FAULT)),
            },
            seq,
        )
        motion = self.encode(
            "IO_MOTION",
            {
                "Velocity": self.velocity.code(s.velocity_m_s),
                "Position": self.position.code(s.position_m),
                "ValveEcho": self.echo.code(s.valve_command),
                "SeqHigh": seq >> 4,
                "OutputsDisabled": int(bool(s.status & STATUS_OUTPUTS_DISABLED)),
            },
            seq,
        )
        return pressures, motion

    def decode_sample(self, pressures: Decoded, motion: Decoded, rate_Hz: float) -> Sample:
        """The Sample of one period; ``seq`` is the 11-bit wire sequence, ``t_s`` = seq / rate."""
        if pressures.name != "IO_PRESSURES" or motion.name != "IO_MOTION":
            raise ProtocolError(f"expected IO_PRESSURES and IO_MOTION, got {pressures.name} and {motion.name}")
        if pressures.counter != motion.counter:
            raise ProtocolError(
                f"IO_PRESSURES counter {pressures.counter} and IO_MOTION counter "
                f"{motion.counter} differ: frames of different periods"
            )
        p, m = pressures.signals, motion.signals
        seq = (m["SeqHigh"] << 4) | motion.counter
        status = (
            (STATUS_WATCHDOG if p["Watchdog"] else 0)
            | (STATUS_SENSOR_FAULT if p["SensorFault"] else 0)
            | (STATUS_OUTPUTS_DISABLED if m["OutputsDisabled"] else 0)
        )
        return Sample(
            seq=seq,
            t_s=seq / rate_Hz,
            p1_Pa=self.p1.value(p["P1"]),
            p2_Pa=self.p2.value(p["P2"]),
            velocity_m_s=self.velocity.value(m["Velocity"]),
            position_m=self.position.value(m["Position"]),
            supply_pressure_Pa=self.supply.value(p["SupplyPressure"]),
            valve_command=self.echo.value(m["ValveEcho"]),
            solenoid_energised=bool(p["Solenoid"]),
            bypass_open=bool(p["Bypass"]),
            status=status,
        )

    # -- commands --------------------------------------------------------------------------

    def encode_command(self, c: Command, enable: bool) -> Frame:
        """SV_COMMAND; the wire sequence is c.seq mod 2**16. A non-finite command is refused."""
        for label, v in (("valve_command", c.valve_command), ("position_setpoint_m", c.position_setpoint_m)):
            if not math.isfinite(v):
                raise ProtocolError(f"command seq {c.seq}: {label} = {v!r}: must be finite to be sent")
        seq = c.seq % (1 << COMMAND_SEQ_BITS)
        return self.encode(
            "SV_COMMAND",
            {
                "ValveCommand": self.valve.code(c.valve_command),
                "PositionSetpoint": self.setpoint.code(c.position_setpoint_m),
                "SeqHigh": seq >> 4,
                "Solenoid": int(c.solenoid_energise),
                "Enable": int(enable),
            },
            seq,
        )

    def decode_command(self, d: Decoded) -> tuple[Command, bool]:
        """(Command with the 16-bit wire sequence, outputs enabled). Reserved codes are refused."""
        if d.name != "SV_COMMAND":
            raise ProtocolError(f"expected SV_COMMAND, got {d.name}")
        s = d.signals
        if s["ValveCommand"] == self.valve.invalid or s["PositionSetpoint"] == self.setpoint.invalid:
            raise ProtocolError("SV_COMMAND: reserved code in ValveCommand or PositionSetpoint")
        cmd = Command(
            seq=(s["SeqHigh"] << 4) | d.counter,
            valve_command=self.valve.value(s["ValveCommand"]),
            solenoid_energise=bool(s["Solenoid"]),
            position_setpoint_m=self.setpoint.value(s["PositionSetpoint"]),
        )
        return cmd, bool(s["Enable"])

    # -- sync, heartbeats, emergencies ------------------------------------------------------

    def encode_sync(self, counter: int) -> Frame:
        return self.encode("SYNC", {}, counter)

    def encode_heartbeat(self, sender: str, state: int, lockstep: bool, counter: int) -> Frame:
        """``sender`` is "io" (IO_HEARTBEAT) or "supervisor" (SV_HEARTBEAT)."""
        name = {"io": "IO_HEARTBEAT", "supervisor": "SV_HEARTBEAT"}[sender]
        return self.encode(name, {"State": state & 0xFF, "Lockstep": int(lockstep)}, counter)

    def decode_heartbeat(self, d: Decoded) -> Heartbeat:
        if d.name not in ("IO_HEARTBEAT", "SV_HEARTBEAT"):
            raise ProtocolError(f"expected a heartbeat, got {d.name}")
        return Heartbeat(d.signals["State"], bool(d.signals["Lockstep"]), d.counter)

    def encode_emcy(self, e: Emergency, counter: int) -> Frame:
        return self.encode(
            "IO_EMCY",
            {
                "ErrorCode": e.error_code & 0xFFFF,
                "ErrorRegister": e.error_register & 0xFF,
                "BadFrames": min(e.bad_frames, 0xFFFF),
                "Detail": e.detail & 0xFF,
            },
            counter,
        )

    def decode_emcy(self, d: Decoded) -> Emergency:
        if d.name != "IO_EMCY":
            raise ProtocolError(f"expected IO_EMCY, got {d.name}")
        s = d.signals
        return Emergency(s["ErrorCode"], s["ErrorRegister"], s["BadFrames"], s["Detail"])


class CounterCheck:
    """Rolling-counter check per identifier (as AUTOSAR E2E): a repeated or backwards counter is a
    stale or replayed frame and raises ProtocolError; a forward jump means frames were lost on the
    way, which is counted in ``lost`` while the (fresh) frame is accepted.
    """

    MAX_FORWARD_JUMP = COUNTER_MODULO // 2

    def __init__(self, resync_after_s: float | None = None) -> None:
        self.resync_after_s = resync_after_s
        self._last: dict[int, int] = {}
        self._seen_s: dict[int, float] = {}
        self.lost = 0

    def check(self, d: Decoded, now_s: float | None = None) -> None:
        """Raise ProtocolError for a stale counter. With ``resync_after_s``, a frame after a silence
        that long starts afresh (the sender may have restarted), as E2E receivers re-initialise."""
        arb = d.arbitration_id
        if self.resync_after_s is not None:
            now_s = time.monotonic() if now_s is None else now_s
            seen = self._seen_s.get(arb)
            self._seen_s[arb] = now_s
            if seen is not None and now_s - seen > self.resync_after_s:
                self._last.pop(arb, None)
        last = self._last.get(arb)
        if last is not None:
            delta = (d.counter - last) % COUNTER_MODULO
            if delta == 0 or delta > self.MAX_FORWARD_JUMP:
                raise ProtocolError(
                    f"CAN id 0x{arb:03X} ({d.name}): counter {d.counter} after {last}: repeated or out of order"
                )
            self.lost += delta - 1
        self._last[arb] = d.counter

    def reset(self, arbitration_id: int | None = None) -> None:
        """Forget the last counter (after a resynchronisation or a long gap)."""
        if arbitration_id is None:
            self._last.clear()
        else:
            self._last.pop(arbitration_id, None)


class SequenceUnwrapper:
    """Turn a wire sequence of ``bits`` bits back into an ever-growing integer."""

    def __init__(self, bits: int) -> None:
        self.modulo = 1 << bits
        self._last: int | None = None

    def unwrap(self, wire: int) -> int:
        if self._last is None:
            self._last = wire
        else:
            delta = (wire - self._last) % self.modulo
            if delta >= self.modulo // 2:  # behind: a replay or reordering, keep it behind
                delta -= self.modulo
            self._last += delta
        return self._last


class SampleAssembler:
    """Pair IO_PRESSURES and IO_MOTION of one period (same counter) into a Sample.

    The node sends IO_PRESSURES first; IO_MOTION completes the pair. A frame left without its
    partner counts in ``unpaired`` and is dropped.
    """

    def __init__(self, codec: RigCodec, rate_Hz: float) -> None:
        self.codec = codec
        self.rate_Hz = rate_Hz
        self.unwrapper = SequenceUnwrapper(SAMPLE_SEQ_BITS)
        self._pending: Decoded | None = None
        self.unpaired = 0

    def add(self, d: Decoded) -> Sample | None:
        if d.name == "IO_PRESSURES":
            if self._pending is not None:
                self.unpaired += 1
            self._pending = d
            return None
        if d.name != "IO_MOTION":
            raise ProtocolError(f"SampleAssembler: {d.name} is not a sensor frame")
        pending, self._pending = self._pending, None
        if pending is None or pending.counter != d.counter:
            self.unpaired += 1 + (pending is not None)
            return None
        s = self.codec.decode_sample(pending, d, self.rate_Hz)
        seq = self.unwrapper.unwrap(s.seq)
        return Sample(
            seq=seq,
            t_s=seq / self.rate_Hz,
            p1_Pa=s.p1_Pa,
            p2_Pa=s.p2_Pa,
            velocity_m_s=s.velocity_m_s,
            position_m=s.position_m,
            supply_pressure_Pa=s.supply_pressure_Pa,
            valve_command=s.valve_command,
            solenoid_energised=s.solenoid_energised,
            bypass_open=s.bypass_open,
            status=s.status,
        )
