"""How the ``rig tui`` process ends: stop signals on a thread of their own, and a last-resort exit.

:class:`StopSignals` blocks SIGHUP, SIGTERM, SIGQUIT and SIGINT in every thread and takes them on
one thread with ``sigwait``, so a signal is seen even while the UI thread is blocked (the hang of
issue 14 was a UI thread blocked for ever in a write queue: a handler that runs in that thread
never ran again). It tells the app to abort through the event loop's thread-safe call.

:class:`ExitWatchdog` is armed when the UI is told to go (a stop signal, its terminal lost) and
again when the app has returned. The clean path (the app exits, :meth:`LiveBridge.close` stops the
rig with the loop's own shutdown and closes the test's log as aborted, the interpreter ends)
normally finishes well within the budget; the watchdog's thread then dies with the process. If not:

1. until ``safe_by_s`` after arming, wait for the bridge to be shut down (rig safe, log closed);
2. if it is not, send an emergency stop through the supervisor's thread-safe command queue and
   wait a little for a safe state (the I/O node's own watchdog de-energises if commands stop);
3. leave ``os._exit(code)`` at ``budget_s`` after arming at the latest, or ``linger_s`` after the
   bridge was found shut down, whichever comes first.

The figures keep the whole exit within 5 s of the signal: the loop's shutdown ramps the largest
force (78 kN) to zero at 50 kN/s and de-energises in under 2.7 s.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

BUDGET_S = 4.5  # from arming to os._exit at the latest (the issue asks for an exit within 5 s)
SAFE_BY_S = 3.6  # the rig should be safe by then; else an emergency stop from this thread
LINGER_S = 1.0  # after the rig is safe and its log closed: this long for the interpreter to end
STOP_SIGNALS = ("SIGHUP", "SIGTERM", "SIGQUIT", "SIGINT")  # each stops the rig safely and ends the UI


class StopSignals:
    """Stop signals taken by a thread of their own (module docstring); ``on_signal("signal SIGHUP")``
    runs on that thread, or in the main thread for a signal that reached a thread started before."""

    def __init__(self, on_signal: Callable[[str], None], names: tuple[str, ...] = STOP_SIGNALS) -> None:
        self.on_signal = on_signal
        self.signals = {getattr(signal, n) for n in names if hasattr(signal, n)}
        self.received: list[str] = []
        self._thread: threading.Thread | None = None

    def install(self) -> None:
        """Block the signals here (and so in every thread started from now on) and start the waiter.
        Handlers are installed too: a thread started earlier may still be given one."""
        for sig in self.signals:
            signal.signal(sig, self._handler)
        signal.pthread_sigmask(signal.SIG_BLOCK, self.signals)
        self._thread = threading.Thread(target=self._main, name="rig-tui-signals", daemon=True)
        self._thread.start()

    def _handler(self, signum: int, frame: Any) -> None:
        self._got(signum)

    def _got(self, signum: int) -> None:
        name = signal.Signals(signum).name
        self.received.append(name)
        self.on_signal(f"signal {name}")

    def _main(self) -> None:
        while True:
            self._got(signal.sigwait(self.signals))


class ExitWatchdog:
    """A daemon thread that ends the process if a clean exit hangs (module docstring)."""

    def __init__(
        self,
        bridge_of: Callable[[], Any],
        *,
        budget_s: float = BUDGET_S,
        safe_by_s: float = SAFE_BY_S,
        linger_s: float = LINGER_S,
        exit_process: Callable[[int], None] = os._exit,
        report: Callable[[str], None] | None = None,
    ) -> None:
        self._bridge_of = bridge_of  # the app may swap bridges (backend change): ask at the time
        self.budget_s, self.safe_by_s, self.linger_s = budget_s, safe_by_s, linger_s
        self._exit = exit_process
        self._report = report or _to_stderr
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._rearm = threading.Event()
        self.reason = ""
        self.code = 0
        self.deadline = 0.0
        self.estop_sent = False

    @property
    def armed(self) -> bool:
        return self._thread is not None

    def arm(self, reason: str, code: int, budget_s: float | None = None) -> None:
        """Start counting (the first call's reason and code are kept; a later call may only shorten)."""
        now = time.monotonic()
        deadline = now + (self.budget_s if budget_s is None else budget_s)
        with self._lock:
            if self._thread is not None:
                if deadline < self.deadline:
                    self.deadline = deadline
                    self._rearm.set()
                return
            self.reason, self.code, self.deadline = reason, code, deadline
            self._safe_by = now + min(self.safe_by_s, self.deadline - now)
            self._thread = threading.Thread(target=self._main, name="rig-tui-exit-watchdog", daemon=True)
            self._thread.start()

    def _wait_until(self, t: float, done: Callable[[], bool]) -> bool:
        while True:
            if done():
                return True
            left = min(t, self.deadline) - time.monotonic()
            if left <= 0:
                return done()
            self._rearm.wait(min(left, 0.05))
            self._rearm.clear()

    def _main(self) -> None:
        if self._wait_until(self._safe_by, self._shut_down):
            self._wait_until(time.monotonic() + self.linger_s, lambda: False)  # the interpreter's turn to end
        else:
            self._make_safe()
        self._report(f"rig tui: {self.reason}: the process did not end cleanly in time; exiting now")
        self._exit(self.code)

    def _shut_down(self) -> bool:
        bridge = self._bridge_of()
        ev = getattr(bridge, "shut_down", None)
        return bool(ev is not None and ev.is_set())

    def _make_safe(self) -> None:
        """The clean shutdown did not finish: an emergency stop through the loop's command queue."""
        bridge = self._bridge_of()
        sup = getattr(bridge, "supervisor", None)
        if sup is None:  # watching a log: nothing to make safe here
            return
        try:
            if not sup.state.safe:
                sup.operator.estop()
                self.estop_sent = True
        except Exception as exc:  # noqa: BLE001 - the loop may be what hangs; the node's watchdog remains
            self._report(f"rig tui: emergency stop from the exit watchdog failed: {exc!r}")
        self._wait_until(self.deadline, lambda: sup.state.safe)


def _to_stderr(text: str) -> None:
    try:
        print(text, file=sys.__stderr__, flush=True)
    except (OSError, ValueError, AttributeError):
        pass  # the terminal is what went away
