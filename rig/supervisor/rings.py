"""Lock-free rings of fixed-width rows in shared memory: one writer, named reader slots, numba kernels.

The writer never waits for a reader. Every count is of rows ever written (int64, never wraps in
practice); row ``i`` lives at ``data[i % capacity]``. A reader that falls more than ``capacity``
behind jumps to the oldest row still held and adds what it skipped to its lost count. A reader
flagged *blocking* (the recorder in lockstep, the compiled cycle on the setpoint ring) is one the
writer may choose to wait for: :meth:`RowRing.room` / :func:`ring_room` say how many rows can be
written without overwriting what it has not read. Whether to wait is the writer's decision.

Seqlock-style publication: the writer stores ``begun`` (rows it has started), then the rows, then
``written`` (rows complete). A reader loads ``written``, copies, then loads ``begun``; a copied row
``i`` is valid only if ``i >= begun - capacity`` (no later write has started on its place), else it
is dropped and counted lost. Memory ordering: on x86-64 (TSO) stores are seen in program order and
loads are not reordered with loads, so the order above suffices once the compiler keeps it; the
kernels put an LLVM ``acq_rel`` fence between the steps, which is a compiler barrier on x86-64 and
the ``dmb`` barriers a weakly ordered CPU (aarch64) needs. Counters are aligned 8-byte words, which
both architectures load and store whole. Python-level calls go through the same kernels
(rig.supervisor.ring_kernels).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np

from rig.supervisor.ring_kernels import (
    DTYPE_CODES,
    R_CAPACITY,
    R_DTYPE,
    R_RECORD_BYTES,
    R_SLOTS,
    R_WIDTH,
    S_BLOCKING,
    S_CLAIMS,
    S_IN_USE,
    S_LOST,
    S_PID,
    S_READ,
    S_STAMP_NS,
    SLOT0,
    SLOT_WORDS,
    W_CLOSED,
    W_PID,
    W_WRITTEN,
    ring_copy,
    ring_drop,
    ring_read,
    ring_write,
)
from rig.supervisor.shared import (
    KIND_ROW_RING,
    NAME_BYTES,
    RingSlotError,
    Segment,
    SegmentLayoutError,
    align,
    decode_name,
    encode_name,
    pid_alive,
)

DEFAULT_POLL_S = 0.0005  # sleep between polls of wait_readable / write_with_room
Start = Literal["next", "oldest"]


@dataclass(frozen=True, slots=True)
class ReaderSlot:
    """A reader slot as the header shows it (for monitoring and the loop's log of who fell behind)."""

    index: int
    name: str
    pid: int
    in_use: bool
    blocking: bool
    read_count: int
    lost: int
    age_s: float  # since its last read or poll (CLOCK_MONOTONIC)


def _header_words(slots: int) -> int:
    return SLOT0 + slots * SLOT_WORDS


class RowRing:
    """A ring of ``capacity`` rows of ``width`` values in one shared segment.

    ``header`` (int64) and ``data`` (``capacity x width``) are the numpy views the kernels take.
    """

    KIND = KIND_ROW_RING
    DTYPE: np.dtype = np.dtype(np.float64)

    def __init__(self, seg: Segment) -> None:
        self.segment = seg
        w = seg.words
        nbytes, data_offset, hw = int(w[3]), int(w[6]), int(w[7])
        line1 = seg.array(np.int64, (16,), 0)
        width, capacity, slots, dtype_code = (int(line1[i]) for i in (R_WIDTH, R_CAPACITY, R_SLOTS, R_DTYPE))
        del line1
        seg.expect("dtype code", dtype_code, DTYPE_CODES[self.DTYPE])
        seg.expect("header words", hw, _header_words(slots))
        if min(width, capacity) < 1 or data_offset < hw * 8 + slots * NAME_BYTES:
            raise SegmentLayoutError(
                f"shared-memory segment {seg.name!r}: width {width}, capacity {capacity}, "
                f"data at {data_offset} B do not make a ring"
            )
        seg.expect("segment bytes", nbytes, max(nbytes, data_offset + capacity * width * self.DTYPE.itemsize))
        self.width, self.capacity, self.slots = width, capacity, slots
        self.header: np.ndarray = seg.array(np.int64, (hw,), 0)
        self.names: np.ndarray = seg.array(np.uint8, (slots, NAME_BYTES), hw * 8)
        self.data: np.ndarray = seg.array(self.DTYPE, (capacity, width), data_offset)
        self._ctr = seg.counters()

    # -- creation --------------------------------------------------------------------------------
    @classmethod
    def create(cls, width: int, capacity: int, slots: int = 8, name: str | None = None) -> RowRing:
        """A new ring owned by this process (it unlinks it); ``slots`` reader slots, fixed for good."""
        return cls(cls._create_segment(width, capacity, slots, name))

    @classmethod
    def _create_segment(cls, width: int, capacity: int, slots: int, name: str | None, record_bytes: int = 0) -> Segment:
        for field, value, low in (("width", width, 1), ("capacity", capacity, 1), ("slots", slots, 0)):
            if int(value) != value or value < low:
                raise ValueError(f"{cls.__name__}: {field} = {value!r}: an integer >= {low}")
        hw = _header_words(slots)
        data_offset = align(hw * 8 + slots * NAME_BYTES)
        nbytes = data_offset + capacity * width * cls.DTYPE.itemsize
        seg = Segment.create(cls.KIND, nbytes, hw, data_offset, name)
        h = seg.array(np.int64, (hw,), 0)
        h[R_WIDTH], h[R_CAPACITY], h[R_SLOTS] = width, capacity, slots
        h[R_DTYPE], h[R_RECORD_BYTES] = DTYPE_CODES[cls.DTYPE], record_bytes
        del h
        seg.publish()
        return seg

    @classmethod
    def attach(cls, name: str, width: int | None = None, capacity: int | None = None) -> RowRing:
        """Map an existing ring by name; ``width``/``capacity``, when given, must match."""
        seg = Segment.attach(name, cls.KIND)
        try:
            ring = cls(seg)
            seg.expect("width", ring.width, width)
            seg.expect("capacity", ring.capacity, capacity)
        except Exception:
            seg.close()
            raise
        return ring

    # -- state -----------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.segment.name

    @property
    def written(self) -> int:
        """Rows ever written (a Python int read straight from the header)."""
        return self._ctr[W_WRITTEN]

    @property
    def writer_closed(self) -> bool:
        """The writer said it will write no more (end of run)."""
        return self._ctr[W_CLOSED] != 0

    def slot_info(self) -> list[ReaderSlot]:
        now = time.monotonic_ns()
        h = self.header
        out = []
        for k in range(self.slots):
            b = SLOT0 + k * SLOT_WORDS
            stamp = int(h[b + S_STAMP_NS])
            out.append(
                ReaderSlot(
                    k,
                    decode_name(self.names[k]),
                    int(h[b + S_PID]),
                    bool(h[b + S_IN_USE]),
                    bool(h[b + S_BLOCKING]),
                    int(h[b + S_READ]),
                    int(h[b + S_LOST]),
                    (now - stamp) / 1e9 if stamp else float("inf"),
                )
            )
        return out

    def reader_alive(self, name: str, stale_s: float | None = None) -> bool:
        """Whether a reader of that name holds a slot, its process lives, and (given ``stale_s``)
        it read or polled within ``stale_s`` seconds."""
        for s in self.slot_info():
            if s.in_use and s.name == name:
                return pid_alive(s.pid) and (stale_s is None or s.age_s <= stale_s)
        return False

    def room(self, stale_s: float | None = None) -> int:
        """Rows that can be written without overwriting unread rows of a live blocking reader: one
        whose process exists and, given ``stale_s``, read or polled within ``stale_s`` seconds."""
        h = self.header
        cap, w = self.capacity, int(h[W_WRITTEN])
        now = time.monotonic_ns()
        room = cap
        for k in range(self.slots):
            b = SLOT0 + k * SLOT_WORDS
            if h[b + S_IN_USE] != 1 or h[b + S_BLOCKING] != 1:
                continue
            if stale_s is not None and now - int(h[b + S_STAMP_NS]) > stale_s * 1e9:
                continue
            if not pid_alive(int(h[b + S_PID])):
                continue
            room = min(room, int(h[b + S_READ]) + cap - w)
        return max(room, 0)

    def room_for(self, rows: int, stale_s: float | None = None) -> bool:
        """Whether ``rows`` more rows fit without overwriting a live blocking reader's unread rows."""
        return self.room(stale_s) >= rows

    # -- roles -----------------------------------------------------------------------------------
    def writer(self) -> RingWriter:
        """Take the writer role (one writer per ring; a dead writer's role is taken over)."""
        return RingWriter(self)

    def reader(self, name: str, blocking: bool = False, start: Start = "next") -> RingReader:
        """Claim the reader slot ``name`` (reusing its slot if its holder died), or a free one.

        ``start``: ``"next"`` reads rows written from now on, ``"oldest"`` also the rows still held.
        """
        raw = encode_name(name, f"ring {self.name!r} reader")
        with self.segment.locked():
            slot = self._pick_slot(name)
            h = self.header
            b = SLOT0 + slot * SLOT_WORDS
            w = int(h[W_WRITTEN])
            h[b + S_IN_USE] = 0
            self.names[slot, :] = 0
            self.names[slot, : len(raw)] = np.frombuffer(raw, np.uint8)
            h[b + S_READ] = w if start == "next" else max(0, w - self.capacity)
            h[b + S_LOST] = 0
            h[b + S_STAMP_NS] = time.monotonic_ns()
            h[b + S_PID] = os.getpid()
            h[b + S_BLOCKING] = int(blocking)
            h[b + S_CLAIMS] += 1
            h[b + S_IN_USE] = 1
        return RingReader(self, name, slot)

    def _pick_slot(self, name: str) -> int:
        infos = self.slot_info()
        for s in infos:
            if s.in_use and s.name == name:
                if s.pid != os.getpid() and pid_alive(s.pid):
                    raise RingSlotError(f"ring {self.name!r}: reader {name!r} is held by live process {s.pid}")
                return s.index
        for s in infos:
            if not s.in_use:
                return s.index
        for s in infos:
            if not pid_alive(s.pid):
                return s.index
        held = ", ".join(f"{s.name!r} (pid {s.pid})" for s in infos)
        raise RingSlotError(f"ring {self.name!r}: all {self.slots} reader slots are held: {held}")

    def local_reader(self, name: str, start: Start = "next") -> RingReader:
        """A reader whose place is kept in this process only: any number of them, none ever waited for."""
        encode_name(name, f"ring {self.name!r} reader")
        w = self.written
        return RingReader(self, name, None, w if start == "next" else max(0, w - self.capacity))

    # -- end of life -----------------------------------------------------------------------------
    def close(self) -> bool:
        """Unmap (False if the caller still holds views of ``header``/``data``; see Segment.close)."""
        self._ctr.release()
        del self.header, self.names, self.data
        return self.segment.close()

    def unlink(self) -> None:
        self.segment.unlink()

    def __enter__(self) -> RowRing:
        return self

    def __exit__(self, *exc: object) -> None:
        owner = self.segment.owner
        self.close()
        if owner:
            self.unlink()


class RingWriter:
    """The one writer of a ring. ``push``/``write_rows`` never wait; ``write_with_room`` may."""

    def __init__(self, ring: RowRing) -> None:
        h = ring.header
        pid = int(h[W_PID])
        if pid not in (0, os.getpid()) and pid_alive(pid):
            raise RingSlotError(f"ring {ring.name!r} already has a writer, live process {pid}")
        h[W_PID] = os.getpid()
        h[W_CLOSED] = 0
        self.ring = ring

    def push(self, row: np.ndarray) -> int:
        """Append one row; returns the write count."""
        return self.write_rows(np.asarray(row).reshape(1, -1))

    def write_rows(self, block: np.ndarray) -> int:
        """Append rows (``n x width``) whether or not anyone reads them; returns the write count."""
        r = self.ring
        block = np.ascontiguousarray(block, dtype=r.DTYPE)
        if block.ndim != 2 or block.shape[1] != r.width:
            raise ValueError(f"ring {r.name!r}: rows of shape {block.shape}, expected (n, {r.width})")
        if block.shape[0] == 0:
            return r.written
        return int(ring_write(r.header, r.data, block))

    def write_with_room(
        self, block: np.ndarray, timeout_s: float, stale_s: float | None = None, poll_s: float = DEFAULT_POLL_S
    ) -> int:
        """Append as many rows of ``block`` as live blocking readers make room for, waiting up to
        ``timeout_s`` (sleep-polling); returns how many rows were written."""
        r = self.ring
        block = np.ascontiguousarray(block, dtype=r.DTYPE)
        done = 0
        deadline = time.monotonic() + timeout_s
        while done < block.shape[0]:
            room = r.room(stale_s)
            if room > 0:
                n = min(room, block.shape[0] - done)
                self.write_rows(block[done : done + n])
                done += n
                continue
            if time.monotonic() >= deadline:
                break
            time.sleep(poll_s)
        return done

    def close(self) -> None:
        """Say no more rows will come (readers see ``writer_closed``) and give up the writer role."""
        h = self.ring.header
        h[W_CLOSED] = 1
        h[W_PID] = 0


class RingReader:
    """One reader's place in a ring: in a shared slot (the writer can see it) or local."""

    def __init__(self, ring: RowRing, name: str, slot: int | None, start_count: int = 0) -> None:
        self.ring = ring
        self.name = name
        self.slot = slot  # index for ring_read / ring_pop, or None for a local reader
        self._r = start_count
        self._lost = 0
        self._closed = False

    @property
    def read_count(self) -> int:
        if self.slot is None:
            return self._r
        return self.ring._ctr[SLOT0 + self.slot * SLOT_WORDS + S_READ]

    @property
    def lost(self) -> int:
        """Rows this reader never got (overwritten before it read them), since it attached."""
        if self.slot is None:
            return self._lost
        return self.ring._ctr[SLOT0 + self.slot * SLOT_WORDS + S_LOST]

    @property
    def available(self) -> int:
        """Rows written and not yet read (may exceed capacity: the excess is already lost)."""
        return self.ring.written - self.read_count

    def read(self, max_rows: int | None = None) -> tuple[np.ndarray, int]:
        """Copy out up to ``max_rows`` rows in order; returns (rows, rows lost just before them)."""
        r = self.ring
        n = min(self.available, r.capacity)
        if max_rows is not None:
            n = min(n, max_rows)
        out = np.empty((max(n, 0), r.width), r.DTYPE)
        if self.slot is None:
            self._r, lost, start, got = (int(v) for v in ring_copy(r.header, r.data, self._r, out))
            self._lost += lost
        else:
            start, got, lost = (int(v) for v in ring_read(r.header, r.data, self.slot, out, time.monotonic_ns()))
        return out[start:got], lost

    def drop(self) -> int:
        """Skip every unread row (deliberately, so not counted lost): a new run's start, say."""
        if self.slot is None:
            n, self._r = self.ring.written - self._r, self.ring.written
            return n
        return int(ring_drop(self.ring.header, self.slot))

    def stamp(self) -> None:
        """Tell the writer this reader is alive without reading (e.g. while idle)."""
        if self.slot is not None:
            self.ring.header[SLOT0 + self.slot * SLOT_WORDS + S_STAMP_NS] = time.monotonic_ns()

    def wait_readable(self, timeout_s: float, poll_s: float = DEFAULT_POLL_S) -> bool:
        """Sleep-poll until a row is unread or the writer closed, up to ``timeout_s``; stamps the slot."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.stamp()
            if self.available > 0:
                return True
            if self.ring.writer_closed or time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def close(self) -> None:
        """Give the slot back (a killed reader's slot is reclaimed by the next claim instead)."""
        if self._closed or self.slot is None:
            self._closed = True
            return
        self._closed = True
        with self.ring.segment.locked():
            h = self.ring.header
            b = SLOT0 + self.slot * SLOT_WORDS
            if int(h[b + S_PID]) == os.getpid():
                h[b + S_IN_USE] = 0
                h[b + S_PID] = 0


class SetpointWriter:
    """The front end's side of a setpoint ring, in the interface rig.supervisor.setpoint_stream fills
    (``room``, ``queued``, ``write``). Rows are never written over unread ones: the cycle's reader
    slot (slot 0; before it is claimed, a reader at row 0) bounds the room. Never waits; the cycle's
    side drops leftovers with ``RingReader.drop`` (or the compiled ``ring_drop``)."""

    def __init__(self, ring: RowRing) -> None:
        if ring.slots < 1:
            raise RingSlotError(f"ring {ring.name!r}: a setpoint ring needs a reader slot for the cycle")
        self.ring = ring
        self._w = ring.writer()
        self._read_word = SLOT0 + S_READ

    @property
    def capacity(self) -> int:
        return self.ring.capacity

    @property
    def queued(self) -> int:
        """Rows written that the cycle has not taken yet."""
        ctr = self.ring._ctr
        return ctr[W_WRITTEN] - ctr[self._read_word]

    @property
    def room(self) -> int:
        return max(0, self.ring.capacity - self.queued)

    def write(self, rows: np.ndarray) -> int:
        """Append as many of ``rows`` as fit; returns how many were written."""
        n = min(int(rows.shape[0]), self.room)
        if n <= 0:
            return 0
        self._w.write_rows(rows[:n])
        return n

    def close(self) -> None:
        self._w.close()
