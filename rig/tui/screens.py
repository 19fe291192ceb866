"""The UI's screens: monitor, limits and events, setup; and the trip-acknowledge and file dialogs.

Every screen shows the state banner, the message line and the two-line footer: the emergency-stop
key and the rig's commands, then the screens (the one on show highlighted), the screen's own keys
and quit; every key that acts is on it, at 80 columns. Each screen draws its body from the app's
latest :class:`~rig.tui.view.RigView` (a reactive attribute of the app), only while it is on show.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical, VerticalScroll
from textual.screen import ModalScreen, Screen
from textual.widgets import DirectoryTree, Input, Select, Static

from rig.backend import backend_names
from rig.tui.view import RigView
from rig.tui.widgets import (
    ESTOP_KEY,
    EventList,
    HealthBar,
    KeyFooter,
    LimitsTable,
    MessageBar,
    Plots,
    QueueList,
    QueuePanel,
    Readouts,
    StateBanner,
)

if TYPE_CHECKING:
    from rig.tui.app import RigApp


class RigScreen(Screen):
    """Tabs, banner, a body, the message line and the footer; redrawn from the app's view."""

    MODE = ""

    @property
    def rig_app(self) -> RigApp:
        return self.app  # type: ignore[return-value]

    def compose(self) -> ComposeResult:
        yield StateBanner(id="banner")
        yield from self.body()
        yield MessageBar(id="message")
        yield KeyFooter(id="footer")

    def body(self) -> Iterable[Any]:
        return ()

    def on_mount(self) -> None:
        self.watch(self.app, "view", self._view_changed, init=False)
        self.watch(self.app, "message", self._message_changed, init=True)
        if self.rig_app.view is not None:
            self.show_view(self.rig_app.view)

    def on_screen_resume(self) -> None:
        if self.rig_app.view is not None:
            self.show_view(self.rig_app.view)
        self._message_changed(self.rig_app.message)

    def _view_changed(self, view: RigView | None) -> None:
        if view is not None and self.is_current:
            self.show_view(view)

    def _message_changed(self, message: tuple[str, bool]) -> None:
        self.query_one("#message", MessageBar).say(*message)

    def show_view(self, view: RigView) -> None:
        self.query_one("#banner", StateBanner).show(view)


class MonitorScreen(RigScreen):
    """State, readouts with units, live plots, the queue and loop health."""

    MODE = "monitor"

    def body(self) -> Iterable[Any]:
        with Horizontal(id="monitor-main"):
            yield Readouts(id="readouts")
            yield Plots(window_s=self.rig_app.bridge.feed.window_s, id="plots")
        yield QueuePanel(id="queue")
        yield HealthBar(id="health")

    def show_view(self, view: RigView) -> None:
        super().show_view(view)
        self.query_one("#readouts", Readouts).show(view)
        self.query_one("#plots", Plots).show_view(view, self.rig_app.window_rows)
        self.query_one("#queue", QueuePanel).show(view)
        self.query_one("#health", HealthBar).show(view)


class LimitsScreen(RigScreen):
    """Every limit detector and its state; the event list."""

    MODE = "limits"
    BINDINGS = [
        Binding("up", "scroll('#limits', -1)", "limits"),
        Binding("down", "scroll('#limits', 1)", "limits"),
        Binding("pageup", "scroll('#events', -10)", "events"),
        Binding("pagedown", "scroll('#events', 10)", "events"),
    ]

    def action_scroll(self, pane: str, rows: int) -> None:
        """Both lists may be longer than the screen; the keys scroll them with no field focused."""
        self.query_one(pane).scroll_relative(y=rows, animate=False)

    def body(self) -> Iterable[Any]:
        with Horizontal(id="limits-main"):
            yield LimitsTable(id="limits")
            yield EventList(id="events")

    def show_view(self, view: RigView) -> None:
        super().show_view(view)
        self.query_one("#limits", LimitsTable).show(view)
        self.query_one("#events", EventList).show(view)


class FileInput(Input):
    """The file field. The emergency-stop key is never typed into it: it stops the rig."""

    def check_consume_key(self, key: str, character: str | None) -> bool:
        return key != ESTOP_KEY and super().check_consume_key(key, character)


class SetupScreen(RigScreen):
    """Choose a procedure or campaign file and a backend; the check's table; the queue."""

    MODE = "setup"
    BINDINGS = [
        Binding("f", "focus_file", "file"),
        Binding("o", "browse", "browse"),
        Binding("up", "scroll_plan(0, -1)", "plan"),
        Binding("down", "scroll_plan(0, 1)", "plan"),
        Binding("left", "scroll_plan(-8, 0)", "plan"),
        Binding("right", "scroll_plan(8, 0)", "plan"),
    ]

    def body(self) -> Iterable[Any]:
        app = self.rig_app
        with Horizontal(id="setup-row"):
            yield FileInput(
                value=app.file_path,
                placeholder="procedure or campaign file; enter: load and check",
                id="file",
                compact=True,
                disabled=app.watching,
            )
            names = backend_names()
            yield Select(
                [(n, n) for n in names],
                value=app.backend_choice if app.backend_choice in names else Select.NULL,
                allow_blank=app.backend_choice not in names,
                id="backend",
                disabled=app.bridge.mode != "live",
                compact=True,
                type_to_search=False,
            )
        yield Static("\n".join(app.bridge.setup_notes), id="setup-note", markup=False)
        with Horizontal(id="setup-main"):
            with VerticalScroll(id="plan-box"):
                yield Static(app.plan_text, id="plan", markup=False)
            yield QueueList(id="queue-list")

    def on_mount(self) -> None:
        super().on_mount()
        self.watch(self.app, "plan_text", self._plan_changed, init=False)

    def _plan_changed(self, text: str) -> None:
        self.query_one("#plan", Static).update(text)

    def show_view(self, view: RigView) -> None:
        super().show_view(view)
        self.query_one("#queue-list", QueueList).show(view)
        note = self.query_one("#setup-note", Static)
        text = "\n".join(self.rig_app.bridge.setup_notes)  # the bridge changes with the backend
        if str(note.content) != text:
            note.update(text)

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """Watching: no file is loaded here (the run and its procedure are the other process's)."""
        return not (self.rig_app.watching and action in ("focus_file", "browse"))

    def action_scroll_plan(self, dx: int, dy: int) -> None:
        """The plan table is wider and may be longer than the screen: the arrows move over it. At once,
        not after the next refresh: keys that come faster than the screen (a held arrow) each move it,
        and one axis's key never undoes the other's."""
        self.query_one("#plan-box", VerticalScroll).scroll_relative(
            dx or None, dy or None, animate=False, immediate=True
        )

    def action_focus_file(self) -> None:
        self.query_one("#file", Input).focus()

    def action_browse(self) -> None:
        self.app.push_screen(FileDialog(Path.cwd()), self._picked)

    def _picked(self, path: Path | None) -> None:
        if path is not None:
            self.query_one("#file", Input).value = str(path)
            self.rig_app.load_file(str(path))

    @on(Input.Submitted, "#file")
    def _submitted(self, event: Input.Submitted) -> None:
        self.set_focus(None)
        self.rig_app.load_file(event.value.strip())

    @on(Select.Changed, "#backend")
    def _backend(self, event: Select.Changed) -> None:
        if event.value is not Select.NULL and event.value != self.rig_app.backend_choice:
            if not self.rig_app.change_backend(str(event.value)):
                event.select.value = self.rig_app.backend_choice
        self.set_focus(None)


class AckResetDialog(ModalScreen[bool]):
    """Acknowledge a trip or emergency stop, with its reason on screen, before the reset is sent."""

    BINDINGS = [
        Binding("enter", "ack", "acknowledge and reset"),
        Binding("escape,n", "cancel", "cancel"),
    ]

    def __init__(self, state: str, reason: str) -> None:
        super().__init__()
        self.state_label = state
        self.reason = reason

    def compose(self) -> ComposeResult:
        with Vertical(id="ack-dialog"):
            yield Static(f"{self.state_label.upper()}: acknowledge before reset", id="ack-title")
            yield Static(self.reason or "(no reason recorded)", id="ack-reason", markup=False)
            yield Static("Enter: I have read this, reset    Esc: cancel", id="ack-keys")
        yield KeyFooter(id="footer")

    def action_ack(self) -> None:
        self.dismiss(True)

    def action_cancel(self) -> None:
        self.dismiss(False)


class ProcedureTree(DirectoryTree):
    """Directories and procedure or campaign files (.toml, .py) only."""

    def filter_paths(self, paths: Iterable[Path]) -> Iterable[Path]:
        return [p for p in paths if not p.name.startswith(".") and (p.is_dir() or p.suffix in (".toml", ".py"))]


class FileDialog(ModalScreen[Path | None]):
    """Pick a procedure or campaign file."""

    BINDINGS = [Binding("escape", "cancel", "cancel")]
    AUTO_FOCUS = "#file-tree"  # the arrows move in the tree

    def __init__(self, root: Path) -> None:
        super().__init__()
        self.root = root

    def compose(self) -> ComposeResult:
        with Vertical(id="file-dialog"):
            yield Static("choose a procedure or campaign file (Enter), Esc: cancel", id="file-title")
            yield ProcedureTree(self.root, id="file-tree")
        yield KeyFooter(id="footer")

    @on(DirectoryTree.FileSelected)
    def _selected(self, event: DirectoryTree.FileSelected) -> None:
        self.dismiss(event.path)

    def action_cancel(self) -> None:
        self.dismiss(None)
