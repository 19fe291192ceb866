"""Rings of variable-length byte records (events, commands) on the row ring's rules.

Each record sits in a fixed row of ``8 + record_bytes`` bytes: a little-endian int64 payload
length, then the payload. Fixed rows keep the row ring's rules exact: a reader that falls behind
jumps to the oldest record held and counts what it lost in records. A record longer than
``record_bytes`` is refused with :class:`RecordTooLargeError`.
"""

from __future__ import annotations

import numpy as np

from rig.supervisor.ring_kernels import R_RECORD_BYTES, ring_write
from rig.supervisor.rings import RingReader, RingWriter, RowRing
from rig.supervisor.shared import KIND_RECORD_RING, RecordTooLargeError, Segment

LENGTH_BYTES = 8


class RecordRing(RowRing):
    """A ring of variable-length byte records, each in a fixed slot of ``record_bytes`` at most.

    Fixed slots keep the row ring's rules (jump to the oldest, count losses in records) exact. A
    record longer than ``record_bytes`` is refused with :class:`RecordTooLargeError`.
    """

    KIND = KIND_RECORD_RING
    DTYPE = np.dtype(np.uint8)

    def __init__(self, seg: Segment) -> None:
        super().__init__(seg)
        self.record_bytes = int(self.header[R_RECORD_BYTES])
        seg.expect("row bytes", self.width, LENGTH_BYTES + self.record_bytes)

    @classmethod
    def create(cls, capacity: int, record_bytes: int = 4096, slots: int = 0, name: str | None = None) -> RecordRing:  # type: ignore[override]
        if int(record_bytes) != record_bytes or record_bytes < 1:
            raise ValueError(f"{cls.__name__}: record_bytes = {record_bytes!r}: an integer >= 1")
        return cls(cls._create_segment(LENGTH_BYTES + record_bytes, capacity, slots, name, record_bytes))

    def record_writer(self) -> RecordWriter:
        return RecordWriter(self)


class RecordWriter:
    """The one writer of a record ring."""

    def __init__(self, ring: RecordRing) -> None:
        self.ring = ring
        self._w = RingWriter(ring)
        self._row = np.zeros((1, ring.width), np.uint8)

    def room(self, stale_s: float | None = None) -> int:
        return self.ring.room(stale_s)

    def put(self, payload: bytes) -> int:
        """Append one record; returns the write count. Never waits."""
        n = len(payload)
        if n > self.ring.record_bytes:
            raise RecordTooLargeError(
                f"ring {self.ring.name!r}: record of {n} B exceeds the {self.ring.record_bytes} B record size"
            )
        row = self._row
        row[0, :LENGTH_BYTES] = np.frombuffer(n.to_bytes(LENGTH_BYTES, "little"), np.uint8)
        row[0, LENGTH_BYTES : LENGTH_BYTES + n] = np.frombuffer(payload, np.uint8)
        return int(ring_write(self.ring.header, self.ring.data, row))

    def close(self) -> None:
        self._w.close()


def decode_records(rows: np.ndarray, record_bytes: int) -> tuple[list[bytes], int]:
    """Payloads of record rows; a row whose length word is out of range is skipped and counted."""
    out, bad = [], 0
    for row in rows:
        n = int.from_bytes(row[:LENGTH_BYTES].tobytes(), "little")
        if 0 <= n <= record_bytes:
            out.append(row[LENGTH_BYTES : LENGTH_BYTES + n].tobytes())
        else:
            bad += 1
    return out, bad


def read_records(reader: RingReader, max_records: int | None = None) -> tuple[list[bytes], int]:
    """Read a record ring: (payloads in order, records lost just before them)."""
    rows, lost = reader.read(max_records)
    ring = reader.ring
    assert isinstance(ring, RecordRing)
    payloads, bad = decode_records(rows, ring.record_bytes)
    return payloads, lost + bad
