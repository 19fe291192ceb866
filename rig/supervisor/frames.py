"""Raw bus frames as rows of the channel set's ``frames`` ring: the CAN backend's traffic, both
directions, for the recorder's bus capture (``[logging] bus_capture``).

The loop's backend hands each frame it sends or receives to a tap (:class:`FrameTap`), which pushes
one float64 row and never waits: a recorder that falls behind loses frames (counted in the ring),
never a cycle. The recorder turns the rows back into ``can.Message`` objects and writes them with
python-can's BLF or ASC writer (rig.logs.bus_capture), beside the test's log.

Row layout (FRAME_WIDTH values): time (s, the frame's timestamp as python-can gives it: the bus's
receive time, or the send time), arbitration id, flags (FLAG_RX | FLAG_EXTENDED | FLAG_ERROR |
FLAG_REMOTE), data length (bytes), then the 8 data bytes (0 beyond the length).
"""

from __future__ import annotations

import time

import numpy as np

from rig.supervisor.rings import RowRing

FR_TIME, FR_ID, FR_FLAGS, FR_DLC, FR_DATA = 0, 1, 2, 3, 4
FRAME_WIDTH = FR_DATA + 8
FLAG_RX, FLAG_EXTENDED, FLAG_ERROR, FLAG_REMOTE = 1, 2, 4, 8


class FrameTap:
    """Pushes frames into the ``frames`` ring (one preallocated row, no per-frame array)."""

    def __init__(self, ring: RowRing) -> None:
        self._writer = ring.writer()
        self._row = np.zeros(FRAME_WIDTH)
        self.frames = 0

    def __call__(
        self,
        arbitration_id: int,
        data: bytes | bytearray,
        *,
        rx: bool,
        timestamp: float | None = None,
        extended: bool = False,
        error: bool = False,
        remote: bool = False,
    ) -> None:
        row = self._row
        row[FR_TIME] = time.time() if timestamp is None or timestamp <= 0.0 else timestamp
        row[FR_ID] = arbitration_id
        row[FR_FLAGS] = (
            (FLAG_RX if rx else 0)
            | (FLAG_EXTENDED if extended else 0)
            | (FLAG_ERROR if error else 0)
            | (FLAG_REMOTE if remote else 0)
        )
        n = min(len(data), 8)
        row[FR_DLC] = n
        row[FR_DATA : FR_DATA + 8] = 0.0
        for i in range(n):
            row[FR_DATA + i] = data[i]
        self._writer.push(row)
        self.frames += 1

    def close(self) -> None:
        self._writer.close()


__all__ = ["FLAG_ERROR", "FLAG_EXTENDED", "FLAG_REMOTE", "FLAG_RX", "FRAME_WIDTH", "FrameTap"]
