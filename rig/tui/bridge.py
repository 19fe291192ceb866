"""The only place the terminal UI meets the rig: a live supervisor, or a log being written elsewhere.

:class:`LiveBridge` owns a :class:`~rig.supervisor.Supervisor` running on its own thread. The UI
subscribes to the supervisor's stream with a bounded :class:`~rig.stream.Subscription` and drains
it on a textual timer (:meth:`LiveBridge.poll`), so publishing never waits for the UI: a slow UI
loses plot rows (counted, shown as dropped), never loop time, and events are never dropped.
Operator commands go to the supervisor's thread-safe queue; their futures are looked at on the
next poll, in the UI thread, so no callback ever runs UI code on the loop's thread. Closing the
bridge stops the rig safely (the supervisor's ``stop_thread``: ramp to zero, de-energise, or an
emergency stop if that takes too long) and closes the backend.

Every test a live bridge runs goes through the run engine (:mod:`rig.session`), as ``rig run``'s
do: one HDF5 log per test in ``log_dir``, closed at the run's end with the final status
(completed, stopped, tripped, aborted), also when the UI is closed mid-run (then 'aborted'); a
campaign's tests run one after another (arming each), until one does not complete or the operator
stops. The engine's thread waits for the runs; the UI thread only sends and reads.

On the in-process simulator (a backend that is not paced: lockstep) the supervisor's timing
limits only indicate (``Supervisor(timing_limits="indicate")``): paced to the wall clock on a
shared machine the loop is sometimes late by more than the ``loop_stall`` limit, but the simulated
plant does not advance while it is late, so nothing physical is at risk. The message line says so
at start, and the setup screen for as long as it holds.

:class:`WatchBridge` reads a log that ``rig run`` is writing in another process (HDF5 SWMR live
reading through :mod:`rig.logs`). It cannot command that run: every command is refused with a
message saying so, and closing it leaves the run alone.
"""

from __future__ import annotations

import math
import os
import sys
import threading
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.backend import Backend, make_backend
from rig.channels import CONTROL_INDEX
from rig.config import RigConfig, parse_config
from rig.errors import LogError, RigError, TransitionError
from rig.session.engine import CampaignRun, RunEngine
from rig.session.listener import RunListener
from rig.session.results import TestResult, result_line
from rig.stream import Event, SampleBlock
from rig.supervisor import Supervisor
from rig.supervisor.frontend import backend_kind
from rig.supervisor.lifecycle import OPERATOR_TRIGGERS, SAFE_STATES, Lifecycle, State
from rig.supervisor.limits import LimitChecker
from rig.supervisor.settings import SupervisorSettings, supervisor_settings
from rig.tui.feed import PLOTS, READOUTS, Feed
from rig.tui.queue import EMPTY_QUEUE, QueueView, RunQueue
from rig.tui.stepping import SteppedClock
from rig.tui.view import PlotData, RigView, limit_views

UI_QUEUE_BLOCKS = 256  # blocks the UI's subscription holds between two polls (50 rows each)
LOOP_SWITCH_INTERVAL_S = 2e-4  # GIL hand-over interval while the loop shares this process with the UI
LOG_CLOSE_TIMEOUT_S = 10.0  # closing the UI: wait this long for a test's log to be closed by its reader
SOURCE = "rig tui"  # names the UI in the logs' result events


@dataclass(frozen=True, slots=True)
class Message:
    """The outcome of an operator action, for the message line."""

    text: str
    ok: bool


class _BridgeListener(RunListener):
    """The engine's news for the UI thread: logs as they open, results as they end (read at the next poll)."""

    def __init__(self) -> None:
        self.logs: list[Path] = []
        self.started: deque[tuple[int, int, str, str]] = deque()  # (number, total, name, log) not yet shown
        self.finished: deque[tuple[TestResult, int]] = deque()

    def test_started(self, job: Any, total: int, log: str) -> None:
        if log:
            self.logs.append(Path(log))
            self.started.append((job.number, total, job.name, log))

    def test_finished(self, result: TestResult, total: int) -> None:
        if result.log is not None:
            self.finished.append((result, total))


def _accepted() -> Future[str]:
    f: Future[str] = Future()
    f.set_result("running")
    return f


def _refused(text: str) -> Future[str]:
    f: Future[str] = Future()
    f.set_exception(TransitionError(text))
    return f


def _plots(feed: Feed) -> tuple[PlotData, ...]:
    w = feed.window()
    out = []
    for p in PLOTS:
        ref = w[CONTROL_INDEX[p.reference]] * p.scale if p.reference else None
        out.append(PlotData(p, w[CONTROL_INDEX[p.channel]] * p.scale, ref))
    return tuple(out)


def _readouts(feed: Feed) -> tuple[tuple[str, str, str], ...]:
    return tuple((r.label, r.text(feed.value(r.channel)), "" if r.unit == "on/off" else r.unit) for r in READOUTS)


def _segment_text(feed: Feed, queue: RunQueue | None) -> str:
    s = feed.segment
    if s is None:
        return ""
    item = queue.current if queue is not None else None
    n = len(item.plan.segments) if item is not None else 0
    return f"{s.index + 1}/{n} {s.name} ({s.kind})" if n else f"{s.index + 1} {s.name} ({s.kind})"


class LiveBridge:
    """A supervisor on its own thread, seen and driven by the UI."""

    mode = "live"

    def __init__(
        self,
        config: RigConfig,
        backend: Backend | str,
        *,
        backend_name: str | None = None,
        realtime: bool | None = None,
        settings: SupervisorSettings | None = None,
        clock: SteppedClock | None = None,
        window_s: float = 5.0,
        ui_queue_blocks: int = UI_QUEUE_BLOCKS,
        log_dir: str | Path | None = None,
        operator: str = "",
        timing_limits: str | None = None,
    ) -> None:
        """``log_dir``: one HDF5 log per test there (``rig tui --out``); None: no logs (headless tests).
        ``operator``: recorded in the logs (default: the campaign's operator, else $USER).
        ``timing_limits``: the supervisor's (act | indicate); default: indicate on a backend that is
        not paced (the in-process simulator), act on every other."""
        self.config = config
        kind = backend_kind(backend) if isinstance(backend, str) else backend  # what it is, before it runs
        self.source = backend_name or kind.name
        self.clock = clock
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.operator = operator
        pacer_factory = None
        if clock is not None:  # the thread runs only the cycles granted (headless tests, frozen snapshots)
            if isinstance(backend, str):
                raise TypeError("a stepped clock drives a loop on a thread here: give a backend object")
            realtime, pacer_factory = True, clock.pacer
            settings = clock.settings(settings or supervisor_settings(config))
        if timing_limits is None:
            timing_limits = "act" if kind.paced else "indicate"
        self.supervisor = Supervisor(
            config,
            backend,
            realtime=realtime,
            settings=settings,
            pacer_factory=pacer_factory,
            timing_limits=timing_limits,
        )
        self.backend = self.supervisor.backend
        relaxed = self.supervisor.relaxed_limits
        self.timing_note = (
            f"sim: timing limits only indicate ({', '.join(relaxed)}); its plant waits for late cycles"
            if relaxed
            else ""
        )
        self._sub = self.supervisor.stream.subscribe("tui", maxsize=ui_queue_blocks)
        self.feed = Feed(self.supervisor.rate_Hz, window_s, paced=self.supervisor.realtime)
        self.queue: RunQueue | None = None
        self._pending: list[tuple[str, Future[str]]] = []
        self.messages: deque[Message] = deque(maxlen=50)
        self._news = _BridgeListener()
        self.engine = RunEngine(
            self.supervisor,
            config,
            out_dir=self.log_dir,
            operator=operator,
            backend_name=self.source,
            source=SOURCE,
            listener=self._news,
        )
        self._campaign: CampaignRun | None = None  # the tests the engine runs now, one after another
        self._started_shown = 0
        self._switch_interval: float | None = None
        self._view: RigView | None = None
        self._dirty = False
        self._loop_error_shown = False
        self.started = False
        self.closed = False
        self.shut_down = threading.Event()  # set when close() has finished: rig safe, logs closed

    @classmethod
    def create(cls, config: RigConfig, backend_name: str, **kw: Any) -> LiveBridge:
        """A bridge on the backend registered under ``backend_name`` (rig.backend.BACKENDS): its loop runs
        in a process of its own; with a stepped ``clock`` (headless tests) on a thread here."""
        if kw.get("clock") is not None:
            return cls(config, make_backend(backend_name, config), backend_name=backend_name, **kw)
        return cls(config, backend_name, backend_name=backend_name, **kw)

    # -- life ------------------------------------------------------------------------------------------
    def start(self) -> None:
        """Connect the backend and start the loop on its own thread."""
        if self.started:
            return
        self.started = True
        # The loop shares the GIL with the UI: hand it over quickly, so that neither waits the default
        # 5 ms for the other (a paced loop's lateness; a lockstep loop that never sleeps starving the UI).
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, LOOP_SWITCH_INTERVAL_S))
        self.supervisor.open()
        if self.timing_note:
            self.messages.append(Message(self.timing_note, True))

    def close(self, why: str = "") -> None:
        """Stop the rig safely and disconnect; safe to call twice. A test still running is stopped
        and its log closed as 'aborted', with the reason (``why``: e.g. "signal SIGHUP", in it)."""
        if self.closed:
            return
        self.closed = True
        campaign = self._campaign
        if campaign is not None and not campaign.done.is_set():
            if self.supervisor.state not in SAFE_STATES:
                what = f"{SOURCE} closed during the run" + (f" ({why})" if why else "")
                self.engine.interrupt(what, send=False)  # the shutdown stops it
            self.engine.stop_after_this()
        if self.clock is not None:
            self.clock.release()  # let a stepped loop run its safe stop to the end
        try:
            self.supervisor.close()  # stop_thread: stop ramp, de-energise (estop if too slow); then off
        finally:
            try:
                if campaign is not None:
                    campaign.wait(LOG_CLOSE_TIMEOUT_S)  # the engine closes the test's log at its run's end
            finally:
                self.supervisor.stream.unsubscribe(self._sub)
                if self._switch_interval is not None:
                    sys.setswitchinterval(self._switch_interval)
                self.shut_down.set()

    @property
    def setup_notes(self) -> tuple[str, ...]:
        """What the setup screen says about this bridge beside the file and backend."""
        logs = (
            f"logs: one HDF5 log per test in {self.log_dir}"
            if self.log_dir is not None
            else "logs: off (no log directory given)"
        )
        return (logs, self.timing_note) if self.timing_note else (logs,)

    @property
    def logs(self) -> tuple[Path, ...]:
        """The logs of the tests this bridge ran (or is running), in order."""
        return tuple(self._news.logs)

    @property
    def state(self) -> State:
        return self.supervisor.state

    @property
    def _campaign_running(self) -> bool:
        c = self._campaign
        return c is not None and not c.done.is_set() and len(c.jobs) > 1

    @property
    def safe(self) -> bool:
        return self.supervisor.state in SAFE_STATES

    @property
    def loop_error(self) -> BaseException | None:
        """What ended the loop thread on its own, if anything did (the rig was made safe first)."""
        return self.supervisor.thread_error

    # -- commands --------------------------------------------------------------------------------------
    def command(self, name: str) -> Future[str]:
        """Send an operator command (lifecycle.OPERATOR_TRIGGERS); the future says accepted or why not."""
        if name not in OPERATOR_TRIGGERS:
            return self._track(name, _refused(f"unknown command {name!r} (known: {', '.join(OPERATOR_TRIGGERS)})"))
        op = self.supervisor.operator
        if name in ("stop", "disarm", "estop"):
            self.engine.stop_after_this()  # the test running ends as the operator asked; no next one
        if name == "run":
            q = self.queue
            run = q.next_run(self.config) if q is not None else None
            if run is None or q is None:
                why = (
                    "every test of the queue has run (load the file again to repeat it)"
                    if q is not None
                    else "no procedure loaded (choose and check a file on the setup screen, key 3)"
                )
                return self._track(name, _refused(f"run refused: {why}"))
            if self.state is not State.ARMED:  # asked of the loop, a refusal would leave an empty log
                try:
                    Lifecycle(self.state).target("run")  # the lifecycle's words for why not
                    why = f"run refused in state {self.state.label}"
                except TransitionError as exc:
                    why = str(exc)
                return self._track(name, _refused(why))
            if self._campaign is not None and not self._campaign.done.is_set():
                return self._track(name, _refused("run refused: the queue's tests are running already"))
            return self._run(name, q)
        return self._track(name, getattr(op, name)())

    def _run(self, label: str, q: RunQueue) -> Future[str]:
        """Hand the queue's tests from the current one on to the run engine: the first runs now (armed),
        each next one is armed and run when the one before it completed."""
        jobs = q.jobs_from_cursor()
        self.engine.operator = self.operator or q.operator or os.environ.get("USER", "")
        try:
            self._campaign = self.engine.start_jobs(
                jobs,
                name=q.campaign or q.title,
                campaign=bool(q.campaign),
                source=q.source,
                resume=False,
                arm_first=False,  # the operator arms; the loop refuses a run in any other state
            )
        except (RigError, OSError) as exc:
            return self._track(label, _refused(f"run refused: the test's log cannot be written: {exc}"))
        first = self._campaign.first
        return self._track(label, first.pending.accepted if first is not None and first.pending else _accepted())

    def load(self, path: str | Path) -> RunQueue:
        """Load and check a procedure or campaign file (ProcedureError if refused); it becomes the queue."""
        if self.supervisor.state in (State.RUNNING, State.HOLDING, State.STOPPING) or self.feed.run_active:
            raise TransitionError(
                f"load refused in state {self.supervisor.state.label}: a test is running (stop it first)"
            )
        queue = RunQueue.load(path, self.config)
        self.queue = queue
        self._dirty = True
        return queue

    def _track(self, label: str, fut: Future[str]) -> Future[str]:
        self._dirty = True
        self._pending.append((label, fut))
        return fut

    def _collect(self) -> None:
        still = []
        for label, fut in self._pending:
            if not fut.done():
                still.append((label, fut))
                continue
            self._dirty = True
            exc = fut.exception()
            if exc is None:
                self.messages.append(Message(f"{label}: {fut.result()}", True))
            else:
                self.messages.append(Message(str(exc), False))
        self._pending = still

    # -- polling -----------------------------------------------------------------------------------------
    def poll(self) -> RigView:
        """Drain the stream, advance the campaign, return what to show. Call in the UI thread."""
        self.supervisor.flush()  # everything the loop has published so far, in its order
        self._collect()  # commands were answered before the events they caused
        err = self.supervisor.thread_error
        if err is not None and not self._loop_error_shown:
            self._loop_error_shown = self._dirty = True
            self.messages.append(Message(f"the control loop stopped (the rig was made safe): {err!r}", False))
        items = self._sub.get_all()
        feed = self.feed
        for item in items:
            if isinstance(item, SampleBlock):
                feed.add_rows(item.rows)
            else:
                feed.add_event(item)
                self._on_event(item)
        self._news_of_tests()
        if items or self._view is None or self._dirty:  # nothing new: the same view, nothing to redraw
            self._view, self._dirty = self.view(), False
        return self._view

    def _on_event(self, ev: Event) -> None:
        if ev.kind == "run_end":
            self.messages.append(Message(ev.message, ev.data.get("status") == "completed"))
        elif ev.kind == "run_start" and self._news.started:
            number, total, name, log = self._news.started.popleft()
            self.messages.append(Message(f"test {number}/{total} {name} started; log {log}", True))
        q = self.queue
        if q is None:
            return
        cur = q.current
        if ev.kind == "run_start" and cur is not None and ev.data.get("procedure") == cur.name:
            q.started()
        elif ev.kind == "run_end" and cur is not None and cur.status == "running":
            q.ended(str(ev.data.get("status", "")), str(ev.data.get("reason", "")))

    def _news_of_tests(self) -> None:
        """The engine's results, after the events that led to them (UI thread)."""
        while self._news.finished:
            result, total = self._news.finished.popleft()
            self._dirty = True
            self.messages.append(Message(result_line(result, total), result.ok))
        c = self._campaign
        if c is not None and c.done.is_set() and c.error is not None and not c.error_shown:
            c.error_shown = True
            self._dirty = True
            self.messages.append(Message(f"the run engine stopped: {c.error}", False))

    def view(self) -> RigView:
        feed = self.feed
        lim = self.supervisor.limits
        queue = self._queue_view()
        return RigView(
            mode=self.mode,
            source=self.source,
            state=feed.state,
            trip_state=feed.trip_state,
            trip_reason=feed.trip_reason,
            time_s=feed.time_s,
            readouts=_readouts(feed),
            plots=_plots(feed),
            events=tuple(feed.events),
            events_seen=feed.events_seen,
            event_lines=tuple(feed.lines),
            event_lines_version=feed.lines_version,
            limits=limit_views(lim.detectors, feed.state, feed.fired, lim.pending_cycles()),
            queue=queue,
            health=feed.health(),
            note="LOOP STOPPED"
            if self.supervisor.thread_error is not None
            else ("campaign running" if self._campaign_running else ""),
        )

    def _queue_view(self) -> QueueView:
        if self.queue is None:
            return EMPTY_QUEUE
        return self.queue.view(self.feed.run_running_s, _segment_text(self.feed, self.queue), self.feed.run_active)


class WatchBridge:
    """A log that another process is writing, read live; commands are refused, closing leaves the run."""

    mode = "watch"

    def __init__(self, path: str | Path, config: RigConfig | None = None, window_s: float = 5.0) -> None:
        from rig.logs import format as fmt
        from rig.logs import open_log

        self.path = Path(path)
        self.source = self.path.name
        self._fmt = fmt
        self.log = open_log(self.path)
        try:
            if config is None:
                text = self.log.run_info.config_text
                config = parse_config(text, f"{self.path}:provenance/config_text") if text else None
        except RigError:
            config = None
        if config is None:
            from rig.config import load_config

            config = load_config()
        self.config = config
        self._limits = LimitChecker.from_config(config)
        self.feed = Feed(self.log.rate_Hz, window_s)
        self._window_rows = int(window_s * self.log.rate_Hz)
        names = [c.name for c in self.log.channel_info]
        self._columns = [names.index(c) if c in names else -1 for c in CONTROL_INDEX]
        self._row = 0
        self._event = 0
        self.queue: RunQueue | None = None
        try:  # the procedure as the log stores it, checked again, gives the progress and time left
            text = self.log.run_info.procedure_text
            if text:
                self.queue = RunQueue.from_text(text, f"{self.path.name}:procedure_text", self.config)
        except (RigError, ValueError, OSError):
            self.queue = None  # a Python procedure, or text this version cannot read: no time left
        self.messages: deque[Message] = deque(maxlen=50)
        self._pending: list[tuple[str, Future[str]]] = []
        self._view: RigView | None = None
        self.started = False
        self.closed = False
        self.shut_down = threading.Event()  # set when close() has finished

    def start(self) -> None:
        self.started = True

    @property
    def setup_notes(self) -> tuple[str, ...]:
        return (f"watching {self.path}: read-only; its log is written by the process that runs the test",)

    def close(self, why: str = "") -> None:
        """Close the log file; the run that writes it goes on."""
        if not self.closed:
            self.closed = True
            try:
                self.log.close()
            finally:
                self.shut_down.set()

    @property
    def safe(self) -> bool:
        return True  # nothing here can leave the rig unsafe: the run is controlled elsewhere

    def command(self, name: str) -> Future[str]:
        where = (
            "the terminal running it"
            if name != "estop"
            else "the terminal running it (Ctrl-C there) or the rig's emergency stop button"
        )
        f = _refused(f"{name} refused: this UI only watches {self.path.name}; it cannot command that run. Use {where}.")
        self._pending.append((name, f))
        return f

    def load(self, path: str | Path) -> RunQueue:
        raise TransitionError("load refused: this UI only watches a log; run procedures with 'rig run' or 'rig tui'")

    def poll(self) -> RigView:
        fmt = self._fmt
        log = self.log
        seen = (self.feed.rows_seen, self.feed.events_seen)
        try:
            n = log.refresh()
            if n > self._row:
                lo = max(self._row, n - self._window_rows)
                block = log.file[fmt.CONTROL_GROUP][fmt.DATA][lo:n]
                self.feed.add_rows(self._reorder(block))
                self._row = n
            ds = log.file[fmt.EVENTS]
            m = ds.shape[0]
            if m > self._event:
                for rec in ds[self._event : m]:
                    if not rec["kind"]:
                        break  # a row an interrupted write left as fill
                    ev = fmt.decode_event(rec)
                    self.feed.add_event(ev)
                    self._event += 1
                    if self.queue is not None and self.queue.current is not None:
                        if ev.kind == "run_start":
                            self.queue.started()
                        elif ev.kind == "run_end":
                            self.queue.ended(str(ev.data.get("status", "")), str(ev.data.get("reason", "")))
                    if ev.kind == "run_end":
                        self.messages.append(Message(f"watched {ev.message}", ev.data.get("status") == "completed"))
        except (OSError, KeyError, LogError) as exc:
            self.messages.append(Message(f"{self.path}: cannot read the log: {exc}", False))
        for label, fut in self._pending:
            self.messages.append(Message(str(fut.exception()) if fut.exception() else label, False))
        self._pending = []
        if self._view is None or seen != (self.feed.rows_seen, self.feed.events_seen):
            self._view = self.view()
        return self._view

    def _reorder(self, block: np.ndarray) -> np.ndarray:
        """Log columns into the CONTROL_CHANNELS order the feed uses (NaN for a channel the log lacks)."""
        out = np.full((block.shape[0], len(self._columns)), math.nan)
        for i, c in enumerate(self._columns):
            if c >= 0:
                out[:, i] = block[:, c]
        return out

    def view(self) -> RigView:
        feed = self.feed
        status = self.log.status
        note = f"log {status}" + (f": {self.log.reason}" if self.log.reason else "")
        seg = _segment_text(feed, self.queue)
        if self.queue is not None:
            queue = self.queue.view(feed.run_running_s, seg, feed.run_active)
        else:
            name = feed.run_name or self.log.run_info.test_name
            title = f"watching {name}" if name else "watching"
            queue = QueueView(title, (), -1, seg if feed.run_active else "", math.nan, math.nan, math.nan)
        return RigView(
            mode=self.mode,
            source=self.source,
            state=feed.state,
            trip_state=feed.trip_state,
            trip_reason=feed.trip_reason,
            time_s=feed.time_s,
            readouts=_readouts(feed),
            plots=_plots(feed),
            events=tuple(feed.events),
            events_seen=feed.events_seen,
            event_lines=tuple(feed.lines),
            event_lines_version=feed.lines_version,
            limits=limit_views(self._limits.detectors, feed.state, feed.fired, None),
            queue=queue,
            health=feed.health(),
            note=note,
        )


Bridge = LiveBridge | WatchBridge
