"""The front end's handle on a supervisor's recorder: start it, open and close logs, hear of a loss.

    rec = recorder_for(sup)                      # one per supervisor, started on first use
    rec.open(path, info, settings, has_truth=True, on_lost=stop_the_rig)
    rec.note("operator", "SIGINT received", {})
    ok, message = rec.close("completed", reason, result_event, sup.read_counts())

The recorder runs as ``python -m rig.recorder.main`` when the loop has a process of its own (a
backend given by name), and on a thread of this process when the loop runs on one (a backend object,
as tests and tools give). Either way it reads the same shared rings and answers over the channel
set's recorder channel. A recorder that dies or goes silent is a lost log: ``on_lost`` is called
once (from the client's poll thread) and :attr:`lost` says why; the loop, which watches the
recorder's heartbeat during a recorded run, stops the rig too.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import tempfile
import threading
import time
import weakref
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import LogError, RigError, TransitionError
from rig.stream import Event
from rig.supervisor.child import end_child, start_child, stderr_lines
from rig.supervisor.command_channel import CommandReply
from rig.supervisor.heartbeats import silence_allowed_s
from rig.supervisor.shared import pid_alive

if TYPE_CHECKING:
    from rig.logs.runinfo import RunInfo
    from rig.logs.settings import LoggingSettings
    from rig.supervisor.frontend import Supervisor

START_TIMEOUT_S = 60.0  # the recorder's process: imports (numpy, h5py, the ring kernels)
REPLY_TIMEOUT_S = 60.0  # an open or a close (a close waits for the rows through the run's end)
POLL_S = 0.005
LOG_CLOSE_WAIT_S = 3.0  # a supervisor closing with a log open: how long its test's engine has to close it


class RecorderClient:
    """One supervisor's recorder and the requests sent to it."""

    def __init__(self, supervisor: Supervisor) -> None:
        cs = supervisor.channel_set
        if cs is None or cs.recorder is None:
            raise RigError("the supervisor is not open (no recorder channel)")
        self._sup_ref = weakref.ref(supervisor)
        self._cs = cs
        self._client = cs.recorder.client()
        self._client.on_notice = self._notice
        self._grace_s = silence_allowed_s(supervisor.settings.recorder_grace_s, supervisor.pacing)
        self._lockstep = supervisor.pacing == "lockstep"
        self._front_grace_s = silence_allowed_s(supervisor.settings.front_end_grace_s, supervisor.pacing)
        self._proc: subprocess.Popen[bytes] | None = None
        self._thread: threading.Thread | None = None
        self.thread_error: BaseException | None = None
        self._lost: str | None = None
        self._on_lost: Callable[[str], None] | None = None
        self._open = False
        self._dead = ""
        self._stop = threading.Event()
        self._poller: threading.Thread | None = None
        self._start(in_process=supervisor.loop_on_thread)

    # -- life ------------------------------------------------------------------------------------------
    def _start(self, in_process: bool) -> None:
        if in_process:
            from rig.recorder.core import Recorder

            recorder = Recorder(self._cs, lockstep=self._lockstep, front_grace_s=self._front_grace_s)
            self._thread = threading.Thread(
                target=self._thread_main, args=(recorder,), name="rig-recorder", daemon=True
            )
            self._thread.start()
        else:
            spec = {
                "channels": self._cs.description(),
                "lockstep": self._lockstep,
                "front_grace_s": self._front_grace_s,
            }
            self._proc = start_child("rig.recorder.main", spec)
            deadline = time.monotonic() + START_TIMEOUT_S
            hb = self._cs.heartbeats
            while hb.pid("recorder") != self._proc.pid:
                why = self._gone()
                if why:
                    raise LogError(f"the recorder did not start: {why}")
                if time.monotonic() > deadline:
                    self._proc.kill()
                    raise LogError(f"the recorder did not start within {START_TIMEOUT_S:g} s")
                time.sleep(POLL_S)
        self._poller = threading.Thread(target=self._poll_main, name="rig-recorder-poll", daemon=True)
        self._poller.start()

    def _thread_main(self, recorder: Any) -> None:
        try:
            recorder.serve()
        except BaseException as exc:  # noqa: BLE001 - said through lost and the next request's failure
            self.thread_error = exc

    @property
    def pid(self) -> int:
        """The recorder's process id (this process's when it runs on a thread)."""
        return self._proc.pid if self._proc is not None else os.getpid()

    def shutdown(self, timeout_s: float = 10.0, log_close_s: float = LOG_CLOSE_WAIT_S) -> None:
        """End the recorder. A log still open is first given ``log_close_s`` to be closed by whoever
        runs its test (the run engine, as its run ends); then the recorder closes it as aborted.
        Safe to call twice."""
        if self._stop.is_set():
            return
        deadline = time.monotonic() + log_close_s
        while self._open and not self._dead and time.monotonic() < deadline:
            time.sleep(POLL_S)
        try:
            if not self._dead:
                fut = self._client.send("shutdown", {})
                try:
                    fut.result(timeout_s)
                except (FutureTimeout, RigError):
                    pass
            deadline = time.monotonic() + timeout_s
            while not self._gone() and time.monotonic() < deadline:
                time.sleep(POLL_S)
        finally:
            self._stop.set()
            if self._proc is not None:
                end_child(self._proc)
            if self._thread is not None:
                self._thread.join(5.0)
            if self._poller is not None and self._poller is not threading.current_thread():
                self._poller.join(1.0)
            self._client.close()

    # -- the poll thread: replies, notices, liveness ---------------------------------------------------
    def _poll_main(self) -> None:
        while not self._stop.is_set():
            try:
                self._client.poll(POLL_S)
            except (RigError, OSError, ValueError):
                return  # the channel set went away: the supervisor is closed
            if not self._dead:
                why = self._gone()
                if why:
                    self._died(why)

    def _gone(self) -> str:
        if self._proc is not None:
            code = self._proc.poll()
            if code is not None:
                lines = stderr_lines(self._proc)[-2:]
                return f"the recorder process ended (exit {code})" + (f": {' '.join(lines)}" if lines else "")
        elif self._thread is not None and not self._thread.is_alive():
            return f"the recorder thread ended ({self.thread_error!r})"
        hb = self._cs.heartbeats
        pid = hb.pid("recorder")
        if pid > 0 and not pid_alive(pid):
            return "the recorder process is gone"
        age = hb.age_s("recorder")
        if self._open and age > self._grace_s and not hb.left("recorder"):
            return f"the recorder is silent ({age:.1f} s without a heartbeat)"
        return ""

    def _died(self, why: str) -> None:
        self._dead = why
        self._client.fail_pending(LogError(why))
        if self._open:
            self._set_lost(f"log lost ({why})")

    def _notice(self, reply: CommandReply) -> None:
        if not reply.accepted and self._open:
            self._set_lost(reply.message)

    def _set_lost(self, reason: str) -> None:
        if self._lost is not None:
            return
        self._lost = reason
        cb = self._on_lost
        if cb is not None:
            cb(reason)

    # -- requests ----------------------------------------------------------------------------------------
    @property
    def lost(self) -> str | None:
        """None while the open log is intact; the reason ("log lost (...)") once it is not."""
        return self._lost

    def _request(self, command: str, payload: dict[str, Any], timeout_s: float = REPLY_TIMEOUT_S) -> str:
        if self._dead:
            raise LogError(f"the recorder is gone: {self._dead}")
        fut: Future[str] = self._client.send(command, payload)
        try:
            return fut.result(timeout_s)
        except FutureTimeout:
            raise LogError(f"the recorder did not answer {command!r} within {timeout_s:g} s") from None
        except TransitionError as exc:
            raise LogError(str(exc)) from exc

    def open(
        self,
        path: Path,
        info: RunInfo,
        settings: LoggingSettings,
        *,
        has_truth: bool,
        overwrite: bool = False,
        start: tuple[int, int] = (0, 0),
        on_lost: Callable[[str], None] | None = None,
        time_offset_s: float | None = 0.0,
    ) -> None:
        """Create the log at ``path``; the rows and events of the loop's rings from ``start`` =
        (rows, events) on go into it, their times less ``time_offset_s`` (rig.logs.writer.LogWriter;
        None: the first row's time). LogError if it cannot."""
        self._lost = None
        self._on_lost = on_lost
        # The provenance (configuration and procedure texts, up to rig.inputs.MAX_FILE_BYTES each) goes
        # in a private temporary file the recorder reads and removes, not through the request ring.
        fd, info_file = tempfile.mkstemp(prefix="rig-log-open-", suffix=".json")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump({"info": asdict(info), "settings": asdict(settings)}, f)
            payload = {
                "path": str(path),
                "info_file": info_file,
                "has_truth": has_truth,
                "overwrite": overwrite,
                "from_row": int(start[0]),
                "from_event": int(start[1]),
                "time_offset_s": time_offset_s,
            }
            self._request("open", payload)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(info_file)  # read by now (or never to be): the recorder removes it too
        self._open = True

    def note(self, kind: str, message: str, data: dict[str, Any]) -> None:
        """An event of the front end's own into the open log (not waited for)."""
        if self._dead or not self._open:
            return
        self._client.send("note", {"kind": kind, "message": message, "data": data})

    def close(self, status: str, reason: str, result: Event | None, through: tuple[int, int]) -> str:
        """Close the open log once the recorder has read ``through`` = (rows, events) of the rings,
        after writing ``result``; returns the recorder's message. LogError if the log was lost."""
        if not self._open:
            raise LogError("no log is open")
        payload: dict[str, Any] = {
            "status": status,
            "reason": reason,
            "through_rows": int(through[0]),
            "through_events": int(through[1]),
            "result": None if result is None else {"message": result.message, "data": result.data},
        }
        try:
            return self._request("close", payload)
        except LogError as exc:
            self._set_lost(self._lost or (str(exc) if str(exc).startswith("log lost") else f"log lost ({exc})"))
            raise
        finally:
            self._open = False
            self._on_lost = None


_CLIENTS: weakref.WeakKeyDictionary[Supervisor, RecorderClient] = weakref.WeakKeyDictionary()
_LOCK = threading.Lock()


def recorder_for(supervisor: Supervisor) -> RecorderClient:
    """The supervisor's recorder, started on first use and ended when the supervisor closes."""
    with _LOCK:
        if supervisor.channel_set is None:
            supervisor.open()
        client = _CLIENTS.get(supervisor)
        if client is None or client._stop.is_set() or client._dead:
            if client is not None:
                client.shutdown(1.0)
            client = RecorderClient(supervisor)
            _CLIENTS[supervisor] = client
            supervisor.add_closer(client.shutdown)
        return client


__all__ = ["RecorderClient", "recorder_for"]
