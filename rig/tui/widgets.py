"""The UI's panels: state banner, readouts, plots, limits, events, queue, loop health, messages.

Each panel draws one part of a :class:`~rig.tui.view.RigView` through ``show(view)`` and keeps
no other state than what it needs to avoid redrawing what did not change. Layout and colours
are in ``rig.tcss``; these classes only say what is written.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal, Vertical
from textual.widgets import DataTable, Footer, RichLog, Static

from rig.lifecycle import State
from rig.stream import Event
from rig.tui.feed import PLOTS
from rig.tui.plot import BraillePlot
from rig.tui.queue import QueueView
from rig.tui.view import RigView

STATE_CLASSES = tuple(f"-{s.label}" for s in State)
ESTOP_KEY = "space"


def _fmt_s(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "-"
    if seconds < 120:
        return f"{seconds:.1f} s"
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class ScreenTabs(Static):
    """Which screen is shown, and the keys that switch (1, 2, 3)."""

    TABS = (("1", "monitor", "Monitor"), ("2", "limits", "Limits & events"), ("3", "setup", "Setup"))

    def __init__(self, current: str, **kw: object) -> None:
        super().__init__(**kw)  # type: ignore[arg-type]
        self.current = current

    def on_mount(self) -> None:
        t = Text(no_wrap=True, overflow="crop")
        for key, mode, title in self.TABS:
            style = "bold reverse" if mode == self.current else "dim"
            t.append(f" {key} {title} ", style=style)
            t.append(" ")
        self.update(t)


class StateBanner(Horizontal):
    """The supervisor state, large and coloured, with the source, the test and the last trip reason."""

    def compose(self) -> ComposeResult:
        yield Static(id="state-word")
        yield Static(id="state-info")

    def show(self, view: RigView) -> None:
        word = self.query_one("#state-word", Static)
        label = view.state
        cls = f"-{label}"
        if not word.has_class(cls):
            word.remove_class(*STATE_CLASSES)
            word.add_class(cls)
        word.update(" ".join(label.upper()))
        mode = "live" if view.mode == "live" else "watching"
        t = f"{mode}: {view.source}"
        if math.isfinite(view.time_s):
            t += f"   t = {view.time_s:.1f} s"
        if view.note:
            t += f"   {view.note}"
        q = view.queue
        test = q.title if q.current < 0 or not q.items else \
            f"{q.title}: {q.items[min(q.current, len(q.items) - 1)][0]}" if len(q.items) > 1 else q.title
        trip = f"last {view.trip_state}: {view.trip_reason}" if view.trip_reason else "no trip"
        text = Text(no_wrap=True, overflow="ellipsis")
        text.append(t + "\n")
        text.append(f"test: {test}\n")
        text.append(trip, style="bold red" if view.state in ("tripped", "estopped") else "")
        self.query_one("#state-info", Static).update(text)


class Readouts(Static):
    """Live values with their units."""

    def show(self, view: RigView) -> None:
        t = Text(no_wrap=True, overflow="crop")
        for i, (label, value, unit) in enumerate(view.readouts):
            t.append(f"{label:<10}", style="dim")
            t.append(f"{value:>9}", style="bold")
            t.append(f" {unit}")
            if i < len(view.readouts) - 1:
                t.append("\n")
        self.update(t)


class Plots(Vertical):
    """The last seconds of force (and its command), pressure differential and position."""

    def compose(self) -> ComposeResult:
        for p in PLOTS:
            yield BraillePlot(p.title, p.unit, p.min_span, id=f"plot-{p.title}")

    def show(self, view: RigView, capacity: int) -> None:
        for pd in view.plots:
            self.query_one(f"#plot-{pd.spec.title}", BraillePlot).show(pd.values, pd.reference, capacity)


def queue_line(q: QueueView, width: int = 30) -> Text:
    t = Text(no_wrap=True, overflow="ellipsis")
    if q.current < 0:
        t.append(q.title, style="dim")
        if q.segment:
            t.append(f"   segment {q.segment}")
        return t
    n = len(q.items)
    if q.current >= n:
        t.append(f"{q.title}: all {n} test(s) done")
        return t
    name, status, _ = q.items[q.current]
    t.append(f"test {q.current + 1}/{n} {name} [{status}]")
    if q.segment:
        t.append(f"  seg {q.segment}")
    t.append("\n")
    frac = 0.0 if not math.isfinite(q.progress) else q.progress
    full = int(round(frac * width))
    t.append("█" * full, style="bold green")
    t.append("░" * (width - full), style="dim")
    t.append(f" {frac * 100:3.0f}%  left {_fmt_s(q.time_left_s)}")
    if n > 1:
        t.append(f"  queue {_fmt_s(q.queue_left_s)}")
    return t


class QueuePanel(Static):
    """The test running (or next), its segment, progress and time left."""

    def show(self, view: RigView) -> None:
        self.update(queue_line(view.queue))


class QueueList(Static):
    """Every test of the queue with its status."""

    MARK = {"pending": " ", "running": ">", "completed": "✓", "stopped": "■", "tripped": "!", "estopped": "!",
            "error": "x"}

    def show(self, view: RigView) -> None:
        q = view.queue
        t = Text(no_wrap=True, overflow="ellipsis")
        if not q.items:
            t.append(q.title, style="dim")
        for i, (name, status, dur) in enumerate(q.items):
            cur = "»" if i == q.current else " "
            t.append(f"{cur}{self.MARK.get(status, '?')} {i + 1:>2} {name}\n")
            t.append(f"      {_fmt_s(dur)}  {status}", style="dim")
            if i < len(q.items) - 1:
                t.append("\n")
        self.update(t)


class HealthBar(Static):
    """Loop health: achieved rate, lateness, overruns, missed and dropped frames."""

    def show(self, view: RigView) -> None:
        h = view.health
        t = Text(no_wrap=True, overflow="ellipsis")
        if h is None or not math.isfinite(h.rate_Hz):
            t.append("loop: no data yet", style="dim")
            self.update(t)
            return
        t.append("loop ", style="dim")
        t.append(f"{h.rate_Hz:.0f} Hz")
        if h.paced:
            t.append("  late ", style="dim")
            t.append(f"{h.lateness_mean_s * 1e3:.2f}/{h.lateness_max_s * 1e3:.2f} ms")
            t.append("  overruns ", style="dim")
            t.append(str(h.overruns), style="bold red" if h.overruns else "")
        else:
            t.append(" lockstep (simulated time)", style="dim")
        t.append("  missed ", style="dim")
        t.append(str(h.missed_frames), style="bold yellow" if h.missed_frames else "")
        t.append("  dropped ", style="dim")
        t.append(str(h.dropped_rows), style="bold yellow" if h.dropped_rows else "")
        self.update(t)


class MessageBar(Static):
    """The outcome of the last action: accepted in green, refused in red."""

    def say(self, text: str, ok: bool) -> None:
        self.set_class(not ok, "-refused")
        self.set_class(ok, "-accepted")
        self.update(Text(text, no_wrap=True, overflow="ellipsis"))


class LimitsTable(DataTable):
    """Every limit detector: its action and its state (off, armed, warning, fired)."""

    STYLE = {"off": "dim", "armed": "green", "warning": "bold yellow", "fired": "bold red"}

    def on_mount(self) -> None:
        self.cursor_type = "row"
        self.zebra_stripes = False
        self.add_column("limit", key="name")
        self.add_column("action", key="action")
        self.add_column("state", key="state")
        self._shown: dict[str, str] = {}

    def show(self, view: RigView) -> None:
        for lim in view.limits:
            cell = Text(lim.status, style=self.STYLE.get(lim.status, ""))
            if lim.name not in self._shown:
                self.add_row(lim.name, lim.action, cell, key=lim.name)
            elif self._shown[lim.name] != lim.status:
                self.update_cell(lim.name, "state", cell)
            self._shown[lim.name] = lim.status


class EventList(RichLog):
    """The event list, newest at the bottom."""

    KIND_STYLE = {"state": "bold", "limit": "bold red", "operator": "cyan", "run_start": "green", "run_end": "green",
                  "error": "bold red", "overflow": "yellow", "procedure": "red", "segment": ""}

    def on_mount(self) -> None:
        self._seen = 0

    def show(self, view: RigView) -> None:
        if view.events_seen < self._seen:      # another bridge (backend changed): start again
            self.clear()
            self._seen = 0
        new = view.events_seen - self._seen
        if new <= 0:
            return
        for ev in view.events[-min(new, len(view.events)):]:
            self.write(event_text(ev, self.KIND_STYLE.get(ev.kind, "")))
        self._seen = view.events_seen


def event_text(ev: Event, style: str = "") -> Text:
    t = Text(no_wrap=False)
    when = f"{ev.time_s:8.3f}" if math.isfinite(ev.time_s) else "       -"
    t.append(when, style="dim")
    t.append(f" {ev.kind:<9} ", style=style)
    t.append(ev.message)
    return t


class EstopFooter(Horizontal):
    """The emergency-stop key, always at the left of the footer, then the screen's other keys."""

    def compose(self) -> ComposeResult:
        yield Static(f" {ESTOP_KEY.upper()} E-STOP ", id="estop-key")
        yield Footer(show_command_palette=False, compact=True)
