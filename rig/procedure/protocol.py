"""What a procedure hands the supervisor: segments that say what to command, and for how long.

A procedure is an iterable (list or generator) of :class:`Segment`. The supervisor pulls one
segment at a time; a generator may receive the :class:`SegmentResult` of the previous segment
through ``send`` (bluesky-style plans), so a Python procedure can loop over measured results.
A segment never touches the rig itself: the supervisor applies limits, arming and the safe
stop around whatever it asks for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True, slots=True)
class Setpoint:
    """Commands in force when a segment starts (ramps start from here)."""

    force_N: float = 0.0
    position_m: float = 0.0


@runtime_checkable
class Segment(Protocol):
    name: str  # shown in the UI and the log, e.g. "sine 2 Hz"
    kind: str  # ramp, hold, sine_disturbance, sine_force, sweep, curve
    duration_s: float
    speed_compensation: bool | None  # None: leave as it is

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        """Force command (N) and driving-actuator position setpoint (m) at times ``t_s``
        since the start of the segment (0 <= t_s <= duration_s)."""
        ...


@dataclass(frozen=True, slots=True)
class SegmentResult:
    """What the supervisor reports back to a generator procedure when a segment ends."""

    name: str
    completed: bool
    end_setpoint: Setpoint
    metrics: dict[str, float] = field(default_factory=dict)
