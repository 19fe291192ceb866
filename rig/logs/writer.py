"""The log writer: a background thread that drains the stream into an HDF5 file.

The control loop only hands over references (:meth:`LogWriter.submit`, or a
:class:`rig.stream.Subscription` the thread polls); it never waits on disk. The queue is
bounded: a block that does not fit is dropped, counted, and recorded as an ``overflow`` event,
never a silent gap. The thread flushes at least every ``flush_interval_s``, in SWMR mode, so
other processes can read the log live and a crash loses at most that last interval.

Each log has its own time base: ``time_offset_s`` (the clock's reading at the log's time 0, e.g. where
a campaign's loop clock stood when the test began) is subtracted from the time column and from every
event time, and kept as the root attribute ``time_offset_s``.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from rig.channels import CONTROL_CHANNELS, Channel
from rig.errors import LogError
from rig.logs import format as fmt
from rig.logs.chunks import ChunkAppender
from rig.logs.integrity import combined_digest, metadata_digests, parts_text
from rig.logs.layout import create_log_file, utc_now
from rig.logs.runinfo import RunInfo
from rig.logs.settings import LoggingSettings
from rig.stream import Event, Item, SampleBlock, Subscription


class _Inbox:
    """Bounded hand-over from the loop: O(1), never blocks; sample blocks beyond the bound are counted."""

    def __init__(self, max_blocks: int) -> None:
        self.max_blocks = max_blocks
        self._items: deque[Item] = deque()
        self._blocks = 0
        self._lock = threading.Lock()
        self.dropped_blocks = 0
        self.dropped_rows = 0

    def put(self, item: Item) -> bool:
        with self._lock:
            if isinstance(item, SampleBlock):
                if self._blocks >= self.max_blocks:
                    self.dropped_blocks += 1
                    self.dropped_rows += item.rows.shape[0]
                    return False
                self._blocks += 1
            self._items.append(item)  # events are never dropped: they are few and they matter
            return True

    def take(self) -> list[Item]:
        with self._lock:
            items = list(self._items)
            self._items.clear()
            self._blocks = 0
            return items

    def __len__(self) -> int:
        return len(self._items)


def lost_reason(exc: BaseException) -> str:
    """The reason a failed log is closed with: "log lost (No space left on device: <what HDF5 did>)"."""
    errno = getattr(exc, "errno", None)
    text = str(getattr(exc, "strerror", None) or exc) or type(exc).__name__
    what = re.split(r" \(|\n", text, maxsplit=1)[0].strip()
    said = re.search(r"error message = '([^']*)'", text)
    cause = said[1] if said else (os.strerror(errno) if isinstance(errno, int) and errno > 0 else type(exc).__name__)
    detail = cause if not what or what == cause else f"{cause}: {what}"
    return f"{fmt.LOST_PREFIX} ({detail[:400]})"


class LogWriter:
    """Writes one run's log. Create, :meth:`start`, feed, :meth:`close` with the final status.

    ``on_flush(rows)`` is called in the writer thread after each flush with the number of rows
    then on disk (for progress displays and tests); keep it quick.

    A write that fails (disk full, I/O error) ends the writer at once: from then on :meth:`submit`
    refuses every item, :attr:`failure` holds the reason ("log lost (...)"), ``on_error(reason)``
    is called once in the writer thread (the caller stops the rig from there), and the file is
    stamped with status "failed", that reason and the metadata checksums if it still can be, then
    left as its SWMR session ended (see :meth:`_finish_file`). If even the stamp cannot reach the
    disk, the file keeps status "running" and no checksum: no reader calls it complete either way.
    :meth:`close` with status "failed" acknowledges such a loss; any other status raises LogError.

    ``time_offset_s`` is subtracted from the time column and from event times, so the log's time is
    the run's own (docs/log-format.md, "Time base"); None takes it from the first sample row, so the
    log starts at t = 0 (events that come before that row wait for it, and keep their order).
    """

    def __init__(
        self,
        path: str | Path,
        info: RunInfo,
        *,
        channels: Sequence[Channel] = CONTROL_CHANNELS,
        truth_channels: Sequence[Channel] | None = None,
        settings: LoggingSettings | None = None,
        overwrite: bool = False,
        on_flush: Callable[[int], None] | None = None,
        on_error: Callable[[str], None] | None = None,
        time_offset_s: float | None = 0.0,
    ) -> None:
        self.path = Path(path)
        self.info = info
        self.settings = settings or LoggingSettings()
        self.channels = tuple(channels)
        self.truth_channels = tuple(truth_channels) if truth_channels else None
        self._on_flush = on_flush
        self._on_error = on_error
        self._failure: str | None = None
        self._file_open = True
        if time_offset_s is not None and not math.isfinite(time_offset_s):
            raise LogError(f"{self.path}: time_offset_s = {time_offset_s!r}: must be a finite number of seconds")
        self._offset: float | None = None if time_offset_s is None else float(time_offset_s)
        self._early: list[tuple[Event, float]] = []  # events before the first row, while the offset is unknown
        self._file = create_log_file(
            self.path, info, self.channels, self.truth_channels, self.settings, overwrite, time_offset_s=self._offset
        )
        # the provenance is written once, above: hashed now, so closing the log does not read it back
        self._known_digests = metadata_digests(self._file, only=(fmt.PROVENANCE,))
        handle = self._file.id.get_vfd_handle()  # taken now: after a failed flush HDF5 may crash on asking
        self._fd: int | None = handle if isinstance(handle, int) and handle >= 0 else None
        s = self.settings
        self._pool = (
            ThreadPoolExecutor(s.compress_threads, thread_name_prefix="log-compress")
            if s.compress_threads > 0
            else None
        )
        self._control = ChunkAppender(
            self._file[fmt.CONTROL_GROUP][fmt.DATA], s.compression, s.compression_level, self._pool, s.deflate_strategy
        )
        self._truth = (
            ChunkAppender(
                self._file[fmt.TRUTH_GROUP][fmt.DATA],
                s.compression,
                s.compression_level,
                self._pool,
                s.deflate_strategy,
            )
            if self.truth_channels
            else None
        )
        self._events_ds = self._file[fmt.EVENTS]
        self._status_ds = self._file[fmt.STATUS]
        self._pending_events: list[tuple] = []
        self._inbox = _Inbox(s.queue_blocks)
        self._reported_drops = 0
        self._subscription: Subscription | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False
        self._error: BaseException | None = None
        self._time_col = self._column(fmt.TIME_CHANNEL)
        self._last_time = math.nan
        self._last_state = ""
        self._nonmonotonic_reported = False
        self.rejected_blocks = 0
        self.rows_flushed = 0
        self.flushes = 0
        self._thread_cpu_s = 0.0

    # --- the loop's side: cheap and non-blocking ---------------------------------------------------------
    def submit(self, item: Item) -> bool:
        """Hand a SampleBlock or Event to the writer; False when the block was dropped (queue full).

        With a subscription attached, the item joins that queue, so the log keeps the order in
        which stream items and submitted items arrived.
        """
        if self._failure is not None:
            return False  # the log is lost: nothing more can be recorded
        sub = self._subscription
        if sub is not None:
            before = sub.dropped_blocks
            sub.put(item)
            return sub.dropped_blocks == before
        return self._inbox.put(item)

    def start(self, subscription: Subscription | None = None) -> None:
        """Start the writer thread; it drains :meth:`submit` and, if given, ``subscription``."""
        if self._thread is not None:
            raise LogError(f"{self.path}: writer already started")
        if self._closed:
            raise LogError(f"{self.path}: writer already closed")
        self._subscription = subscription
        self._thread = threading.Thread(target=self._run, name=f"log-writer {self.path.name}", daemon=True)
        self._thread.start()

    @property
    def queued(self) -> int:
        """Items waiting in the writer's own queue."""
        return len(self._inbox)

    @property
    def dropped_blocks(self) -> int:
        sub = self._subscription
        return self._inbox.dropped_blocks + (sub.dropped_blocks if sub else 0)

    @property
    def dropped_rows(self) -> int:
        sub = self._subscription
        return self._inbox.dropped_rows + (sub.dropped_rows if sub else 0)

    @property
    def rows_written(self) -> int:
        """Rows accepted by the writer thread so far (on disk or about to be)."""
        return self._control.rows

    @property
    def cpu_time_s(self) -> float:
        """CPU seconds the writer has used: its thread plus the compression threads."""
        return self._thread_cpu_s + self._control.pool_cpu_s + (self._truth.pool_cpu_s if self._truth else 0.0)

    @property
    def error(self) -> BaseException | None:
        """What stopped the writer thread, if anything did."""
        return self._error

    @property
    def failure(self) -> str | None:
        """None while every row reaches the disk; once a write failed, the reason: "log lost (...)"."""
        return self._failure

    # --- closing -----------------------------------------------------------------------------------------
    def close(self, status: str = "completed", reason: str = "") -> None:
        """Drain, flush, close, and stamp the final status (one of FINAL_STATUSES) with its reason and
        the metadata checksum.

        If the log was lost (see the class docstring) the file already says "failed" with the
        reason of the loss: closing it with status "failed" acknowledges that; any other status
        raises LogError, since the caller did not know the record is incomplete."""
        if status not in fmt.FINAL_STATUSES:
            raise LogError(f"{self.path}: final status {status!r}: expected one of {', '.join(fmt.FINAL_STATUSES)}")
        if self._closed:
            return
        self._closed = True
        if self._thread is None:  # never started: drain what was submitted in this thread
            self._thread = threading.Thread(target=self._run, name=f"log-writer {self.path.name}", daemon=True)
            self._stop.set()
            self._thread.start()
        self._stop.set()
        self._thread.join()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        if self._failure is None:
            self._finish_file(status, reason)
        if self._failure is not None and status != fmt.STATUS_FAILED:
            raise LogError(
                f"{self.path}: {self._failure}; rows up to the last flush are kept ({self.rows_flushed})"
            ) from self._error

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if not self._closed:
            self.close("completed" if exc_type is None else "aborted", "" if exc is None else repr(exc))

    # --- the writer thread -------------------------------------------------------------------------------
    def _run(self) -> None:
        s = self.settings
        cpu0 = time.thread_time()
        next_flush = time.monotonic() + s.flush_interval_s
        try:
            while True:
                stopping = self._stop.is_set()
                rows_before = self._control.rows
                self._consume(self._inbox.take())
                if self._subscription is not None:
                    self._consume(self._subscription.get_all(timeout=0))
                busy = self._control.rows - rows_before >= self._control.chunk_rows  # backlog: no nap
                self._note_drops()
                self._control.store(partial=False)
                if self._truth:
                    self._truth.store(partial=False)
                now = time.monotonic()
                if stopping or now >= next_flush:
                    self._flush(final=stopping)
                    next_flush = now + s.flush_interval_s
                self._thread_cpu_s = time.thread_time() - cpu0
                if stopping:
                    return
                if not busy:
                    self._stop.wait(min(s.poll_interval_s, max(0.0, next_flush - time.monotonic())))
        except BaseException as exc:  # noqa: BLE001 - the log is lost: said at once, raised by close()
            self._thread_cpu_s = time.thread_time() - cpu0
            self._fail(exc)

    def _fail(self, exc: BaseException) -> None:
        """A write failed: refuse everything from now, tell the caller, keep what the file can keep."""
        self._error = exc
        self._failure = lost_reason(exc)
        self._tell_error()
        self._finish_file(fmt.STATUS_FAILED, self._failure)

    def _tell_error(self) -> None:
        if self._on_error is not None:
            try:
                self._on_error(self._failure or "")
            except Exception:  # noqa: BLE001 - the caller's handler must not hide the loss itself
                pass

    def _finish_file(self, status: str, reason: str) -> None:
        """Stamp the final status and the metadata checksum, flush and close the file.

        Everything else was flushed before, so this rewrites the status record in place. If that
        fails, the record is written once more as "failed" (without a checksum); if nothing can
        reach the disk, the file keeps status "running" and no checksum. A failure here is a lost
        log like any other (:attr:`failure`).

        A lost log is not closed by HDF5 (see :meth:`_detach`): after a failed write HDF5 may have
        given the file more space than the disk did, and closing would record that end of file,
        which no reader then accepts ("truncated file"). Left as its writer's SWMR session ended,
        the file opens in SWMR-read mode with everything its last good write left."""
        if not self._file_open:
            return
        self._file_open = False
        try:
            self._stamp(status, reason, digest=True)
        except BaseException as exc:  # noqa: BLE001 - the log is lost; said through failure and close()
            self._lost(exc)
            with contextlib.suppress(BaseException):  # nothing reaches the disk: it still says running
                self._stamp(fmt.STATUS_FAILED, self._failure or "", digest=False)
        if self._failure is not None:
            self._detach()
        try:
            self._file.close()
        except BaseException as exc:  # noqa: BLE001
            self._lost(exc)
            self._detach()
            with contextlib.suppress(BaseException):
                self._file.close()

    def _lost(self, exc: BaseException) -> None:
        if self._failure is None:
            self._error = exc
            self._failure = lost_reason(exc)
            self._tell_error()

    def _detach(self) -> None:
        """Point the file's descriptor at the null device: nothing more reaches the log (it keeps what
        its last good write left), and HDF5's own clean-up of a file it failed to flush cannot fail
        again (HDF5 2.0 crashes the process when that clean-up fails, at the next garbage collection)."""
        fd = self._fd
        if fd is None:
            return
        with contextlib.suppress(OSError):
            null = os.open(os.devnull, os.O_RDWR)
            try:
                os.dup2(null, fd)
            finally:
                os.close(null)

    def _stamp(self, status: str, reason: str, *, digest: bool) -> None:
        rec = self._status_record(
            status=status,
            reason=reason,
            end_time_utc=utc_now(),
            writer_error=repr(self._error) if self._error else "",
        )
        if digest:
            parts = metadata_digests(self._file, rec, known=self._known_digests)
            rec[fmt.DIGEST_FIELD] = combined_digest(parts).encode("ascii")
            rec[fmt.PARTS_FIELD] = parts_text(parts).encode("ascii")
        self._status_ds[0] = rec[0]
        self._file.flush()

    def _flush(self, final: bool = False) -> None:
        if final and self._offset is None:  # no row came: the first event's time is the log's 0
            times = [e.time_s for e, _ in self._early if e.time_s is not None and math.isfinite(e.time_s)]
            self._set_offset(times[0] if times else 0.0)
        self._control.store(partial=True, compress_partial=final)
        if self._truth:
            self._truth.store(partial=True, compress_partial=final)
        if self._pending_events:
            n = self._events_ds.shape[0]
            records = np.array(self._pending_events, dtype=fmt.EVENT_DTYPE)
            self._events_ds.resize((n + len(records),))
            self._events_ds[n:] = records
            self._pending_events.clear()
        self.flushes += 1
        self._write_status()
        self._file.flush()
        self.rows_flushed = self._control.stored_rows
        if self._on_flush is not None:
            self._on_flush(self.rows_flushed)

    def _stored_rows(self) -> int:
        """Rows on disk in every rate group (after a failed write, the truth may hold fewer)."""
        return min(self._control.stored_rows, self._truth.stored_rows) if self._truth else self._control.stored_rows

    def _write_status(self, **values: Any) -> None:
        """Rewrite the one-row status table in place: the counters (status still running)."""
        self._status_ds[0] = self._status_record(**values)[0]

    def _status_record(self, **values: Any) -> np.ndarray:
        duration = self._last_time if math.isfinite(self._last_time) else 0.0
        return fmt.status_record(
            rows=self._stored_rows(),
            events=self._events_ds.shape[0],
            duration_s=duration,
            dropped_blocks=self.dropped_blocks,
            dropped_rows=self.dropped_rows,
            rejected_blocks=self.rejected_blocks,
            flushes=self.flushes,
            **values,
        )

    def _consume(self, items: list[Item]) -> None:
        for item in items:
            if isinstance(item, SampleBlock):
                self._add_block(item)
            elif isinstance(item, Event):
                if item.state:
                    self._last_state = item.state
                if self._offset is None:
                    self._early.append((item, self._last_time))
                else:
                    self._add_event(item, self._last_time)

    @property
    def time_offset_s(self) -> float | None:
        """What is subtracted from the time column and event times; None until the first row gives it."""
        return self._offset

    def _set_offset(self, offset_s: float) -> None:
        """The offset, now known: into the file's attribute, and the events that waited for it."""
        self._offset = offset_s
        self._file.attrs.modify("time_offset_s", offset_s)  # created at creation: allowed in SWMR mode
        early, self._early = self._early, []
        for item, last in early:
            self._add_event(item, last)

    def _add_event(self, item: Event, last_time_s: float) -> None:
        """One event into the table, its time in the log's time base (a missing time: the latest row's)."""
        offset = self._offset or 0.0
        if offset and item.time_s is not None and math.isfinite(item.time_s):
            item = replace(item, time_s=item.time_s - offset)
        try:
            self._pending_events.append(fmt.event_record(item, last_time_s))
        except Exception as exc:  # noqa: BLE001 - a bad event must not stop the log
            self._log_event("log", f"event of kind {item.kind!r} could not be stored: {exc!r}")

    def _add_block(self, block: SampleBlock) -> None:
        rows = np.asarray(block.rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(self.channels):
            self.rejected_blocks += 1
            self._log_event(
                "log",
                f"sample block of shape {rows.shape} rejected: expected (n, "
                f"{len(self.channels)}) for the channels of this log",
                shape=list(rows.shape),
            )
            return
        n = rows.shape[0]
        if n == 0:
            return
        if self._time_col is not None:
            if self._offset is None:
                first = float(rows[0, self._time_col])
                self._set_offset(first if math.isfinite(first) else 0.0)
            if self._offset:
                rows = rows.copy()  # the caller's block stays as it was
                rows[:, self._time_col] -= self._offset
            t = rows[:, self._time_col]
            backwards = (t[0] < self._last_time) or (n > 1 and bool(np.any(np.diff(t) < 0)))
            if backwards and not self._nonmonotonic_reported:
                self._nonmonotonic_reported = True
                self._log_event(
                    "log",
                    "time went backwards in the sample stream (reported once)",
                    previous_time_s=self._last_time,
                    block_first_time_s=float(t[0]),
                )
            self._last_time = float(t[-1])
        self._control.append(rows)
        if self._truth is not None:
            truth = block.truth
            width = len(self.truth_channels or ())
            if truth is None or np.shape(truth) != (n, width):
                truth = np.full((n, width), np.nan)
            self._truth.append(np.asarray(truth, dtype=np.float64))

    def _note_drops(self) -> None:
        inbox = self._inbox
        if inbox.dropped_blocks != self._reported_drops:
            new = inbox.dropped_blocks - self._reported_drops
            self._reported_drops = inbox.dropped_blocks
            self._log_event(
                "overflow",
                f"log writer queue full: {new} sample block(s) dropped "
                f"({inbox.dropped_rows} rows dropped in all); the log has a gap here",
                source="log writer queue",
                new_dropped_blocks=new,
                dropped_blocks=inbox.dropped_blocks,
                dropped_rows=inbox.dropped_rows,
            )

    def _log_event(self, kind: str, message: str, **data: Any) -> None:
        self._pending_events.append(fmt.event_record(Event(self._last_time, kind, self._last_state, message, data)))

    def _column(self, name: str) -> int | None:
        for i, c in enumerate(self.channels):
            if c.name == name:
                return i
        return None
