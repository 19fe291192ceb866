"""The terminal UI for test engineers: ``rig tui``.

The app holds one bridge (:mod:`rig.tui.bridge`): a live supervisor on its own thread, or a log
being written by another process. A textual timer polls the bridge at the UI rate; the view it
returns goes into the reactive ``view`` attribute, which the screen on show draws. Keys send
operator commands through the bridge; their outcome (accepted, or refused with the supervisor's
reason) is on the message line of every screen. The emergency stop is one key (space), bound with
priority at the app level, so it acts from every screen and dialog, whatever has focus.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from textual.app import App
from textual.binding import Binding
from textual.reactive import var

from rig.errors import RigError
from rig.tui.bridge import Bridge, LiveBridge
from rig.tui.screens import AckResetDialog, LimitsScreen, MonitorScreen, SetupScreen
from rig.tui.terminal import RigDriver
from rig.tui.view import RigView
from rig.tui.widgets import ESTOP_KEY, RIG_ACTIONS

UI_RATE_HZ = 10.0  # drain, view and redraw: plots move by about one dot column per tick
QUIT_TIMEOUT_S = 15.0  # after asking for a safe stop on quit, leave anyway (closing makes it an estop)

BridgeFactory = Callable[[str], LiveBridge]


class RigApp(App[int]):
    """See the module docstring."""

    CSS_PATH = "rig.tcss"
    TITLE = "rig"
    ENABLE_COMMAND_PALETTE = False
    AUTO_FOCUS = None  # keys act on the rig: no field takes focus by itself (also when a screen comes back)
    MODES = {"monitor": MonitorScreen, "limits": LimitsScreen, "setup": SetupScreen}
    DEFAULT_MODE = "monitor"
    BINDINGS = [
        Binding(ESTOP_KEY, "estop", "E-STOP", priority=True, show=False),
        Binding("a", "command('arm')", "arm"),
        Binding("r", "command('run')", "run"),
        Binding("h", "command('hold')", "hold"),
        Binding("c", "command('resume')", "resume"),
        Binding("s", "command('stop')", "stop"),
        Binding("d", "command('disarm')", "disarm"),
        Binding("k", "reset", "reset"),
        Binding("1", "switch_mode('monitor')", "monitor"),
        Binding("2", "switch_mode('limits')", "limits & events"),
        Binding("3", "switch_mode('setup')", "setup"),
        Binding("q", "quit", "quit"),
    ]

    # var: the screens watch these and redraw their own widgets; the app itself never repaints for them
    view: var[RigView | None] = var(None, always_update=True)
    message: var[tuple[str, bool]] = var(
        ("keys: a arm, r run, h hold, c resume, s stop, d disarm, k reset, 1-3 screens", True)
    )
    plan_text: var[str] = var("no file loaded: type a path above and press Enter (f: file field, o: browse)")

    def __init__(
        self,
        bridge: Bridge,
        *,
        ui_rate_Hz: float = UI_RATE_HZ,
        file: str | None = None,
        bridge_factory: BridgeFactory | None = None,
        poll: bool = True,
        driver_class: type[Any] | None = None,
        on_abort: Callable[[str], None] | None = None,
    ) -> None:
        """``driver_class``: the terminal driver (``rig tui`` gives :class:`~rig.tui.terminal.RigDriver`;
        headless tests use textual's own). ``on_abort(reason)``: told first when the UI aborts (its
        terminal lost, or :meth:`abort_from_thread` for a stop signal)."""
        super().__init__(driver_class=driver_class)
        self.bridge: Bridge = bridge
        self.ui_rate_Hz = ui_rate_Hz
        self.file_path = file or ""
        self._initial_file = file
        self.backend_choice = bridge.source if bridge.mode == "live" else ""
        self.bridge_factory = bridge_factory
        self.polling = poll
        self._quit_deadline: float | None = None
        self.exit_code = 0
        self.on_abort = on_abort
        if self.watching:
            self.message = (f"watching {bridge.source}: read-only; this UI sends nothing to the rig", True)
        self.abort_reason = ""  # why the UI was aborted (a signal, the terminal lost), or ""
        self._event_loop: asyncio.AbstractEventLoop | None = None
        self._pending_abort = ""  # an abort asked for before the event loop ran
        self._abort_lock = threading.Lock()

    @property
    def watching(self) -> bool:
        """A UI that only reads a log: it offers (and binds) no control of the rig."""
        return self.bridge.mode == "watch"

    def check_action(self, action: str, parameters: tuple[object, ...]) -> bool | None:
        """Watching: no rig command is bound or shown (the banner says where the run is controlled)."""
        return not (self.watching and action in RIG_ACTIONS)

    @property
    def window_rows(self) -> int:
        f = self.bridge.feed
        return int(round(f.window_s * f.rate_Hz))

    # -- life ------------------------------------------------------------------------------------
    async def on_mount(self) -> None:
        await self._build_screens()
        with self._abort_lock:
            self._event_loop = asyncio.get_running_loop()
            pending = self._pending_abort
        if pending:  # a stop signal before the UI ran: the rig was never started
            self.abort(pending)
            return
        self.bridge.start()
        if self.bridge.queue is not None:  # loaded before the UI started
            self.plan_text = self.bridge.queue.plan_text
            self.file_path = self.file_path or self.bridge.queue.source
        self.tick()
        self.set_interval(1.0 / self.ui_rate_Hz, self.tick, name="ui-poll")
        if self._initial_file:
            self.load_file(self._initial_file)

    async def _build_screens(self) -> None:
        """Build every screen once, at start, without drawing them: a switch then only shows a screen.
        textual re-reads the whole stylesheet (about 0.1 s, more on a busy machine) when it first shows
        a mode's screen, twice on the first switch; done here, no switch pays for it."""
        others = [mode for mode in self.MODES if mode != self.DEFAULT_MODE]
        with self.batch_update():
            for mode in others + others:  # built on the first pass, styled once mounted on the second
                await self.switch_mode(mode)
            await self.switch_mode(self.DEFAULT_MODE)

    def on_unmount(self) -> None:
        self.bridge.close(self.abort_reason)  # live: stops the rig safely; watch: leaves the run alone

    def abort(self, reason: str) -> None:
        """Leave at once: a stop signal, or the terminal went away. Closing the bridge then stops the
        rig safely (the loop's own shutdown) and closes a running test's log as aborted."""
        if not self.abort_reason:
            self.abort_reason = reason
            if self.on_abort is not None:
                self.on_abort(reason)
        if self.is_running:
            self.exit(self.exit_code)

    def abort_from_thread(self, reason: str) -> None:
        """:meth:`abort` from any thread or a signal handler: at the event loop's next turn."""
        with self._abort_lock:
            loop = self._event_loop
            if loop is None:
                self._pending_abort = self._pending_abort or reason
                return
        try:
            loop.call_soon_threadsafe(self.abort, reason)
        except RuntimeError:  # the loop is closed: the app has gone, and the bridge with it
            self.abort_reason = self.abort_reason or reason

    def tick(self) -> None:
        """Drain the bridge, show what changed, finish a quit once the rig is safe."""
        driver = self._driver
        if isinstance(driver, RigDriver) and not self.abort_reason:
            lost = driver.terminal_lost()
            if lost:
                self.abort(lost)
                return
        if not self.polling:
            return
        view = self.bridge.poll()
        if view is not self.view:
            self.view = view
        msgs = self.bridge.messages
        last = None
        while msgs:
            last = msgs.popleft()
        if last is not None:
            self.message = (last.text, last.ok)
        if self._quit_deadline is not None and (self.bridge.safe or time.monotonic() > self._quit_deadline):
            self.exit(self.exit_code)

    def pause(self) -> None:
        """Stop redrawing from the feed (snapshots): the bridge is still drained when resumed."""
        self.polling = False

    # -- actions ---------------------------------------------------------------------------------
    def action_command(self, name: str) -> None:
        self.bridge.command(name)

    def action_estop(self) -> None:
        self.bridge.command("estop")
        self.message = ("EMERGENCY STOP sent", False)

    def action_reset(self) -> None:
        view = self.view
        if view is None or view.state not in ("tripped", "estopped"):
            self.bridge.command("reset")  # the supervisor says why it is refused
            return
        self.push_screen(AckResetDialog(view.state, view.trip_reason), self._acknowledged)

    def _acknowledged(self, ok: bool | None) -> None:
        if ok:
            self.bridge.command("reset")
            self.message = ("trip acknowledged: reset sent", True)
        else:
            self.message = ("reset cancelled: the trip is not acknowledged", False)

    async def action_quit(self) -> None:
        """Quit; during a live run, first stop the rig safely (ramp down, de-energise)."""
        if self.bridge.mode == "live" and not self.bridge.safe and self._quit_deadline is None:
            self._quit_deadline = time.monotonic() + QUIT_TIMEOUT_S
            self.bridge.command("stop")
            self.message = (
                "quitting: stopping the rig safely first (ramp down, de-energise); q again: "
                "quit now, the supervisor's shutdown then stops it",
                False,
            )
            return
        self.exit(self.exit_code)  # a second q: closing the bridge still brings the rig to safe

    # -- setup -----------------------------------------------------------------------------------
    def load_file(self, path: str) -> bool:
        """Load and check a procedure or campaign (the same check as 'rig check'); it becomes the queue."""
        if not path:
            self.message = ("load refused: no file given", False)
            return False
        self.file_path = path
        try:
            queue = self.bridge.load(path)
        except (RigError, OSError) as exc:
            self.plan_text = f"check failed:\n{exc}"
            self.message = (f"check failed: {exc}", False)
            return False
        self.plan_text = queue.plan_text
        n = len(queue.items)
        self.message = (f"checked {Path(path).name}: {n} test(s), may run (arm, then run)", True)
        self.tick()
        return True

    def change_backend(self, name: str) -> bool:
        """Close this backend and open ``name``; only while the rig is in a safe state."""
        b = self.bridge
        if not isinstance(b, LiveBridge) or self.bridge_factory is None:
            self.message = ("backend change refused: this UI cannot open another backend", False)
            return False
        if not b.safe or b.feed.run_active:
            self.message = (f"backend change refused in state {b.state.label}: stop and disarm first", False)
            return False
        try:
            new = self.bridge_factory(name)
        except RigError as exc:
            self.message = (f"backend {name!r} refused: {exc}", False)
            return False
        queue = b.queue
        b.close()
        new.queue = queue
        new.start()
        self.bridge = new
        self.backend_choice = name
        self.tick()
        note = f"; {new.timing_note}" if new.timing_note else ""
        self.message = (f"backend {name} open{note}", True)
        return True
