"""The loop's rows and events read back in the loop's order, whenever the loop writes between the two
reads (rig.supervisor.loop_order). Real shared rings; the loop's writes are interleaved with the
reader's at every point, including between its read of the rows and its read of the events: the
place where the recorder once decimated a segment's first rows at the previous segment's rate."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.stream import Event
from rig.supervisor.event_ring import EventRing
from rig.supervisor.loop_order import LoopOrderReader
from rig.supervisor.rings import RingReader, RowRing


class _Loop:
    """The loop's side: an event carries the count of the row it precedes, then rows are committed."""

    def __init__(self, rows: RowRing, events: EventRing) -> None:
        self.rows, self.events = rows, events
        self.rw, self.ew = rows.writer(), events.writer()
        self.made: list[tuple[str, int]] = []  # ("row", count) / ("event", serial) in the loop's order
        self.n_rows = self.n_events = 0

    def act(self, what: str) -> None:
        if what == "row":
            self.rw.push(np.array([float(self.n_rows), 0.0]))
            self.made.append(("row", self.n_rows))
            self.n_rows += 1
        else:
            self.ew.put(Event(0.0, "info", "", str(self.n_events), {}, self.n_rows))
            self.made.append(("event", self.n_events))
            self.n_events += 1


def _act_all(loop: _Loop, actions: list[str]) -> None:
    for a in actions:
        loop.act(a)
    actions.clear()


class _RowsThenHook:
    """The real sample reader; after a read, the loop makes what it was given to make, once (before
    the events are read)."""

    def __init__(self, inner: RingReader, hook: Callable[[], None]) -> None:
        self.inner, self.hook = inner, hook

    @property
    def read_count(self) -> int:
        return self.inner.read_count

    @property
    def available(self) -> int:
        return self.inner.available

    @property
    def ring(self) -> RowRing:
        return self.inner.ring

    def read(self) -> tuple[np.ndarray, int]:
        got = self.inner.read()
        self.hook()
        return got


def _rings() -> tuple[RowRing, EventRing]:
    return RowRing.create(width=2, capacity=4096, slots=1), EventRing.create(capacity=1024, record_bytes=256)


def _free(rings: tuple[RowRing, EventRing]) -> None:
    for r in rings:
        r.close()
        r.unlink()


@pytest.fixture
def rings():
    both = _rings()
    yield both
    _free(both)


def _received(order: LoopOrderReader) -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    for item in order.read():
        if isinstance(item, Event):
            out.append(("event", int(item.message)))
        else:
            out.extend(("row", int(v)) for v in item[:, 0])
    return out


step = st.tuples(
    st.lists(st.sampled_from(["row", "event"]), max_size=6), st.lists(st.sampled_from(["row", "event"]), max_size=6)
)


@settings(max_examples=150, deadline=None)
@given(steps=st.lists(step, min_size=1, max_size=25))
def test_the_reader_hands_out_rows_and_events_in_the_loops_order_however_the_writes_fall(steps):
    rows, events = both = _rings()
    try:
        loop = _Loop(rows, events)
        pending_mid: list[str] = []
        order = LoopOrderReader(
            _RowsThenHook(rows.local_reader("t", "oldest"), lambda: _act_all(loop, pending_mid)),  # type: ignore[arg-type]
            events.reader("t"),
        )
        got: list[tuple[str, int]] = []
        for before, mid in steps:
            for a in before:
                loop.act(a)
            pending_mid[:] = mid
            got += _received(order)
            # nothing handed out is out of the loop's order, and every event the loop made is out
            assert got == loop.made[: len(got)]
            assert sum(k == "event" for k, _ in got) == loop.n_events
        got += _received(order)
        assert got == loop.made
    finally:
        _free(both)


def test_an_event_ahead_of_the_rows_read_goes_out_with_its_rows_in_the_same_read(rings):
    rows, events = rings
    loop = _Loop(rows, events)
    mid: list[str] = []
    order = LoopOrderReader(
        _RowsThenHook(rows.local_reader("t", "oldest"), lambda: _act_all(loop, mid)),  # type: ignore[arg-type]
        events.reader("t"),
    )
    loop.act("row")
    loop.act("row")
    # between the read of the rows and that of the events, the loop commits row 2 and begins a
    # segment (its event precedes row 3). Read events first and rows second, rows 2 and 3 would go
    # out before the event; read rows first, the event is ahead of them and row 2 is read again.
    mid[:] = ["row", "event", "row"]
    assert _received(order) == [("row", 0), ("row", 1), ("row", 2), ("event", 0), ("row", 3)]
    assert order.events_read == order.events_released == 1
    mid[:] = ["event"]  # the loop's last word, after its last row
    assert _received(order) == [("event", 1)]
    assert _received(order) == []
