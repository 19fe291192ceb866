"""The UI's panels: state banner, readouts, plots, limits, events, queue, loop health, messages.

Each panel draws one part of a :class:`~rig.tui.view.RigView` through ``show(view)`` and keeps
no other state than what it needs to avoid redrawing what did not change. Layout and colours
are in ``rig.tcss``; these classes only say what is written.
"""

from __future__ import annotations

import math

from rich.text import Text
from textual.app import ComposeResult
from textual.containers import Horizontal
from textual.widgets import DataTable, Footer, RichLog, Static

from rig.stream import Event
from rig.supervisor.lifecycle import State
from rig.tui.feed import PLOTS
from rig.tui.lines import LinesWidget, Run
from rig.tui.plot import BraillePlots
from rig.tui.queue import QueueView
from rig.tui.view import RigView

STATE_CLASSES = tuple(f"-{s.label}" for s in State)
ESTOP_KEY = "space"


def set_text(widget: Static, text: Text | str) -> None:
    """Show ``text`` in a fixed-size Static: repaint only if it changed, never re-run the layout."""
    key = text.plain if isinstance(text, Text) else text
    spans = tuple(text.spans) if isinstance(text, Text) else ()
    if getattr(widget, "_shown_key", None) == (key, spans):
        return
    widget._shown_key = (key, spans)  # type: ignore[attr-defined]
    widget.update(text, layout=False)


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
        yield LinesWidget(id="state-info")

    def show(self, view: RigView) -> None:
        word = self.query_one("#state-word", Static)
        label = view.state
        cls = f"-{label}"
        if not word.has_class(cls):
            word.remove_class(*STATE_CLASSES)
            word.add_class(cls)
        set_text(word, " ".join(label.upper()))
        mode = "live" if view.mode == "live" else "watching"
        t = f"{mode}: {view.source}"  # the run time is on the queue line: this line stays still
        if view.note:
            t += f"   {view.note}"
        q = view.queue
        test = (
            q.title
            if q.current < 0 or not q.items
            else f"{q.title}: {q.items[min(q.current, len(q.items) - 1)][0]}"
            if len(q.items) > 1
            else q.title
        )
        trip = f"last {view.trip_state}: {view.trip_reason}" if view.trip_reason else "no trip"
        self.query_one("#state-info", LinesWidget).show_lines(
            [[(t, "")], [(f"test: {test}", "")], [(trip, "bold red" if view.state in ("tripped", "estopped") else "")]]
        )


class Readouts(LinesWidget):
    """Live values with their units."""

    def show(self, view: RigView) -> None:
        self.show_lines(
            [
                [(f" {label:<10}", "dim"), (f"{value:>9}", "bold"), (f" {unit}", "")]
                for label, value, unit in view.readouts
            ]
        )


class Plots(BraillePlots):
    """The last seconds of force (and its command), pressure differential and position (and its setpoint)."""

    def __init__(self, **kw: object) -> None:
        super().__init__(PLOTS, **kw)  # type: ignore[arg-type]

    def show_view(self, view: RigView, capacity: int) -> None:
        self.show([(pd.values, pd.reference) for pd in view.plots], capacity)


def queue_lines(q: QueueView, time_s: float = math.nan, width: int = 30) -> list[list[Run]]:
    """The queue panel: the test and its segment; a progress bar, percentage, time left, run time."""
    clock: Run = (f"  t = {time_s:.1f} s" if math.isfinite(time_s) else "", "dim")
    if q.current < 0:
        first: list[Run] = [(f" {q.title}", "dim")]
        if q.segment:
            first.append((f"   segment {q.segment}", ""))
        return [first, [clock]]
    n = len(q.items)
    if q.current >= n:
        return [[(f" {q.title}: all {n} test(s) done", "")], [clock]]
    name, status, _ = q.items[q.current]
    first = [(f" test {q.current + 1}/{n} {name} [{status}]", "")]
    if q.segment:
        first.append((f"  seg {q.segment}", ""))
    frac = 0.0 if not math.isfinite(q.progress) else q.progress
    full = int(round(frac * width))
    tail = f" {frac * 100:3.0f}%  left {_fmt_s(q.time_left_s)}"
    if n > 1:
        tail += f"  queue {_fmt_s(q.queue_left_s)}"
    return [first, [(" ", ""), ("█" * full, "bold green"), ("░" * (width - full), "dim"), (tail, ""), clock]]


class QueuePanel(LinesWidget):
    """The test running (or next), its segment, progress and time left."""

    def show(self, view: RigView) -> None:
        self.show_lines(queue_lines(view.queue, view.time_s))


class QueueList(Static):
    """Every test of the queue with its status."""

    MARK = {
        "pending": " ",
        "running": ">",
        "completed": "✓",
        "stopped": "■",
        "tripped": "!",
        "estopped": "!",
        "error": "x",
    }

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
        set_text(self, t)


class HealthBar(LinesWidget):
    """Loop health: achieved rate, lateness, overruns, missed and dropped frames."""

    def show(self, view: RigView) -> None:
        h = view.health
        if h is None or not math.isfinite(h.rate_Hz):
            self.show_lines([[(" loop: no data yet", "dim")]])
            return
        line: list[Run] = [(" loop ", "dim"), (f"{h.rate_Hz:.0f} Hz", "")]
        if h.paced:
            line += [
                ("  late ", "dim"),
                (f"{h.lateness_mean_s * 1e3:.2f}/{h.lateness_max_s * 1e3:.2f} ms", ""),
                ("  overruns ", "dim"),
                (str(h.overruns), "bold red" if h.overruns else ""),
            ]
        else:
            line.append((" lockstep (simulated time)", "dim"))
        line += [
            ("  missed ", "dim"),
            (str(h.missed_frames), "bold yellow" if h.missed_frames else ""),
            ("  dropped ", "dim"),
            (str(h.dropped_rows), "bold yellow" if h.dropped_rows else ""),
        ]
        self.show_lines([line])


class MessageBar(Static):
    """The outcome of the last action: accepted in green, refused in red."""

    def say(self, text: str, ok: bool) -> None:
        self.set_class(not ok, "-refused")
        self.set_class(ok, "-accepted")
        set_text(self, Text(text, no_wrap=True, overflow="ellipsis"))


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

    KIND_STYLE = {
        "state": "bold",
        "limit": "bold red",
        "operator": "cyan",
        "run_start": "green",
        "run_end": "green",
        "error": "bold red",
        "overflow": "yellow",
        "procedure": "red",
        "segment": "",
    }

    def on_mount(self) -> None:
        self._seen = 0

    def show(self, view: RigView) -> None:
        if view.events_seen < self._seen:  # another bridge (backend changed): start again
            self.clear()
            self._seen = 0
        new = view.events_seen - self._seen
        if new <= 0:
            return
        for ev in view.events[-min(new, len(view.events)) :]:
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
