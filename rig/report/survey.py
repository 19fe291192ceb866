"""A first pass over a log for what the events do not say: segment starts from running cycles,
and a decimated copy of the commands for detecting segments from the signals.

Only run when needed (no segment events, or a segment whose parameters must be measured);
memory is bounded by ``max_points`` whatever the log's length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rig.supervisor.lifecycle import State

SURVEY_CHANNELS = ("time", "state", "force_command", "position_command", "speed_compensation")
MAX_POINTS = 200_000


@dataclass(frozen=True)
class Survey:
    """Decimated commands (every ``stride``-th row) and the start times of planned segments."""

    stride: int
    t_s: np.ndarray
    force_command_N: np.ndarray
    position_command_m: np.ndarray
    compensation: np.ndarray
    running: np.ndarray  # 1 where the state channel says running
    segment_starts_s: tuple[float, ...]
    running_end_s: float | None  # one period after the last running row
    has_state: bool


def survey(log, planned_cycles: Sequence[int] = (), max_points: int = MAX_POINTS, chunk_rows: int = 65536) -> Survey:
    """Read the log once; ``planned_cycles[i]`` is segment i's length in control cycles."""
    names = [c.name for c in log.channel_info]
    wanted = [n for n in SURVEY_CHANNELS if n in names]
    stride = max(1, math.ceil(log.rows / max_points))
    dt = 1.0 / log.rate_Hz
    bounds = (
        np.concatenate([[0], np.cumsum(np.asarray(planned_cycles, dtype=np.int64))])[:-1]
        if len(planned_cycles)
        else np.empty(0, dtype=np.int64)
    )
    starts: list[float] = []
    parts: dict[str, list[np.ndarray]] = {n: [] for n in SURVEY_CHANNELS}
    running_count = 0
    last_running_t: float | None = None
    row0 = 0
    has_state = "state" in wanted
    for chunk in log.iter_chunks(wanted, rows=chunk_rows):
        n = next(iter(chunk.values())).shape[0]
        t = chunk["time"] if "time" in chunk else (row0 + np.arange(n)) * dt
        sel = np.arange((-row0) % stride, n, stride)
        for name in SURVEY_CHANNELS:
            if name == "time":
                parts[name].append(t[sel])
            elif name in chunk:
                parts[name].append(chunk[name][sel])
            else:
                parts[name].append(np.zeros(sel.size))
        if has_state:
            idx = np.flatnonzero(chunk["state"] == State.RUNNING.code)
            while len(starts) < bounds.size and running_count <= bounds[len(starts)] < running_count + idx.size:
                starts.append(float(t[idx[bounds[len(starts)] - running_count]]))
            if idx.size:
                last_running_t = float(t[idx[-1]])
            running_count += idx.size
        row0 += n
    cat = {k: (np.concatenate(v) if v else np.empty(0)) for k, v in parts.items()}
    running = (cat["state"] == State.RUNNING.code).astype(float) if has_state else np.zeros(cat["time"].size)
    if not has_state or running_count == 0:
        # no running state to count: segments follow one another from the first row
        t0 = float(cat["time"][0]) if cat["time"].size else 0.0
        acc = t0
        starts = []
        t_end_log = float(cat["time"][-1]) + dt if cat["time"].size else 0.0
        for c in planned_cycles:
            if acc >= t_end_log:
                break
            starts.append(acc)
            acc += c * dt
        running_end = min(acc, t_end_log) if planned_cycles else None
    else:
        running_end = None if last_running_t is None else last_running_t + dt
    return Survey(
        stride,
        cat["time"],
        cat["force_command"],
        cat["position_command"],
        cat["speed_compensation"],
        running,
        tuple(starts),
        running_end,
        has_state,
    )
