"""Raw CAN traffic of a run beside its log (``<log>.blf`` or ``<log>.asc``), readable by CAN tools.

:class:`BusCapture` is a ``can.Listener``: the CAN driver attaches it to its ``can.Notifier``
or calls ``on_message_received`` itself. Like the log writer it never waits on disk: messages
go into a bounded queue that a background thread writes with python-can's BLF or ASC writer;
messages beyond the bound are counted in ``dropped`` (report it as an event).
"""

from __future__ import annotations

import threading
from collections import deque
from pathlib import Path

import can

from rig.errors import LogError

FORMATS = ("blf", "asc")


def capture_path(log_path: str | Path, fmt: str) -> Path:
    """Where the raw bus traffic of ``log_path`` goes: the log's name with ``.blf`` or ``.asc`` added."""
    p = Path(log_path)
    return p.with_name(f"{p.name}.{fmt}")


class BusCapture(can.Listener):
    """Buffered, thread-written BLF or ASC capture of every message it receives."""

    def __init__(
        self, path: str | Path, fmt: str = "blf", max_messages: int = 200_000, interval_s: float = 0.2
    ) -> None:
        if fmt not in FORMATS:
            raise LogError(f"{path}: bus capture format {fmt!r}: expected one of {', '.join(FORMATS)}")
        self.path = Path(path)
        self.fmt = fmt
        try:
            self._writer: can.io.generic.MessageWriter = (
                can.BLFWriter(self.path) if fmt == "blf" else can.ASCWriter(self.path)
            )
        except OSError as exc:
            raise LogError(f"{self.path}: cannot create bus capture: {exc}") from exc
        self._queue: deque[can.Message] = deque()
        self._max = max_messages
        self._lock = threading.Lock()
        self._interval_s = interval_s
        self._stop = threading.Event()
        self.dropped = 0
        self.written = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"bus-capture {self.path.name}", daemon=True)
        self._thread.start()

    @classmethod
    def for_log(cls, log_path: str | Path, fmt: str = "blf") -> BusCapture:
        """A capture beside the log at ``log_path``."""
        return cls(capture_path(log_path, fmt), fmt)

    def on_message_received(self, msg: can.Message) -> None:
        with self._lock:
            if len(self._queue) >= self._max:
                self.dropped += 1
                return
            self._queue.append(msg)

    def _drain(self) -> None:
        with self._lock:
            batch = list(self._queue)
            self._queue.clear()
        for msg in batch:
            self._writer.on_message_received(msg)
        self.written += len(batch)

    def _run(self) -> None:
        try:
            while not self._stop.wait(self._interval_s):
                self._drain()
            self._drain()
        except BaseException as exc:  # noqa: BLE001 - reported by stop()
            self.error = exc

    def stop(self) -> None:
        """Write what is queued and close the file (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        self._thread.join()
        self._writer.stop()
        if self.error is not None:
            raise LogError(f"{self.path}: bus capture failed: {self.error!r}") from self.error
