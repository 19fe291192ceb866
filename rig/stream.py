"""One stream of samples and events: the supervisor publishes, subscribers consume.

Samples travel in blocks (a 2-D float64 array, one row per control period, columns as
``rig.channels.CONTROL_CHANNELS``), events one by one. Every subscriber has its own bounded
queue: publishing never blocks and never waits for a subscriber. When a queue is full the
block is dropped for that subscriber and counted; the subscriber sees the count in
``dropped`` and as a ``stream_overflow`` event the next time it reads, never a silent gap.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened: state change, limit, operator action, end of run."""

    time_s: float  # run time, same base as the 'time' channel
    kind: str  # e.g. state, limit, operator, fault, run_end, overflow, info
    state: str  # supervisor state when it happened
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    row: int = -1  # rows the loop had published before it (-1: not from the loop's ring)


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """Consecutive control-rate rows, and the simulator's truth rows when there are any."""

    rows: np.ndarray  # shape (n, len(CONTROL_CHANNELS)), float64
    truth: np.ndarray | None = None  # shape (n, len(TRUTH_CHANNELS)) or None


Item = SampleBlock | Event


class Subscription:
    """A bounded, non-blocking queue of stream items for one consumer."""

    def __init__(self, name: str, maxsize: int) -> None:
        self.name = name
        self.maxsize = maxsize
        self._items: deque[Item] = deque()
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self.dropped_blocks = 0
        self.dropped_rows = 0
        self._reported_drops = 0
        self.closed = False

    def put(self, item: Item) -> None:
        with self._lock:
            if isinstance(item, SampleBlock) and len(self._items) >= self.maxsize:
                self.dropped_blocks += 1
                self.dropped_rows += item.rows.shape[0]
                return
            self._items.append(item)  # events are never dropped: they are few and they matter
            self._ready.notify()

    def get_all(self, timeout: float | None = 0.0) -> list[Item]:
        """Everything queued so far (waiting up to ``timeout`` seconds for the first item)."""
        with self._lock:
            if not self._items and timeout and not self.closed:
                self._ready.wait(timeout)
            items = list(self._items)
            self._items.clear()
            if self.dropped_blocks != self._reported_drops:
                new = self.dropped_blocks - self._reported_drops
                self._reported_drops = self.dropped_blocks
                items.append(
                    Event(
                        float("nan"),
                        "overflow",
                        "",
                        f"subscriber {self.name!r} fell behind: "
                        f"{new} block(s) dropped ({self.dropped_rows} rows in all)",
                        {"dropped_blocks": self.dropped_blocks, "dropped_rows": self.dropped_rows},
                    )
                )
            return items

    def close(self) -> None:
        with self._lock:
            self.closed = True
            self._ready.notify_all()


class Stream:
    """Fan-out of samples and events to every subscription."""

    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()

    def subscribe(self, name: str, maxsize: int = 256) -> Subscription:
        sub = Subscription(name, maxsize)
        with self._lock:
            self._subs = [*self._subs, sub]
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            self._subs = [s for s in self._subs if s is not sub]
        sub.close()

    def publish(self, item: Item) -> None:
        for sub in self._subs:  # copy-on-write list: no lock on the hot path
            sub.put(item)

    def close(self) -> None:
        for sub in self._subs:
            sub.close()
