"""The loop's status as one row of a small shared ring: what a front end shows between events.

The loop pushes a status row every few cycles and whenever it answers a request; a reader takes the
newest row. Fields (float64): ST_* below, then the limit detectors' consecutive violating cycles, in
the order of the configuration (what the terminal UI shows as a limit in warning before it fires).
"""

from __future__ import annotations

import numpy as np

ST_CYCLE = 0  # cycles since the loop opened
ST_TIME = 1  # the loop's time, s
ST_STATE = 2  # supervisor state code
ST_XC = 3  # position setpoint held, m
ST_RUN = 4  # number of the latest run
ST_RUN_ACTIVE = 5  # 1 while a run is in progress
ST_PACER_CYCLES = 6  # paced: cycles paced so far
ST_OVERRUNS = 7  # paced: cycles that ended after the next deadline, or started after it
ST_SKIPPED = 8  # paced: deadlines given up because a cycle ran past them
ST_MAX_LATE = 9  # paced: worst lateness, s
ST_MAX_PERIOD = 10  # paced: worst period, s
ST_MAX_COMPUTE = 11  # paced: worst compute time, s
STATUS_FIELDS = 16


def status_width(detectors: int) -> int:
    return STATUS_FIELDS + max(1, detectors)


def latest(data: np.ndarray, header_written: int) -> np.ndarray | None:
    """The newest status row of a status ring (its data view and write count), or None before any."""
    if header_written <= 0:
        return None
    row: np.ndarray = data[(header_written - 1) % data.shape[0]].copy()
    return row
