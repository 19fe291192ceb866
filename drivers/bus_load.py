"""CAN bus load of the rig protocol, computed from the DBC (its messages' lengths and cycle times).

A classic data frame with an 11-bit identifier and ``n`` data bytes is ``34 + 8n`` bits that bit
stuffing applies to, plus 13 that it does not (CRC delimiter, ACK, end of frame, 3-bit
interframe space). In the worst case a stuff bit follows every four bits after the first, so
the frame is ``34 + 8n + 13 + floor((34 + 8n - 1) / 4)`` bits long (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: refuted, revisited and revised",
Real-Time Systems 35, 2007): 135 bits for 8 data bytes. Extended identifiers use 54 for 34.
"""

from __future__ import annotations

from dataclasses import dataclass

from cantools.database.can import Database

from drivers.can_codec import LOCKSTEP_ONLY

CONTROL_PERIOD_CYCLE_MS = 1  # messages with this GenMsgCycleTime are sent once per control period


def frame_bits(data_bytes: int, *, extended: bool = False, worst_case: bool = True) -> int:
    """Bits one data frame occupies on the bus, interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"data_bytes = {data_bytes!r}: classic CAN carries 0..8")
    g = 54 if extended else 34
    stuffed = g + 8 * data_bytes
    bits = stuffed + 13
    if worst_case:
        bits += (stuffed - 1) // 4
    return bits


@dataclass(frozen=True)
class MessageLoad:
    name: str
    rate_Hz: float
    bits_worst: int
    bits_nominal: int


@dataclass(frozen=True)
class BusLoad:
    """Load of the cyclic messages at one bit rate; fractions of the bus capacity."""

    bitrate_bit_s: float
    control_rate_Hz: float
    lockstep: bool
    messages: tuple[MessageLoad, ...]

    @property
    def bits_per_s_worst(self) -> float:
        return sum(m.rate_Hz * m.bits_worst for m in self.messages)

    @property
    def bits_per_s_nominal(self) -> float:
        return sum(m.rate_Hz * m.bits_nominal for m in self.messages)

    @property
    def load_worst(self) -> float:
        return self.bits_per_s_worst / self.bitrate_bit_s

    @property
    def load_nominal(self) -> float:
        return self.bits_per_s_nominal / self.bitrate_bit_s


def bus_load(db: Database, bitrate_bit_s: float, *, control_rate_Hz: float = 1000.0, lockstep: bool = False) -> BusLoad:
    """Bus load of every cyclic message in ``db``; per-period messages run at ``control_rate_Hz``.

    Event-driven messages (no cycle time, e.g. IO_EMCY) are left out; SYNC counts only in lockstep.
    """
    if bitrate_bit_s <= 0 or control_rate_Hz <= 0:
        raise ValueError("bitrate_bit_s and control_rate_Hz must be positive")
    rows = []
    for m in db.messages:
        cycle_ms = m.cycle_time or 0
        if cycle_ms <= 0 or (m.name in LOCKSTEP_ONLY and not lockstep):
            continue
        rate = control_rate_Hz if cycle_ms == CONTROL_PERIOD_CYCLE_MS else 1000.0 / cycle_ms
        rows.append(
            MessageLoad(
                m.name,
                rate,
                frame_bits(m.length, extended=m.is_extended_frame),
                frame_bits(m.length, extended=m.is_extended_frame, worst_case=False),
            )
        )
    return BusLoad(float(bitrate_bit_s), float(control_rate_Hz), lockstep, tuple(rows))


def bus_load_table(
    db: Database, bitrates_bit_s: tuple[float, ...] = (500e3, 1e6), control_rate_Hz: float = 1000.0
) -> list[tuple[str, float, float, float]]:
    """(mode, bitrate, worst-case load, load without stuffing) for docs/protocol.md."""
    out = []
    for lockstep in (False, True):
        for br in bitrates_bit_s:
            bl = bus_load(db, br, control_rate_Hz=control_rate_Hz, lockstep=lockstep)
            out.append(("lockstep" if lockstep else "real time", br, bl.load_worst, bl.load_nominal))
    return out


if __name__ == "__main__":
    from drivers.can_codec import load_database

    for mode, br, worst, nominal in bus_load_table(load_database()):
        print(f"{mode:10s} {br / 1e3:6.0f} kbit/s  worst {100 * worst:5.1f} %  nominal {100 * nominal:5.1f} %")
