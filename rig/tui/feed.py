"""What the terminal UI shows, accumulated from stream items: latest row, plot window, events, run.

:class:`Feed` is pure: it is given :class:`~rig.stream.SampleBlock` and :class:`~rig.stream.Event`
items (from the live stream or from a log another process is writing) and keeps the last seconds
of rows in a ring, the recent events, the state and the last trip's reason, the running test's
segment and how long it has run, and the loop's health figures. No textual and no threads, so it
is tested alone and costs the UI thread a few numpy calls per tick.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.stream import Event, Item, SampleBlock
from rig.supervisor.lifecycle import State

_I = CONTROL_INDEX
_RUNNING = float(State.RUNNING.code)


@dataclass(frozen=True, slots=True)
class Readout:
    """One live number: channel, label, display unit and the factor from the channel's SI unit."""

    channel: str
    label: str
    unit: str
    scale: float
    fmt: str

    def text(self, value: float) -> str:
        if not math.isfinite(value):
            return "---"
        if self.unit == "on/off":
            return "on" if value > 0.5 else "off"
        return self.fmt.format(value * self.scale)


READOUTS: tuple[Readout, ...] = (
    Readout("force_command", "force cmd", "kN", 1e-3, "{:+8.2f}"),
    Readout("force", "force", "kN", 1e-3, "{:+8.2f}"),
    Readout("p1", "p1", "MPa", 1e-6, "{:8.2f}"),
    Readout("p2", "p2", "MPa", 1e-6, "{:8.2f}"),
    Readout("dp", "dp", "MPa", 1e-6, "{:+8.2f}"),
    Readout("velocity", "velocity", "mm/s", 1e3, "{:+8.1f}"),
    Readout("position", "position", "mm", 1e3, "{:+8.2f}"),
    Readout("valve_command", "valve cmd", "%", 100.0, "{:+8.1f}"),
    Readout("supply_pressure", "supply", "MPa", 1e-6, "{:8.2f}"),
    Readout("speed_compensation", "speed comp", "on/off", 1.0, ""),
)


@dataclass(frozen=True, slots=True)
class PlotSpec:
    """A live plot: the channel drawn bright, an optional reference drawn dim, display scaling."""

    title: str
    unit: str
    scale: float
    channel: str
    reference: str | None
    min_span: float  # smallest y span shown (display units): noise is not blown up to full height


# The pressure differential is not plotted: it is the force over the piston area (F = A dp, section 3),
# the same shape as the force plot. The valve command is: what the force loop asks of the servovalve
# (its saturation at +/-100 %, the speed compensation's feed-forward, an oscillation of the loop), the
# one signal of the loop not otherwise on screen; the driving actuator's position has its own plot.
PLOTS: tuple[PlotSpec, ...] = (
    PlotSpec("force", "kN", 1e-3, "force", "force_command", 2.0),
    PlotSpec("valve cmd", "%", 100.0, "valve_command", None, 2.0),
    PlotSpec("position", "mm", 1e3, "position", "position_command", 1.0),
)

PLOT_COLUMNS: tuple[int, ...] = tuple(sorted({_I[c] for p in PLOTS for c in (p.channel, p.reference) if c}))


@dataclass(frozen=True, slots=True)
class EventLine:
    """One line of the event list: an event, or the repeats of it shown as one (count, last time)."""

    event: Event  # the first of them (its time is the line's time)
    count: int = 1
    last: Event | None = None  # the latest repeat, when count > 1

    @property
    def text(self) -> str:
        if self.count == 1 or self.last is None:
            return self.event.message
        return f"{self.last.message} x{self.count}, last {self.last.time_s:.1f} s"


def repeat_key(ev: Event) -> tuple[str, str] | None:
    """What makes an event a repeat of an earlier one, or None for an event that is always a line of its
    own: a limit that only indicates (the same detector), or an info event (the same message)."""
    data = ev.data or {}
    if ev.kind == "limit" and data.get("action") == "indicate":
        return ("limit", str(data.get("limit", "")))
    if ev.kind == "info":
        return ("info", ev.message)
    return None


_VERSIONS = itertools.count(1)  # every change of any feed's event lines: a widget never mistakes two feeds


@dataclass(frozen=True, slots=True)
class Health:
    """Loop health over the last second of rows, and counters over the session."""

    rate_Hz: float  # achieved: rows per second of measured period
    paced: bool  # False: lockstep (simulated time, no wall-clock deadlines)
    lateness_mean_s: float
    lateness_max_s: float
    compute_max_s: float
    overruns: int  # cycles that ended after the next cycle's deadline (paced only)
    dropped_rows: int  # rows this UI (or the log's writer) did not get
    missed_frames: int  # samples that did not arrive fresh: repeated or skipped seq at the source


@dataclass(frozen=True, slots=True)
class SegmentNow:
    index: int
    name: str
    kind: str
    duration_s: float
    running_s: float  # time spent running in it (holding does not count)


class Feed:
    """Stream items in, display state out; see the module docstring."""

    def __init__(
        self, rate_Hz: float = 1000.0, window_s: float = 5.0, max_events: int = 400, paced: bool | None = None
    ) -> None:
        self.rate_Hz = float(rate_Hz)
        self.window_s = float(window_s)
        self._cap = max(16, int(round(window_s * rate_Hz)))
        self._ring = np.full((self._cap, len(CONTROL_CHANNELS)), np.nan)
        self._head = 0  # next row to write
        self._count = 0  # rows held (<= cap)
        self.rows_seen = 0
        self.latest: np.ndarray | None = None
        self.events: deque[Event] = deque(maxlen=max_events)
        self.events_seen = 0
        # the event list as shown: repeats of an indicating limit or an info event coalesced into the
        # line of the first, until the next state change (every event is still in the log and in events)
        self.lines: deque[EventLine] = deque(maxlen=max_events)
        self.lines_version = 0
        self._lines_added = 0
        self._repeat_at: dict[tuple[str, str], int] = {}  # key -> number of its line (since the last state)
        self.state = State.OFF.label
        self.trip_reason = ""  # why the last trip or emergency stop happened
        self.trip_state = ""  # "tripped" or "estopped" for that reason
        self.fired: dict[str, str] = {}  # limit name -> its firing message, until a reset or a new run
        self.run_name = ""
        self.run_active = False
        self.run_running_s = 0.0
        self.run_ends: list[dict] = []  # data of each run_end event seen, oldest first
        self.segment: SegmentNow | None = None
        self._paced = paced
        self.overruns = 0
        self.dropped_rows = 0
        self.missed_frames = 0
        self._last_seq = math.nan
        self._lateness_max_s = 0.0

    # -- input -----------------------------------------------------------------------------------
    def add(self, items: Iterable[Item]) -> None:
        """Take stream items in order (blocks and events interleaved as published)."""
        for item in items:
            if isinstance(item, SampleBlock):
                self.add_rows(item.rows)
            else:
                self.add_event(item)

    def add_rows(self, rows: np.ndarray) -> None:
        n = rows.shape[0]
        if n == 0:
            return
        self.rows_seen += n
        self.latest = rows[-1].copy()
        self.state = _state_label(rows[-1, _I["state"]], self.state)
        running = float(np.count_nonzero(rows[:, _I["state"]] == _RUNNING)) / self.rate_Hz
        if self.run_active:
            self.run_running_s += running
        if self.segment is not None and running:
            s = self.segment
            self.segment = SegmentNow(s.index, s.name, s.kind, s.duration_s, s.running_s + running)
        seq = rows[:, _I["seq"]]
        steps = np.diff(seq)  # within a block rows are consecutive cycles; across blocks the UI may have
        self.missed_frames += (
            int(np.count_nonzero(steps == 0.0))
            + int(np.sum(np.maximum(steps - 1.0, 0.0)))
            + int(seq[0] == self._last_seq)
        )  # dropped some, so only a repeat counts
        self._last_seq = float(seq[-1])
        late = rows[:, _I["lateness"]]
        if self._paced is None and np.any(late != 0.0):
            self._paced = True
        if self._paced:
            period = 1.0 / self.rate_Hz
            with np.errstate(invalid="ignore"):
                self.overruns += int(np.count_nonzero(late + rows[:, _I["compute"]] > period))
            m = float(np.nanmax(late)) if np.any(np.isfinite(late)) else 0.0
            self._lateness_max_s = max(self._lateness_max_s, m)
        keep = rows[-self._cap :]
        k = keep.shape[0]
        end = self._head + k
        if end <= self._cap:
            self._ring[self._head : end] = keep
        else:
            first = self._cap - self._head
            self._ring[self._head :] = keep[:first]
            self._ring[: k - first] = keep[first:]
        self._head = end % self._cap
        self._count = min(self._cap, self._count + k)

    def add_event(self, ev: Event) -> None:
        self.events.append(ev)
        self.events_seen += 1
        self._add_line(ev)
        kind, data = ev.kind, ev.data or {}
        if kind == "state":
            self.state = str(data.get("to", ev.state)) or self.state
            if data.get("to") in ("tripped", "estopped"):
                self.trip_reason = str(data.get("reason", ev.message))
                self.trip_state = str(data["to"])
            elif data.get("trigger") == "reset":
                self.fired.clear()
        elif kind == "limit":
            name = str(data.get("limit", ""))
            if name:
                self.fired[name] = ev.message
        elif kind == "run_start":
            self.run_name = str(data.get("procedure", ""))
            self.run_active = True
            self.run_running_s = 0.0
            self.segment = None
            self.fired.clear()
        elif kind == "segment":
            self.segment = SegmentNow(
                int(data.get("index", 0)),
                str(data.get("name", "")),
                str(data.get("kind", "")),
                float(data.get("duration_s", 0.0)),
                0.0,
            )
        elif kind == "run_end":
            self.run_active = False
            self.run_ends.append(dict(data))
        elif kind == "overflow":
            self.dropped_rows = max(self.dropped_rows, int(data.get("dropped_rows", 0)))

    def _add_line(self, ev: Event) -> None:
        self.lines_version = next(_VERSIONS)
        if ev.kind == "state":
            self._repeat_at.clear()  # repeats are counted between state changes
        key = repeat_key(ev)
        at = self._repeat_at.get(key) if key is not None else None
        index = at - (self._lines_added - len(self.lines)) if at is not None else -1
        if index >= 0:
            line = self.lines[index]
            self.lines[index] = EventLine(line.event, line.count + 1, ev)
            return
        self.lines.append(EventLine(ev))
        if key is not None:
            self._repeat_at[key] = self._lines_added
        self._lines_added += 1

    # -- output ----------------------------------------------------------------------------------
    @property
    def paced(self) -> bool:
        return bool(self._paced)

    @property
    def time_s(self) -> float:
        return float(self.latest[_I["time"]]) if self.latest is not None else math.nan

    def value(self, channel: str) -> float:
        return float(self.latest[_I[channel]]) if self.latest is not None else math.nan

    def window(self, columns: Iterable[int] = PLOT_COLUMNS) -> dict[int, np.ndarray]:
        """The rows held (oldest first) of each column index: the last ``window_s`` seconds."""
        cols = list(columns)
        n = self._count
        if n == 0:
            return {c: np.empty(0) for c in cols}
        start = (self._head - n) % self._cap
        if start + n <= self._cap:
            block = self._ring[start : start + n][:, cols]
        else:
            block = np.concatenate((self._ring[start:, cols], self._ring[: self._head, cols]))
        return {c: block[:, j] for j, c in enumerate(cols)}

    def health(self) -> Health:
        n = min(self._count, int(self.rate_Hz))
        if n == 0:
            return Health(
                math.nan, self.paced, math.nan, math.nan, math.nan, self.overruns, self.dropped_rows, self.missed_frames
            )
        w = self.window((_I["period"], _I["lateness"], _I["compute"]))
        period = w[_I["period"]][-n:]
        late = w[_I["lateness"]][-n:]
        comp = w[_I["compute"]][-n:]
        total = float(np.nansum(period[period > 0]))
        rate = n / total if total > 0 else math.nan
        return Health(
            rate,
            self.paced,
            float(np.nanmean(late)),
            self._lateness_max_s,
            float(np.nanmax(comp)) if np.any(np.isfinite(comp)) else math.nan,
            self.overruns,
            self.dropped_rows,
            self.missed_frames,
        )


def _state_label(code: float, fallback: str) -> str:
    try:
        return State.from_code(int(code)).label
    except (ValueError, OverflowError):
        return fallback
