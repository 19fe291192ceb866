"""The shared-memory row rings in one process: wrap-around, exact loss counts, blocking readers,
the setpoint ring's empty and full ends, numba kernels against the Python calls, header checks."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from rig.supervisor.heartbeats import Heartbeats
from rig.supervisor.record_ring import RecordRing, read_records
from rig.supervisor.ring_kernels import (
    S_PID,
    S_STAMP_NS,
    SLOT0,
    SLOT_WORDS,
    W_BEGUN,
    W_PID,
    W_WRITTEN,
    ring_pop,
    ring_push,
    ring_room,
)
from rig.supervisor.rings import RowRing
from rig.supervisor.shared import (
    H_VERSION,
    SHM_DIR,
    RecordTooLargeError,
    RingSlotError,
    SegmentLayoutError,
    SegmentNotFoundError,
    creator_pid,
    remove_stale_segments,
)


def rows(first: int, n: int, width: int = 3) -> np.ndarray:
    """Rows whose every value names the row: row i is (i, 2 i, -i, ...)."""
    ids = np.arange(first, first + n, dtype=np.float64)[:, None]
    return ids * np.array([1.0, 2.0, -1.0, 3.0, 5.0, 7.0][:width] + [1.0] * max(0, width - 6))


@pytest.fixture
def ring():
    r = RowRing.create(width=3, capacity=8, slots=4)
    yield r
    r.close()
    r.unlink()


def dead_pid() -> int:
    """The pid of a real process that has exited and been reaped."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_name_carries_prefix_pid_and_a_random_part(ring):
    assert ring.name.startswith(f"rig-{os.getpid()}-")
    assert creator_pid(ring.name) == os.getpid()
    assert (SHM_DIR / ring.name).exists()
    other = RowRing.create(3, 8)
    try:
        assert other.name != ring.name
    finally:
        other.close()
        other.unlink()


def test_rows_wrap_around_in_order(ring):
    w, rd = ring.writer(), ring.reader("a")
    w.write_rows(rows(0, 6))
    got, lost = rd.read()
    assert lost == 0 and np.array_equal(got, rows(0, 6))
    w.write_rows(rows(6, 7))  # places 6, 7, 0, 1, ... of an 8-row ring
    got, lost = rd.read()
    assert lost == 0 and np.array_equal(got, rows(6, 7))
    assert ring.written == 13 and rd.read_count == 13 and rd.available == 0
    empty, lost = rd.read()
    assert empty.shape == (0, 3) and lost == 0


def test_overrun_jumps_to_the_oldest_row_and_counts_exactly(ring):
    w, slot_reader, local = ring.writer(), ring.reader("slow"), ring.local_reader("local")
    w.write_rows(rows(0, 30))
    for rd in (slot_reader, local):
        got, lost = rd.read(max_rows=5)
        assert lost == 22 and np.array_equal(got, rows(22, 5))
        got, lost = rd.read()
        assert lost == 0 and np.array_equal(got, rows(27, 3))
        assert rd.lost == 22
    info = {s.name: s for s in ring.slot_info()}
    assert info["slow"].lost == 22 and info["slow"].read_count == 30


def test_a_block_longer_than_the_ring_keeps_its_last_rows(ring):
    rd = ring.reader("a")
    ring.writer().write_rows(rows(0, 20))
    got, lost = rd.read()
    assert lost == 12 and np.array_equal(got, rows(12, 8))


def test_readers_start_at_next_or_oldest(ring):
    w = ring.writer()
    w.write_rows(rows(0, 11))
    assert ring.reader("next").read()[0].shape[0] == 0
    got, lost = ring.reader("old", start="oldest").read()
    assert lost == 0 and np.array_equal(got, rows(3, 8))


def test_blocking_reader_limits_room_and_ordinary_readers_do_not(ring):
    w = ring.writer()
    ring.reader("tui")  # never reads: ignored by room
    rec = ring.reader("recorder", blocking=True)
    assert ring.room() == 8
    w.write_rows(rows(0, 5))
    assert ring.room() == 3 and ring.room_for(3) and not ring.room_for(4)
    rec.read(max_rows=2)
    assert ring.room() == 5
    now = time.monotonic_ns()
    assert ring_room(ring.header, now, 0) == 5  # the compiled check agrees
    w.write_rows(rows(5, 6))  # one more than the room: waiting is the writer's choice, not the ring's
    assert ring.room() == 0
    got, lost = rec.read()
    assert lost == 1 and np.array_equal(got, rows(3, 8))


def test_stale_or_dead_blocking_reader_gives_its_room_back(ring):
    w = ring.writer()
    rec = ring.reader("recorder", blocking=True)
    w.write_rows(rows(0, 8))
    b = SLOT0 + rec.slot * SLOT_WORDS
    now = time.monotonic_ns()
    ring.header[b + S_STAMP_NS] = now - 10_000_000_000  # last read 10 s ago
    assert ring.room(stale_s=20.0) == 0 and ring.room(stale_s=5.0) == 8
    assert ring_room(ring.header, now, 20_000_000_000) == 0 and ring_room(ring.header, now, 5_000_000_000) == 8
    assert ring.room() == 0  # no grace given: age does not matter, the pid lives
    ring.header[b + S_PID] = dead_pid()
    assert ring.room() == 8
    assert not ring.reader_alive("recorder")
    again = ring.reader("recorder", blocking=True)  # a dead holder's slot is reclaimed by name
    assert again.slot == rec.slot and ring.reader_alive("recorder")


def test_slots_are_named_and_bounded(ring):
    ring.reader("a")
    with pytest.raises(ValueError, match="31 bytes"):
        ring.reader("x" * 40)
    for name in "bcd":
        ring.reader(name)
    with pytest.raises(RingSlotError, match="all 4 reader slots"):
        ring.reader("e")
    r = next(s for s in ring.slot_info() if s.name == "b")
    ring.header[SLOT0 + r.index * SLOT_WORDS + S_PID] = dead_pid()
    assert ring.reader("e").slot == r.index  # a dead reader's slot is free for anyone


def test_a_live_process_keeps_its_reader_name(ring):
    rd = ring.reader("recorder")
    ring.header[SLOT0 + rd.slot * SLOT_WORDS + S_PID] = os.getppid()  # held by another live process
    with pytest.raises(RingSlotError, match="held by live process"):
        ring.reader("recorder")


def test_closed_reader_frees_its_slot_and_writer_close_is_seen(ring):
    rd = ring.reader("a", blocking=True)
    w = ring.writer()
    w.write_rows(rows(0, 8))
    assert ring.room() == 0
    rd.close()
    assert ring.room() == 8 and not ring.reader_alive("a")
    assert not ring.writer_closed
    w.close()
    assert ring.writer_closed
    assert not ring.local_reader("late").wait_readable(timeout_s=60.0)  # returns at once: writer closed


def test_one_writer_at_a_time_and_a_dead_writer_is_replaced(ring):
    ring.header[W_PID] = os.getppid()  # another live process writes
    with pytest.raises(RingSlotError, match="already has a writer"):
        ring.writer()
    ring.header[W_PID] = dead_pid()
    w = ring.writer()
    assert int(ring.header[W_PID]) == os.getpid()
    w.close()
    assert int(ring.header[W_PID]) == 0 and ring.writer_closed


def test_write_rejects_wrong_width(ring):
    with pytest.raises(ValueError, match=r"expected \(n, 3\)"):
        ring.writer().write_rows(np.zeros((2, 4)))


# -- the setpoint ring: front end writes ahead, the cycle pops one a cycle ---------------------------------
def test_setpoint_ring_empty_and_full():
    sp = RowRing.create(width=2, capacity=4, slots=1)
    try:
        cycle = sp.reader("cycle", blocking=True)
        out = np.full(2, -7.0)
        assert ring_pop(sp.header, sp.data, cycle.slot, out, time.monotonic_ns()) == 0
        assert np.array_equal(out, [-7.0, -7.0])  # empty: the caller's last setpoint untouched
        front = sp.writer()
        assert front.write_with_room(rows(0, 6, 2), timeout_s=0.0) == 4  # full: only what fits
        assert sp.room() == 0
        got = []
        while ring_pop(sp.header, sp.data, cycle.slot, out, time.monotonic_ns()):
            got.append(out.copy())
        assert np.array_equal(np.array(got), rows(0, 4, 2)) and cycle.lost == 0
        assert front.write_with_room(rows(4, 2, 2), timeout_s=0.0) == 2
        assert ring_pop(sp.header, sp.data, cycle.slot, out, time.monotonic_ns()) == 1
        assert np.array_equal(out, rows(4, 1, 2)[0])
    finally:
        sp.close()
        sp.unlink()


def test_a_reader_drops_leftovers_without_counting_them_lost(ring):
    w, rd, local = ring.writer(), ring.reader("cycle"), ring.local_reader("x")
    w.write_rows(rows(0, 5))
    assert rd.drop() == 5 and local.drop() == 5 and rd.lost == 0 and rd.available == 0
    w.write_rows(rows(5, 2))
    assert np.array_equal(rd.read()[0], rows(5, 2)) and np.array_equal(local.read()[0], rows(5, 2))


# -- numba kernels: callable from compiled code, same state as the Python calls --------------------------
@njit
def compiled_cycle_writes(hdr, data, block):
    for i in range(block.shape[0]):
        ring_push(hdr, data, block[i])


@njit
def compiled_cycle_pops(hdr, data, slot, out, now_ns):
    n = 0
    while ring_pop(hdr, data, slot, out[n], now_ns) == 1:
        n += 1
    return n


@given(st.lists(st.integers(0, 12), min_size=1, max_size=12), st.integers(1, 6))
@settings(max_examples=40)
def test_compiled_push_and_pop_match_python_write_and_read(blocks, every):
    a, b = RowRing.create(3, 7, slots=1), RowRing.create(3, 7, slots=1)
    try:
        ra, rb = a.reader("r", blocking=False), b.reader("r")
        wb = b.writer()
        first, got_a, got_b = 0, [], []
        for k, n in enumerate(blocks):
            block = rows(first, n)
            first += n
            compiled_cycle_writes(a.header, a.data, block)
            wb.write_rows(block)
            assert np.array_equal(a.header[W_BEGUN : W_WRITTEN + 1], b.header[W_BEGUN : W_WRITTEN + 1])
            assert np.array_equal(a.data, b.data)
            if k % every == 0:
                out = np.empty((a.capacity + 1, 3))
                n_popped = compiled_cycle_pops(a.header, a.data, ra.slot, out, 1)
                got_a.append(out[:n_popped])
                got_b.append(rb.read()[0])
                assert ra.read_count == rb.read_count and ra.lost == rb.lost
        assert np.array_equal(np.concatenate(got_a), np.concatenate(got_b))
    finally:
        for r in (a, b):
            r.close()
            r.unlink()


# -- any interleaving: every reader gets exactly the rows written, in order, minus what it reports lost ---
op = st.one_of(
    st.tuples(st.just("write"), st.integers(0, 20)),
    st.tuples(st.just("push"), st.integers(1, 3)),
    st.tuples(st.sampled_from(["read0", "read1", "read2"]), st.one_of(st.none(), st.integers(0, 12))),
)


@given(st.integers(1, 9), st.lists(op, max_size=40))
@settings(max_examples=150)
def test_any_interleaving_gives_each_reader_the_rows_minus_exactly_its_losses(capacity, ops):
    ring = RowRing.create(width=3, capacity=capacity, slots=2)
    try:
        w = ring.writer()
        readers = [ring.reader("a"), ring.reader("b", blocking=True), ring.local_reader("c")]
        pos = [0, 0, 0]  # the model: each reader's next row
        received: list[list[np.ndarray]] = [[], [], []]
        lost_total = [0, 0, 0]
        written = 0

        def read(i: int, max_rows: int | None) -> None:
            got, lost = readers[i].read(max_rows)
            expect_lost = max(0, written - capacity - pos[i])
            start = pos[i] + expect_lost
            n = written - start if max_rows is None else min(written - start, max_rows)
            assert lost == expect_lost
            assert np.array_equal(got, rows(start, n))
            pos[i] = start + n
            received[i].append(got)
            lost_total[i] += lost

        for kind, arg in ops:
            if kind == "write":
                w.write_rows(rows(written, arg))
                written += arg
            elif kind == "push":
                for _ in range(arg):
                    ring_push(ring.header, ring.data, rows(written, 1)[0])
                    written += 1
            else:
                read(int(kind[-1]), arg)
        for i in range(3):
            read(i, None)
            ids = np.concatenate(received[i])[:, 0] if received[i] else np.zeros(0)
            assert np.all(np.diff(ids) > 0)
            assert ids.size + lost_total[i] == written == pos[i]
            assert readers[i].lost == lost_total[i]
    finally:
        ring.close()
        ring.unlink()


# -- record rings ----------------------------------------------------------------------------------------
def test_record_ring_round_trip_and_bounds():
    rr = RecordRing.create(capacity=3, record_bytes=10)
    try:
        w, rd = rr.record_writer(), rr.local_reader("r")
        w.put(b"")
        w.put(b"0123456789")
        with pytest.raises(RecordTooLargeError, match="11 B exceeds the 10 B"):
            w.put(b"0123456789!")
        assert read_records(rd) == ([b"", b"0123456789"], 0)
        for i in range(5):
            w.put(bytes([65 + i]))
        assert read_records(rd) == ([b"C", b"D", b"E"], 2)
    finally:
        rr.close()
        rr.unlink()


# -- header checks on attach -----------------------------------------------------------------------------
def test_attach_checks_the_header(ring):
    same = RowRing.attach(ring.name, width=3, capacity=8)
    assert same.slots == 4 and not same.segment.owner
    same.close()
    with pytest.raises(SegmentLayoutError, match=f"{ring.name}.*width is 3, expected 4"):
        RowRing.attach(ring.name, width=4)
    with pytest.raises(SegmentLayoutError, match="is a row ring, expected a record ring"):
        RecordRing.attach(ring.name)
    with pytest.raises(SegmentNotFoundError, match="rig-0-00000000"):
        RowRing.attach("rig-0-00000000")
    ring.header[H_VERSION] = 99
    with pytest.raises(SegmentLayoutError, match="layout version 99"):
        RowRing.attach(ring.name)
    ring.header[H_VERSION] = 1


def test_attach_of_a_wrong_segment_names_it():
    hb = Heartbeats.create()
    foreign = shared_memory.SharedMemory(create=True, size=4096)
    try:
        with pytest.raises(SegmentLayoutError, match=f"{hb.name}.*heartbeat block, expected a row ring"):
            RowRing.attach(hb.name)
        with pytest.raises(SegmentLayoutError, match=f"{foreign.name}.*not initialised"):
            RowRing.attach(foreign.name)
        foreign.buf[:8] = b"NOTARIG!"
        with pytest.raises(SegmentLayoutError, match=f"{foreign.name}.*magic .* is not a rig segment"):
            RowRing.attach(foreign.name)
    finally:
        foreign.close()
        foreign.unlink()
        hb.close()
        hb.unlink()


def test_attach_refuses_a_header_larger_than_the_segment():
    small = RowRing.create(width=2, capacity=4, slots=1)
    try:
        small.header[3] = small.segment.size + 4096
        with pytest.raises(SegmentLayoutError, match="mapped size"):
            RowRing.attach(small.name)
    finally:
        small.close()
        small.unlink()


def mapped(name: str) -> bool:
    return f"/dev/shm/{name}" in Path("/proc/self/maps").read_text()


def test_close_unmaps_but_never_under_a_live_view():
    r = RowRing.create(width=2, capacity=4)
    data = r.data  # a view the caller still holds
    r.writer().write_rows(np.ones((2, 2)))
    assert r.close() is False and mapped(r.name)
    assert data[0, 0] == 1.0  # still mapped: nothing is freed under a live view
    del data
    assert not mapped(r.name)  # the last view took the mapping with it
    r.unlink()
    assert not (SHM_DIR / r.name).exists()
    q = RowRing.create(width=2, capacity=4)
    assert q.close() is True and not mapped(q.name)
    q.unlink()


def test_stale_segments_of_dead_creators_are_removed(ring):
    code = "from rig.supervisor.rings import RowRing; r = RowRing.create(2, 4); print(r.name)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    left = out.stdout.strip()
    assert out.stderr == "" and (SHM_DIR / left).exists()  # the dead creator left it: no tracker took it
    removed = remove_stale_segments()
    assert left in removed and not (SHM_DIR / left).exists()
    assert ring.name not in removed and (SHM_DIR / ring.name).exists()
