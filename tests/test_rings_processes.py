"""The rings between real processes: rows and losses across a process boundary, torn rows never
returned, a lockstep writer that waits for its blocking reader, a reader killed with SIGKILL, the
resource tracker, and the command channel and heartbeats with the loop in another process.

No assertion depends on timing: each test checks what arrived against what was written. Deadlines
only guard against a hang."""

from __future__ import annotations

import multiprocessing
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rig.errors import TransitionError
from rig.supervisor.channel_set import ChannelSet, ChannelSetSpec
from rig.supervisor.rings import RingReader, RowRing
from rig.supervisor.shared import SHM_DIR

CHILD = Path(__file__).with_name("ring_children.py")
HANG_GUARD_S = 120.0


def child(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, str(CHILD), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def finish(p: subprocess.Popen) -> str:
    out, err = p.communicate(timeout=HANG_GUARD_S)
    assert p.returncode == 0, err
    assert err == "", err  # no resource-tracker warning, no traceback
    return out


def read_until_closed(ring: RowRing, rd: RingReader) -> tuple[list[np.ndarray], list[int]]:
    """Read batches until the writer closed and nothing is left; (batches, lost before each)."""
    batches, losses = [], []
    deadline = time.monotonic() + HANG_GUARD_S
    while True:
        closed = ring.writer_closed
        rows, lost = rd.read(4096)
        if rows.shape[0] or lost:
            batches.append(rows)
            losses.append(lost)
        if closed and rd.available == 0:
            return batches, losses
        if not rows.shape[0]:
            rd.wait_readable(0.5)
        assert time.monotonic() < deadline, "the writer process did not finish"


def check_rows(batches: list[np.ndarray], losses: list[int], n: int) -> int:
    """Every row whole (all columns its number), in order, each gap exactly the loss reported."""
    expected = 0
    for rows, lost in zip(batches, losses, strict=True):
        assert np.all(rows == rows[:, :1]), "a torn row was returned as valid"
        ids = rows[:, 0].astype(np.int64)
        expected += lost
        assert np.array_equal(ids, np.arange(expected, expected + ids.size))
        expected += ids.size
    assert expected == n
    return sum(losses)


@pytest.fixture
def make_ring():
    made = []

    def make(width: int, capacity: int, slots: int = 4) -> RowRing:
        r = RowRing.create(width, capacity, slots)
        made.append(r)
        return r

    yield make
    for r in made:
        r.close()
        r.unlink()


def test_a_child_that_attaches_and_exits_leaves_the_segment_usable(make_ring):
    ring = make_ring(2, 16)
    w = ring.writer()
    w.write_rows(np.arange(10.0).reshape(5, 2))
    assert finish(child("attach_and_read", ring.name)).split() == ["5", "20", "0"]
    assert (SHM_DIR / ring.name).exists()
    w.write_rows(np.full((1, 2), 100.0))
    assert finish(child("attach_and_read", ring.name)).split() == ["6", "120", "0"]


def _spawned_attach(name: str) -> None:
    ring = RowRing.attach(name)
    ring.close()


def test_a_spawned_child_sharing_the_resource_tracker_leaves_the_segment(make_ring):
    ring = make_ring(2, 16)
    p = multiprocessing.get_context("spawn").Process(target=_spawned_attach, args=(ring.name,))
    p.start()
    p.join(HANG_GUARD_S)
    assert p.exitcode == 0
    assert (SHM_DIR / ring.name).exists()
    assert finish(child("attach_and_read", ring.name)).split() == ["0", "0", "0"]


def test_a_large_enough_ring_delivers_every_row_across_processes(make_ring):
    n = 50_000
    ring = make_ring(8, n)
    rd = ring.reader("recorder")
    p = child("write", ring.name, str(n), "7")
    batches, losses = read_until_closed(ring, rd)
    finish(p)
    assert check_rows(batches, losses, n) == 0 and rd.lost == 0


def test_a_small_ring_loses_rows_only_as_counted_and_never_returns_a_torn_row(make_ring):
    n = 100_000
    ring = make_ring(512, 16)  # 4 kB rows, 16 of them: the writer laps the reader mid-copy
    rd = ring.reader("slow")
    p = child("write", ring.name, str(n), "8")
    batches, losses = read_until_closed(ring, rd)
    finish(p)
    lost = check_rows(batches, losses, n)
    assert lost == rd.lost and lost == ring.slot_info()[rd.slot].lost


def test_a_reader_that_reads_after_the_writer_is_done_loses_exactly_the_excess(make_ring):
    ring = make_ring(4, 64)
    rd = ring.reader("late")
    finish(child("write", ring.name, "1000", "10"))
    rows, lost = rd.read()
    assert lost == 1000 - 64 and np.array_equal(rows[:, 0], np.arange(936, 1000))


def test_a_lockstep_writer_waits_for_its_blocking_reader_and_nothing_is_lost(make_ring):
    n = 20_000
    ring = make_ring(6, 32)
    rd = ring.reader("recorder", blocking=True)
    p = child("write", ring.name, str(n), "5", "1")
    batches, losses = read_until_closed(ring, rd)
    finish(p)
    assert check_rows(batches, losses, n) == 0


def test_compiled_pushes_in_another_process_arrive_whole(make_ring):
    n = 30_000
    ring = make_ring(5, n)
    rd = ring.reader("api")
    p = child("push_compiled", ring.name, str(n))
    batches, losses = read_until_closed(ring, rd)
    finish(p)
    assert check_rows(batches, losses, n) == 0


def test_a_reader_killed_with_sigkill_does_not_stop_the_writer(make_ring):
    ring = make_ring(3, 8)
    p = child("hold_reader", ring.name, "victim")
    try:
        assert p.stdout.readline().strip() == "ready"
        w = ring.writer()
        w.write_rows(np.ones((8, 3)))
        assert ring.reader_alive("victim") and ring.room() == 0  # a live blocking reader holds the writer
    finally:
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=HANG_GUARD_S)
    assert p.returncode == -signal.SIGKILL
    assert not ring.reader_alive("victim")
    assert ring.room() == 8  # its unread rows no longer hold anyone
    for _ in range(3):
        w.write_rows(np.zeros((8, 3)))
    assert ring.written == 32
    again = ring.reader("victim", start="oldest")  # its slot is reclaimed
    rows, lost = again.read()
    assert rows.shape == (8, 3) and lost == 0 and ring.reader_alive("victim")


@pytest.fixture
def channels():
    cs = ChannelSet.create(ChannelSetSpec(sample_width=4, setpoint_width=2, sample_capacity_rows=64))
    yield cs
    cs.close()
    cs.unlink()


def test_commands_to_a_loop_in_another_process(channels):
    front = channels.commands.client()
    p = child("loop_server", channels.to_json())
    try:
        arm, run = front.send("arm"), front.send("run", {"procedure": "p.toml"})
        deadline = time.monotonic() + HANG_GUARD_S
        while front.pending and time.monotonic() < deadline:
            front.poll(timeout_s=0.5)
        assert arm.result(timeout=0) == "arm accepted"
        with pytest.raises(TransitionError, match="run refused in ready"):
            run.result(timeout=0)
        assert channels.heartbeats.alive("loop", timeout_s=HANG_GUARD_S)
        quit_ = front.send("quit")
        while front.pending and time.monotonic() < deadline:
            front.poll(timeout_s=0.5)
        assert quit_.result(timeout=0) == "quit accepted"
    finally:
        finish(p)
    assert channels.heartbeats.left("loop") and not channels.heartbeats.alive("loop", timeout_s=HANG_GUARD_S)


def test_a_killed_loop_is_seen_through_its_heartbeat(channels):
    front = channels.commands.client()
    p = child("loop_server", channels.base)
    try:
        hang = front.send("hang")
        assert p.stdout.readline().strip() == "hanging"
        beats = channels.heartbeats.count("loop")
        assert beats >= 1 and channels.heartbeats.alive("loop", timeout_s=HANG_GUARD_S)
    finally:
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=HANG_GUARD_S)
    assert not channels.heartbeats.alive("loop", timeout_s=HANG_GUARD_S)
    assert not channels.heartbeats.left("loop") and channels.heartbeats.count("loop") == beats
    assert front.fail_pending(TransitionError("loop process died")) == 1
    with pytest.raises(TransitionError, match="loop process died"):
        hang.result(timeout=0)
