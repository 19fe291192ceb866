"""The recorder: reads the loop's sample and event rings and writes each test's HDF5 log.

It runs in a process of its own (rig.recorder.main), or on a thread when the loop does, and talks
to the front end only through the channel set's ``recorder`` command channel (rig.recorder.client
is the other end). No HDF5 call is made in the loop's process, so a disk that stalls can never
make a cycle late.

Requests (JSON payloads) and what the recorder does:

  open   {path, info_file, has_truth, overwrite,       create the log (its provenance and logging settings
          from_row, from_event, time_offset_s}         in ``info_file``, JSON, removed once read); rows
                                                       from ``from_row`` and events from ``from_event``
                                                       on go into it (those read before the open were
                                                       kept), decimated per segment's acquisition rate,
                                                       times less time_offset_s (null: the first row's)
  note   {kind, message, data}                         an event of the front end's own, at the latest row
  close  {status, reason, result, through_rows,        read the rings up to the counts the front end had
          through_events}                              read, write the result event, close the log
  shutdown {}                                          close an open log as aborted and end

Unsolicited replies (id 0, not accepted) tell the front end the log was lost: a write failed, or a
paced loop overwrote rows the recorder had not read (it fell behind: that is a lost log, never a
silent gap). In lockstep the recorder's slot is a blocking reader, so the loop waits for it.

If the front end goes silent (killed) the recorder reads on until the loop has stopped the rig
(its samples writer closed or silent), closes the log as aborted with the reason, and ends.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from pathlib import Path
from typing import Any

import can
import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS
from rig.errors import LogError, RigError
from rig.logs.bus_capture import FORMATS, BusCapture
from rig.logs.runinfo import RunInfo
from rig.logs.settings import LoggingSettings
from rig.logs.writer import LogWriter
from rig.stream import Event, SampleBlock
from rig.supervisor.channel_set import ChannelSet
from rig.supervisor.command_channel import CommandRequest, CommandServer
from rig.supervisor.frames import (
    FLAG_ERROR,
    FLAG_EXTENDED,
    FLAG_REMOTE,
    FLAG_RX,
    FR_DATA,
    FR_DLC,
    FR_FLAGS,
    FR_ID,
    FR_TIME,
)
from rig.supervisor.lifecycle import State
from rig.supervisor.loop_order import LoopOrderReader, OrderedRead

READER = "recorder"
NOTICE_ID = 0  # the id of an unsolicited reply: the log was lost
IDLE_S = 1e-3  # the recorder's sleep when nothing came
CLOSE_TIMEOUT_S = 30.0  # longest wait for the rows a close asks for (the loop is alive: they come)
FRONT_GONE_TAIL_S = 10.0  # after the front end is gone: longest wait for the loop's safe stop

I_TIME, I_STATE = CONTROL_INDEX["time"], CONTROL_INDEX["state"]
IN_PROCEDURE = (State.RUNNING.code, State.HOLDING.code)
N_CONTROL = len(CONTROL_CHANNELS)


def message_of(row: np.ndarray) -> can.Message:
    """A frames-ring row (rig.supervisor.frames) as the python-can message it was."""
    flags = int(row[FR_FLAGS])
    n = int(row[FR_DLC])
    return can.Message(
        timestamp=float(row[FR_TIME]),
        arbitration_id=int(row[FR_ID]),
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_error_frame=bool(flags & FLAG_ERROR),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_rx=bool(flags & FLAG_RX),
        dlc=n,
        data=bytes(int(b) for b in row[FR_DATA : FR_DATA + n]),
    )


class _OpenLog:
    """The log being written and the decimation state of its current segment."""

    def __init__(self, writer: LogWriter, rate_Hz: float) -> None:
        self.writer = writer
        self.rate_Hz = rate_Hz
        self.segment = -1
        self.seg_start = 0.0
        self.ratio = 1
        self.last_time = 0.0
        self.lost_notified = False
        self.capture: BusCapture | None = None  # the raw bus traffic beside the log ([logging] bus_capture)
        self.frames_lost = 0


class Recorder:
    """The recorder's loop over one channel set; :meth:`serve` until shutdown or the front end is gone."""

    def __init__(self, cs: ChannelSet, *, lockstep: bool, front_grace_s: float = 1.0) -> None:
        if cs.recorder is None:
            raise RigError("the channel set has no recorder channel")
        self.cs = cs
        self.lockstep = lockstep
        self.front_grace_s = front_grace_s
        self.server = CommandServer(cs.recorder)
        cs.heartbeats.join("recorder")
        # from the oldest held: the first log begins with the loop's first row, before this process ran
        self.samples = cs.samples.reader(READER, blocking=lockstep, start="oldest")
        self.events = cs.events.reader(READER, start="oldest")
        self.order = LoopOrderReader(self.samples, self.events)
        self.frames = cs.frames.reader(READER, start="next") if cs.frames is not None else None
        self.log: _OpenLog | None = None
        self.ended = False
        self._pending_close: tuple[CommandRequest, float] | None = None
        self._kept_rows: deque[tuple[int, np.ndarray]] = deque()  # read while no log was open
        self._kept_n = 0
        self._kept_events: deque[tuple[int, Event]] = deque(maxlen=cs.events.ring.capacity)
        self._front_gone_at: float | None = None

    # -- the loop ------------------------------------------------------------------------------------
    def serve(self) -> None:
        try:
            while not self.ended:
                self.cs.heartbeats.beat("recorder")
                for req in self.server.drain():
                    self._request(req)
                moved = self._read()
                if self._pending_close is not None:
                    self._try_close()
                self._watch_front()
                if not moved:
                    self.samples.stamp()
                    time.sleep(IDLE_S)
        finally:
            self._finish()

    def _finish(self) -> None:
        if self.log is not None:
            self._close_log("aborted", "the recorder ended with the log open")
        try:
            self.cs.heartbeats.leave("recorder")
        except (RigError, OSError, ValueError):
            pass
        self.samples.close()
        self.server.close()

    # -- rings -> log --------------------------------------------------------------------------------
    def _read(self) -> bool:
        got = self.order.read()
        if got.rows_lost and self.log is not None:
            self._lost(
                f"log lost (the recorder fell behind: {got.rows_lost} rows were overwritten before it read them)"
            )
        if self.log is None:  # kept a while: the next log may begin before its open arrived
            self._keep(got)
        else:
            self._dispatch(got)
        return got.moved or self._read_frames()

    def _read_frames(self) -> bool:
        """The bus's frames to the open log's capture (dropped when there is none)."""
        if self.frames is None:
            return False
        log = self.log
        if log is None or log.capture is None:
            return self.frames.drop() > 0
        rows, lost = self.frames.read()
        log.frames_lost += lost
        for row in rows:
            log.capture.on_message_received(message_of(row))
        return bool(rows.shape[0] > 0)

    def _dispatch(self, got: OrderedRead) -> None:
        """Rows and events into the open log in the loop's order (an event after the rows before it)."""
        for item in got:
            if isinstance(item, Event):
                self._event(item)
            else:
                self._rows(item)

    def _keep(self, got: OrderedRead) -> None:
        rows = got.rows
        if rows.shape[0]:
            self._kept_rows.append((got.first, rows))
            self._kept_n += rows.shape[0]
            while self._kept_n - self._kept_rows[0][1].shape[0] >= self.samples.ring.capacity:
                self._kept_n -= self._kept_rows.popleft()[1].shape[0]
        for i, ev in enumerate(got.events):
            self._kept_events.append((got.first_event + i, ev))

    def _replay_kept(self, from_row: int, from_event: int) -> None:
        """What a new log owns of what was read before its open: rows from ``from_row`` on, events
        from ``from_event`` on (the counts of what the front end had delivered when it asked)."""
        events = [ev for k, ev in self._kept_events if k >= from_event]
        blocks = [(f, r) for f, r in self._kept_rows if f + r.shape[0] > from_row]
        if blocks:
            start = max(from_row, blocks[0][0])
            rows = np.vstack([r for _, r in blocks])[start - blocks[0][0] :]
        else:
            start, rows = 0, np.empty((0, self.samples.ring.width))
        self._dispatch(OrderedRead(events, rows, start, from_event, 0, 0))
        self._kept_rows.clear()
        self._kept_events.clear()
        self._kept_n = 0

    def _rows(self, rows: np.ndarray) -> None:
        log = self.log
        if log is None or rows.shape[0] == 0:
            return
        control = rows[:, :N_CONTROL]
        t = control[:, I_TIME]
        if log.ratio > 1 and log.segment >= 0:
            inside = np.isin(control[:, I_STATE], IN_PROCEDURE)
            k = (t - log.seg_start) * log.rate_Hz / log.ratio
            keep = ~inside | (np.abs(k - np.round(k)) < 1e-6)
            rows, control = rows[keep], control[keep]
        truth = rows[:, N_CONTROL:].copy() if rows.shape[1] > N_CONTROL else None
        log.writer.submit(SampleBlock(control.copy(), truth))
        log.last_time = max(log.last_time, float(t[-1]))
        self._check_writer()

    def _event(self, ev: Event) -> None:
        log = self.log
        if log is None:
            return
        if ev.kind == "segment":
            data = ev.data or {}
            log.segment = int(data.get("index", log.segment + 1))
            log.seg_start = ev.time_s
            rate = data.get("acquisition_rate_Hz")
            log.ratio = 1
            if isinstance(rate, (int, float)) and not isinstance(rate, bool) and math.isfinite(rate) and rate > 0:
                log.ratio = max(1, int(round(log.rate_Hz / float(rate))))
        log.last_time = max(log.last_time, ev.time_s)  # a note after it never goes back in time
        log.writer.submit(ev)
        self._check_writer()

    def _check_writer(self) -> None:
        log = self.log
        if log is not None and log.writer.failure is not None and not log.lost_notified:
            self._lost(log.writer.failure)

    def _lost(self, reason: str) -> None:
        log = self.log
        if log is None or log.lost_notified:
            return
        log.lost_notified = True
        self.server.reply(NOTICE_ID, False, reason)

    # -- requests ------------------------------------------------------------------------------------
    def _request(self, req: CommandRequest) -> None:
        try:
            if req.command == "open":
                self._open(req.payload)
                self.server.reply(req.id, True, "opened")
            elif req.command == "note":
                self._note(req.payload)
                self.server.reply(req.id, True, "noted")
            elif req.command == "close":
                self._pending_close = (req, time.monotonic())
                self._try_close()
            elif req.command == "shutdown":
                self.ended = True
                self.server.reply(req.id, True, "ending")
            else:
                self.server.reply(req.id, False, f"recorder: unknown request {req.command!r}")
        except (RigError, OSError, ValueError, TypeError, KeyError) as exc:
            self.server.reply(req.id, False, f"{type(exc).__name__}: {exc}")

    def _open(self, p: dict[str, Any]) -> None:
        if self.log is not None:
            raise LogError(f"{p.get('path')}: the recorder already writes {self.log.writer.path}")
        info_file = Path(str(p["info_file"]))
        try:
            spec = json.loads(info_file.read_text(encoding="utf-8"))
        finally:
            info_file.unlink(missing_ok=True)
        info = RunInfo(**dict(spec["info"]))
        settings = LoggingSettings(**dict(spec.get("settings") or {}))
        writer = LogWriter(
            Path(str(p["path"])),
            info,
            channels=CONTROL_CHANNELS,
            truth_channels=TRUTH_CHANNELS if p.get("has_truth") else None,
            settings=settings,
            overwrite=bool(p.get("overwrite", False)),
            time_offset_s=None if (offset := p.get("time_offset_s", 0.0)) is None else float(offset),
        )
        writer.start()
        self.log = _OpenLog(writer, float(info.rate_Hz))
        if settings.bus_capture in FORMATS and self.frames is not None:
            try:
                self.log.capture = BusCapture.for_log(writer.path, settings.bus_capture)
            except LogError as exc:
                writer.submit(Event(0.0, "error", "", f"bus capture not written: {exc}", {}))
            if self.log.capture is not None:
                self.frames.drop()  # the capture begins with the log
        self._replay_kept(int(p.get("from_row", 1 << 62)), int(p.get("from_event", 1 << 62)))

    def _note(self, p: dict[str, Any]) -> None:
        log = self.log
        if log is None:
            return
        log.writer.submit(Event(log.last_time, str(p["kind"]), "", str(p["message"]), dict(p.get("data") or {})))

    def _try_close(self) -> None:
        assert self._pending_close is not None
        req, since = self._pending_close
        p = req.payload
        through_rows, through_events = int(p.get("through_rows", 0)), int(p.get("through_events", 0))
        caught_up = self.order.rows_read >= through_rows and self.order.events_released >= through_events
        waited = time.monotonic() - since
        if not caught_up and waited < CLOSE_TIMEOUT_S and not self._loop_gone():
            return
        self._pending_close = None
        log = self.log
        if log is None:
            self.server.reply(req.id, False, "recorder: no log is open")
            return
        if not caught_up:
            self._lost(
                f"log lost (rows up to {through_rows} and events up to {through_events} never reached the recorder)"
            )
        result = p.get("result")
        if isinstance(result, dict):
            log.writer.submit(
                Event(log.last_time, "result", "", str(result.get("message", "")), dict(result.get("data") or {}))
            )
        ok, message = self._close_log(str(p.get("status", "aborted")), str(p.get("reason", "")))
        self.server.reply(req.id, ok, message)

    def _close_log(self, status: str, reason: str) -> tuple[bool, str]:
        """Close the open log with ``status`` (failed when it was lost); (closed intact, message)."""
        log = self.log
        assert log is not None
        if log.capture is not None:
            self._read_frames()
            self._stop_capture(log)
        self.log = None
        writer = log.writer
        try:
            writer.close("failed" if writer.failure is not None else status, reason)
        except (LogError, OSError) as exc:
            return False, writer.failure or f"log lost ({exc})"
        if writer.failure is not None:
            if not log.lost_notified:
                self.server.reply(NOTICE_ID, False, writer.failure)
            return False, writer.failure
        return True, f"closed: {writer.rows_flushed} rows"

    def _stop_capture(self, log: _OpenLog) -> None:
        capture, log.capture = log.capture, None
        assert capture is not None
        try:
            capture.stop()
            error = ""
        except LogError as exc:
            error = f"; {exc}"
        lost = log.frames_lost + capture.dropped
        log.writer.submit(
            Event(
                log.last_time,
                "info",
                "",
                f"bus capture: {capture.written} frames written to {capture.path.name}"
                + (f", {lost} lost" if lost else "")
                + error,
                {"bus_capture": str(capture.path.name), "frames": capture.written, "frames_lost": lost},
            )
        )

    # -- the peers -------------------------------------------------------------------------------------
    def _loop_gone(self) -> bool:
        hb = self.cs.heartbeats
        return self.cs.samples.writer_closed or hb.left("loop") or not hb.alive("loop", max(self.front_grace_s, 1.0))

    def _watch_front(self) -> None:
        hb = self.cs.heartbeats
        if hb.left("front"):
            if self.log is None:
                self.ended = True  # the front end closed the supervisor
            return
        if hb.alive("front", self.front_grace_s):
            self._front_gone_at = None
            return
        now = time.monotonic()
        if self._front_gone_at is None:
            self._front_gone_at = now
        # read on until the loop has made the rig safe (it stops on its own when the front end is gone)
        if self.log is not None and not self._loop_gone() and now - self._front_gone_at < FRONT_GONE_TAIL_S:
            return
        if self.log is not None:
            self._close_log("aborted", "the front end is gone (no sign of life); the loop stopped the rig")
        self.ended = True


__all__ = ["NOTICE_ID", "READER", "Recorder"]
