"""The immutable snapshot a bridge hands the UI each tick: everything the screens draw.

The app keeps the latest :class:`RigView` in a reactive attribute; every screen renders from it
and nothing else, so a screen shows the same thing whether the data came from a live
supervisor or from a log being written elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rig.stream import Event
from rig.supervisor.limits import DetectorSpec
from rig.tui.feed import EventLine, Health, PlotSpec
from rig.tui.queue import EMPTY_QUEUE, QueueView

LIMIT_STATUSES = ("off", "armed", "warning", "fired")


@dataclass(frozen=True, slots=True)
class LimitView:
    """One detector as shown: off (not checked in this state), armed, warning (violated, not yet for
    its persistence) or fired (since the last reset or run start)."""

    name: str
    kind: str
    channel: str
    action: str
    status: str
    detail: str = ""


@dataclass(frozen=True, slots=True)
class PlotData:
    spec: PlotSpec
    values: np.ndarray  # display units, oldest first
    reference: np.ndarray | None  # display units, or None


@dataclass(frozen=True, eq=False)
class RigView:
    """What the UI shows at one tick. ``eq=False``: a new view is always a change."""

    mode: str  # "live" or "watch"
    source: str  # backend name, or the log watched
    state: str
    trip_state: str = ""
    trip_reason: str = ""
    time_s: float = math.nan
    readouts: tuple[tuple[str, str, str], ...] = ()  # (label, value text, unit)
    plots: tuple[PlotData, ...] = ()
    events: tuple[Event, ...] = ()
    events_seen: int = 0
    event_lines: tuple[EventLine, ...] = ()  # the event list as shown: repeats coalesced
    event_lines_version: int = 0  # changes whenever event_lines does
    limits: tuple[LimitView, ...] = ()
    queue: QueueView = EMPTY_QUEUE
    health: Health | None = None
    note: str = ""  # e.g. the watched log's status


def limit_views(
    detectors: Sequence[DetectorSpec], state: str, fired: Mapping[str, str], pending: np.ndarray | None = None
) -> tuple[LimitView, ...]:
    """Each detector's status in ``state``; ``pending`` are the checker's violating-cycle counts."""
    out = []
    for j, d in enumerate(detectors):
        active = not d.states or state in d.states
        count = int(pending[j]) if pending is not None and j < len(pending) else 0
        if d.name in fired:
            status, detail = "fired", fired[d.name]
        elif count >= d.persistence_cycles:
            status, detail = "fired", f"violated for {count} cycles"
        elif count > 0:
            status, detail = "warning", f"violated {count}/{d.persistence_cycles} cycles"
        elif active:
            status, detail = "armed", ""
        else:
            status, detail = "off", f"checked in: {', '.join(d.states)}"
        out.append(LimitView(d.name, d.kind, d.channel, d.action, status, detail))
    return tuple(out)
