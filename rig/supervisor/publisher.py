"""Rows into blocks, blocks and events onto the stream, in time order.

The loop fills one row per cycle and commits it into a preallocated block; a full block is
published as one :class:`~rig.stream.SampleBlock`. An event first flushes the partial block, so
a subscriber sees every row of the cycles before an event's cycle ahead of the event itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.stream import Event, SampleBlock, Stream


class StreamPublisher:
    def __init__(self, stream: Stream, block_rows: int, with_truth: bool) -> None:
        self.stream = stream
        self.block_rows = block_rows
        self._rows = np.zeros((block_rows, len(CONTROL_CHANNELS)))
        self._truth = np.zeros((block_rows, len(TRUTH_CHANNELS))) if with_truth else None
        self.n = 0
        self.rows_published = 0
        self.events_published = 0

    def commit(self, row: np.ndarray, truth: np.ndarray | None) -> None:
        """Append this cycle's complete row (and truth row); publish the block when it is full."""
        n = self.n
        self._rows[n] = row
        if self._truth is not None and truth is not None:
            self._truth[n] = truth
        self.n = n + 1
        if self.n >= self.block_rows:
            self.flush()

    def flush(self) -> None:
        n = self.n
        if n == 0:
            return
        truth = None if self._truth is None else self._truth[:n].copy()
        self.stream.publish(SampleBlock(self._rows[:n].copy(), truth))
        self.rows_published += n
        self.n = 0

    def event(self, time_s: float, kind: str, state: str, message: str, data: dict[str, Any]) -> Event:
        self.flush()
        ev = Event(time_s, kind, state, message, data)
        self.stream.publish(ev)
        self.events_published += 1
        return ev
