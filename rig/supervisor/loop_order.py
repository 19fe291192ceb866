"""The loop's rows and events read back as one stream, in the order the loop made them.

The loop puts an event into the event ring *before* it commits the row that follows it; the event
carries that row's count (:attr:`rig.stream.Event.row`). A reader of both rings therefore reads the
rows first and the events second: every event that belongs before a row just read is then already in
the event ring. Read the other way round, the loop can put an event and commit its rows between the
two reads; the rows would go out first, and whatever the event changes (a segment's acquisition rate,
a run's start) would be applied a few rows late. That was a real, rare fault: the recorder decimated
the first rows of a segment at the previous segment's rate.

Reading rows first, an event can be ahead of the rows read (the loop committed rows and put it after
the rows were read). Its row count is the loop's row count when it was put, so those rows are in the
ring: :class:`LoopOrderReader` reads them at once and hands the event out in the same read. Only when
that second read could lose rows (the reader is a whole ring behind) is the event held to the next.

Used by the front end's pump (rig.supervisor.frontend) and the recorder (rig.recorder.core).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from rig.stream import Event
from rig.supervisor.event_ring import EventReader
from rig.supervisor.rings import RingReader


@dataclass(frozen=True)
class OrderedRead:
    """One read of both rings: ``rows`` are the rows from count ``first`` on; ``events`` are the
    events to go among them (none is ahead of the last row), from event count ``first_event`` on."""

    events: list[Event]
    rows: np.ndarray
    first: int
    first_event: int
    rows_lost: int
    events_lost: int

    def __iter__(self) -> Iterator[Event | np.ndarray]:
        """Row blocks and events in the loop's order (an event after the rows before it)."""
        rows = self.rows
        i = 0
        for ev in self.events:
            k = ev.row - self.first if ev.row >= 0 else 0
            if k > i:
                j = min(k, rows.shape[0])
                yield rows[i:j]
                i = j
            yield ev
        if i < rows.shape[0]:
            yield rows[i:]

    @property
    def moved(self) -> bool:
        return bool(self.events) or self.rows.shape[0] > 0


class LoopOrderReader:
    """A reader of the loop's sample ring and event ring that hands them out in the loop's order."""

    def __init__(self, samples: RingReader, events: EventReader) -> None:
        self.samples = samples
        self.events = events
        self._held: list[Event] = []

    @property
    def rows_read(self) -> int:
        return self.samples.read_count

    @property
    def events_released(self) -> int:
        """Events handed out so far (the events read less those held back for their rows)."""
        return self.events.read_count - len(self._held)

    @property
    def events_read(self) -> int:
        """Events taken from the ring (handed out or held)."""
        return self.events.read_count

    def read(self) -> OrderedRead:
        """The rows and events that have come since the last read (an event ahead of them: the next)."""
        first_event = self.events_released
        rows, rows_lost = self.samples.read()  # rows first: see the module docstring
        new, events_lost = self.events.read()
        events = self._held + new if self._held else new
        self._held = []
        n = self.samples.read_count
        if events and events[-1].row > n and self.samples.available <= self.samples.ring.capacity:
            more, lost = self.samples.read()  # the rows the loop committed before it put the event
            if more.shape[0]:
                rows = np.concatenate([rows, more]) if rows.shape[0] else more
            rows_lost += lost
            n = self.samples.read_count
        for i, ev in enumerate(events):
            if ev.row > n:  # its rows are not read yet; it and all after it wait
                self._held = events[i:]
                events = events[:i]
                break
        first = self.samples.read_count - rows.shape[0]
        return OrderedRead(events, rows, first, first_event, rows_lost, events_lost)
