"""The setpoint stream a procedure feeds the cycle: a single-producer, single-consumer ring of rows.

The front end writes rows ahead (it may wait for room); the compiled cycle pops one per period and
never waits (an empty ring is reported, and the cycle holds its last setpoint or, in lockstep, asks
to be called again). Header: int64 [rows ever written, rows ever read]; data: float64 [capacity,
width] (rig.supervisor.outputs SP_* columns). The writer stores a row before it publishes the count.
"""

from __future__ import annotations

import numpy as np
from numba import njit

H_WRITTEN = 0
H_READ = 1
HEADER = 2


@njit(cache=True)
def ring_pop(hdr: np.ndarray, data: np.ndarray, out: np.ndarray) -> bool:
    """Copy the oldest unread row into ``out``; False (nothing copied) when the ring is empty."""
    r = hdr[H_READ]
    if hdr[H_WRITTEN] <= r:
        return False
    cap = data.shape[0]
    i = r % cap
    for j in range(data.shape[1]):
        out[j] = data[i, j]
    hdr[H_READ] = r + 1
    return True


class SetpointRing:
    """The ring in ordinary memory (one process); the shared-memory channel set gives the same arrays."""

    def __init__(
        self, capacity: int, width: int, hdr: np.ndarray | None = None, data: np.ndarray | None = None
    ) -> None:
        self.hdr = np.zeros(HEADER, dtype=np.int64) if hdr is None else hdr
        self.data = np.zeros((capacity, width)) if data is None else data

    @property
    def capacity(self) -> int:
        return int(self.data.shape[0])

    @property
    def queued(self) -> int:
        return int(self.hdr[H_WRITTEN] - self.hdr[H_READ])

    @property
    def room(self) -> int:
        return self.capacity - self.queued

    def write(self, rows: np.ndarray) -> int:
        """Append as many of ``rows`` as fit; returns how many were written."""
        n = min(int(rows.shape[0]), self.room)
        if n <= 0:
            return 0
        w = int(self.hdr[H_WRITTEN])
        cap = self.capacity
        i = w % cap
        first = min(n, cap - i)
        self.data[i : i + first] = rows[:first]
        if n > first:
            self.data[: n - first] = rows[first:n]
        self.hdr[H_WRITTEN] = w + n
        return n

    def clear(self) -> None:
        """Drop what is queued (the reader's count catches up with the writer's)."""
        self.hdr[H_READ] = self.hdr[H_WRITTEN]
