"""The terminal the UI draws on, and what happens when it goes away.

When a terminal hangs up (an SSH session drops, a tmux pane or session is killed), the kernel
sends SIGHUP *and* SIGCONT to the session's leader, reads of the terminal return end-of-file and
writes fail with EIO. textual's Linux driver takes SIGCONT as "resumed after Ctrl+Z" and starts
its application mode again: a second output thread, whose first write fails and ends it silently,
so every later write waits in its bounded queue; once 30 are queued, the next write blocks the UI
thread for ever (a futex wait that SIGTERM cannot end). :class:`RigDriver` keeps that from
happening, at its cause:

- SIGCONT and SIGTSTP do nothing: the process runs the control loop, so the UI never stops it
  (Ctrl+Z) and never restarts its terminal mode behind the shutdown's back;
- output goes through :class:`TerminalOutput`, which never raises: the first failed write marks
  the terminal lost and every later one is dropped, so the output thread never dies and its
  queue never fills;
- :meth:`RigDriver.terminal_lost` also looks at the input side (a hung-up or closed terminal
  fails ``tcgetattr``), so a UI that draws nothing new still notices within one UI tick.
"""

from __future__ import annotations

import sys
import termios
import threading
from typing import IO, Any

from textual.drivers.linux_driver import LinuxDriver


class TerminalOutput:
    """The driver's output file: writes that fail (EIO, EPIPE, a closed file) mark it lost, never raise."""

    def __init__(self, file: IO[str]) -> None:
        self._file = file
        self.lost = threading.Event()
        self.reason = ""

    def _fail(self, exc: BaseException) -> None:
        if not self.lost.is_set():
            self.reason = f"terminal output failed: {exc!r}"
            self.lost.set()

    def write(self, text: str) -> int:
        if self.lost.is_set():
            return len(text)
        try:
            return self._file.write(text)
        except (OSError, ValueError) as exc:  # ValueError: the file was closed
            self._fail(exc)
            return len(text)

    def flush(self) -> None:
        if self.lost.is_set():
            return
        try:
            self._file.flush()
        except (OSError, ValueError) as exc:
            self._fail(exc)

    def fileno(self) -> int:
        return self._file.fileno()

    def isatty(self) -> bool:
        try:
            return self._file.isatty()
        except (OSError, ValueError):
            return False


def terminal_gone(fd: int) -> str:
    """Why the terminal on ``fd`` is gone ('' if it is there): hung up or closed fails tcgetattr."""
    try:
        termios.tcgetattr(fd)
    except termios.error as exc:
        return f"terminal input gone: {exc.args[-1] if exc.args else exc}"
    except (OSError, ValueError) as exc:
        return f"terminal input gone: {exc}"
    return ""


class RigDriver(LinuxDriver):
    """textual's Linux driver, made safe for a process that runs the control loop (module docstring)."""

    def __init__(self, app: Any, **kw: Any) -> None:
        super().__init__(app, **kw)
        self.output = TerminalOutput(self._file if self._file is not None else sys.stderr)
        self._file = self.output  # type: ignore[assignment]  # the output thread writes here
        self._input_was_tty = self.input_tty

    def _sigtstp_application(self, *_: Any) -> None:
        """Never stop this process from its terminal: the control loop runs in it."""

    def _sigcont_application(self, *_: Any) -> None:
        """Never restart the terminal mode on SIGCONT: a hang-up sends it too (module docstring)."""

    def terminal_lost(self) -> str:
        """Why the terminal is gone ('' while it is there): output failed, or input hung up or closed."""
        if self.output.lost.is_set():
            return self.output.reason
        if self._input_was_tty:
            return terminal_gone(self.fileno)
        return ""
