"""The UI's panels: state banner, readouts, plots, limits, events, queue, loop health, messages.

Each panel draws one part of a :class:`~rig.tui.view.RigView` through ``show(view)`` and keeps
no other state than what it needs to avoid redrawing what did not change. Layout and colours
are in ``rig.tcss``; these classes only say what is written.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import ActiveBinding, Binding
from textual.containers import Horizontal
from textual.geometry import Size
from textual.scroll_view import ScrollView
from textual.strip import Strip
from textual.widgets import DataTable, Static

from rig.stream import Event
from rig.supervisor.lifecycle import State
from rig.tui.feed import PLOTS, EventLine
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
        # the run time is on the queue line: this line stays still
        t = f"live: {view.source}" if view.mode == "live" else f"watching {view.source}: read-only"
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
    """The last seconds of force (and its command), valve command and position (and its setpoint)."""

    def __init__(self, window_s: float = 5.0, **kw: object) -> None:
        super().__init__(PLOTS, window_s=window_s, **kw)  # type: ignore[arg-type]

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


class EventList(ScrollView):
    """The event list, newest at the bottom; repeats of an indicating limit or an info event are one
    line with their count and the time of the last (rig.tui.feed.EventLine). Lines wrap to the
    pane's width; the list follows the newest unless scrolled back."""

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
        "info": "dim",
    }

    def __init__(self, *, name: str | None = None, id: str | None = None, classes: str | None = None) -> None:
        super().__init__(name=name, id=id, classes=classes)
        self._entries: tuple[EventLine, ...] = ()
        self._version = -1
        self._strips: list[Strip] = []
        self._wrapped: dict[tuple[object, ...], list[Strip]] = {}
        self._width = 0

    @property
    def plain(self) -> str:
        """The lines as shown (wrapped), for tests."""
        return "\n".join(s.text.rstrip() for s in self._strips)

    def show(self, view: RigView) -> None:
        if view.event_lines_version == self._version:
            return
        self._version = view.event_lines_version
        self._entries = view.event_lines
        self._rebuild()

    def _rebuild(self) -> None:
        width = self.scrollable_content_region.width
        if width <= 0:
            return
        if width != self._width:
            self._wrapped.clear()
            self._width = width
        strips: list[Strip] = []
        keep: dict[tuple[object, ...], list[Strip]] = {}
        console = self.app.console
        for line in self._entries:
            ev = line.event
            key = (ev.time_s, ev.kind, line.text)
            wrapped = self._wrapped.get(key)
            if wrapped is None:
                text = event_text(ev, self.KIND_STYLE.get(ev.kind, ""), line.text)
                wrapped = [Strip(part.render(console), part.cell_len) for part in text.wrap(console, width)]
            keep[key] = wrapped
            strips += wrapped
        self._wrapped = keep
        self._strips = strips
        self.virtual_size = Size(width, len(strips))  # anchored: stays at the newest unless scrolled back
        self.refresh()

    def on_mount(self) -> None:
        self.anchor()

    def render_line(self, y: int) -> Strip:
        i = self.scroll_offset.y + y
        width = self.scrollable_content_region.width
        if i >= len(self._strips):
            return Strip.blank(width, self.rich_style)
        return self._strips[i].crop_extend(0, width, self.rich_style).apply_style(self.rich_style)

    def on_resize(self) -> None:
        self._rebuild()


def event_text(ev: Event, style: str = "", message: str | None = None) -> Text:
    t = Text(no_wrap=False, overflow="fold")
    when = f"{ev.time_s:8.3f}" if math.isfinite(ev.time_s) else "       -"
    t.append(when, style="dim")
    t.append(f" {ev.kind:<9} ", style=style)
    t.append(ev.message if message is None else message)
    return t


RIG_ACTIONS = ("estop", "command", "reset")  # act on the rig: never offered by a UI that only watches
KEY_NAMES = {
    "space": "SPACE",
    "escape": "esc",
    "enter": "enter",
    "up": "↑",
    "down": "↓",
    "left": "←",
    "right": "→",
    "pageup": "PgUp",
    "pagedown": "PgDn",
}
TAB_TITLES = {"monitor": "monitor", "limits": "limits & events", "setup": "setup"}


def key_name(binding: Binding) -> str:
    return binding.key_display or KEY_NAMES.get(binding.key, binding.key)


def footer_lines(
    active: Mapping[str, ActiveBinding], current_mode: str, watching: str = "", estop: bool = True
) -> list[list[Run]]:
    """Two lines of keys: the emergency stop and the rig's commands (or a dialog's keys), then the
    screens, the screen's own keys and quit. ``watching``: the log a read-only UI watches, whose
    banner then takes the first line (it offers no control it would refuse)."""
    rig: list[Run] = []
    tabs: list[Run] = []
    nav: list[Run] = []
    quit_: list[Run] = []
    merged: dict[tuple[int, str], list[str]] = {}  # (node id, description) -> keys: arrows shown once
    order: list[tuple[object, Binding]] = []
    for node, binding, _enabled, _tip in active.values():
        if not binding.show:
            continue
        k = (id(node), binding.description)
        if k not in merged:
            merged[k] = []
            order.append((node, binding))
        merged[k].append(key_name(binding))
    for owner, binding in order:
        names = merged[(id(owner), binding.description)]
        keys = ("" if all(len(n) == 1 for n in names) else "/").join(names)  # ↑↓←→, esc/n
        action = binding.action
        item: list[Run] = [(" ", ""), (keys, ".key-footer--key"), (f" {binding.description} ", "")]
        if action.startswith("switch_mode("):
            mode = action[len("switch_mode('") : -2]
            style = ".key-footer--tab-current" if mode == current_mode else ".key-footer--tab"
            tabs += [(" ", ""), (f"{keys} {TAB_TITLES.get(mode, binding.description)}", style)]
        elif action == "quit":
            quit_ += item
        elif action.startswith(RIG_ACTIONS) or getattr(owner, "is_modal", False):
            rig += item
        else:
            nav += item
    first: list[Run]
    if watching:
        first = [
            (f" WATCHING {watching}: read-only ", ".key-footer--watch"),
            (" stop the run at its own terminal (Ctrl-C) or the rig's emergency-stop button", ""),
        ]
    else:
        first = ([(f" {KEY_NAMES[ESTOP_KEY]} E-STOP ", ".key-footer--estop")] if estop else []) + rig
    second = tabs + ([(" ", "")] if tabs else []) + nav + quit_
    return [first, second]


class KeyFooter(LinesWidget):
    """Every key that acts here, in two lines (module docstring of screens); the emergency stop
    first, in red. Built from the screen's active bindings, so a key disabled by the app's
    ``check_action`` (every rig command, when watching) is neither shown nor bound."""

    COMPONENT_CLASSES = {
        "key-footer--estop",
        "key-footer--key",
        "key-footer--tab",
        "key-footer--tab-current",
        "key-footer--watch",
    }

    def on_mount(self) -> None:
        self.screen.bindings_updated_signal.subscribe(self, self._bindings_changed)
        self.update_keys()

    def on_unmount(self) -> None:
        self.screen.bindings_updated_signal.unsubscribe(self)

    def _bindings_changed(self, _screen: object) -> None:
        self.update_keys()

    def update_keys(self) -> None:
        app = self.app
        bridge = getattr(app, "bridge", None)
        watching = str(getattr(bridge, "path", "")) if getattr(bridge, "mode", "live") == "watch" else ""
        self.show_lines(footer_lines(self.screen.active_bindings, app.current_mode, watching))
