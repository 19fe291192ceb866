"""The Supervisor: the front end of a control loop that runs in its own process.

    sup = Supervisor(config, "sim")              # the loop in a child process (backends by name)
    result = sup.run(procedure)                  # arm, run, stop safely; its RunResult
    sup.operator.stop(); sup.close()

``Supervisor(config, "sim" | "can" | ...)`` starts ``python -m rig.supervisor.loop_main`` and talks to
it only through shared memory (rig.supervisor.channel_set): operator commands and their replies, the
procedure's setpoints streamed ahead, the rows and events the loop publishes, heartbeats both ways
and the loop's status. A backend given as an object (a test's, a tool's) cannot cross a process
boundary: its loop runs on a thread of this process, over the same channel set and the same code.

A pump thread here reads the rings into an in-process :class:`~rig.stream.Stream` (the terminal UI,
progress and the run engine subscribe to it), fills the setpoint ring from the running procedure,
resolves the futures of commands, beats the front end's heartbeat and watches the loop's: a loop
that dies is noticed, said, and its run ended as an error (on hardware the I/O node's watchdog has
dropped the solenoid). The loop in turn stops the rig safely on its own when this front end goes
silent. Nothing here needs a ``__main__`` guard: the child is a fresh interpreter running our module.
"""

from __future__ import annotations

import math
import subprocess
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import Future
from dataclasses import dataclass, field
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.backend import Backend, backend_names
from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.errors import BackendError, ProcedureError, RigError, TransitionError
from rig.procedure.protocol import Segment, SegmentResult, Setpoint
from rig.stream import Event, SampleBlock, Stream
from rig.supervisor.channel_set import ChannelSet, ChannelSetSpec
from rig.supervisor.child import end_child, start_child, stderr_lines
from rig.supervisor.heartbeats import silence_allowed_s
from rig.supervisor.hold_taper import TaperLimits
from rig.supervisor.lifecycle import OPERATOR_TRIGGERS, SAFE_STATES, State
from rig.supervisor.limits import DetectorSpec, Firing
from rig.supervisor.loop_order import LoopOrderReader
from rig.supervisor.outputs import SP_WIDTH
from rig.supervisor.pacing import Pacer, PacerStats
from rig.supervisor.rings import SetpointWriter
from rig.supervisor.runs import RunResult
from rig.supervisor.setpoint_stream import SegmentInfo, SetpointStream
from rig.supervisor.settings import SupervisorSettings, supervisor_settings
from rig.supervisor.shared import remove_stale_segments
from rig.supervisor.status import (
    ST_CYCLE,
    ST_MAX_COMPUTE,
    ST_MAX_LATE,
    ST_MAX_PERIOD,
    ST_OVERRUNS,
    ST_PACER_CYCLES,
    ST_RUN,
    ST_RUN_ACTIVE,
    ST_SKIPPED,
    ST_STATE,
    ST_TIME,
    ST_XC,
    STATUS_FIELDS,
    status_width,
)

if TYPE_CHECKING:
    from rig.config import RigConfig

# Requests a front end (not an operator's button) sends the loop besides the operator's triggers.
FRONT_END_REQUESTS: tuple[str, ...] = (
    "start_run",
    "segment",
    "procedure_error",
    "step",
    "inject",
    "shutdown",
    "close",
    "free",
)
PUMP_S = 1e-3  # the pump's period when nothing came, for PUMP_FAST_S after something did
PUMP_FAST_S = 0.1
PUMP_IDLE_S = 0.02  # then this (a command sent wakes it at once): an idle front end costs next to no CPU
OPEN_TIMEOUT_S = 60.0  # the loop process's start: imports and compiled code loading
CLOSE_TIMEOUT_S = 30.0  # the loop's safe stop and exit
SAMPLE_READER = "front"
LOOP_CANNOT_START = 2  # the loop process's exit status when its spec or backend could not be used


@dataclass
class _Run:
    """A run this front end started: its stream, what the loop said of it, and who waits for it."""

    name: str
    procedure: Any
    accepted: Future[str]
    drive: bool
    stream: SetpointStream | None = None
    number: int = 0
    start_event: Event | None = None
    end_event: Event | None = None
    events: list[Event] = field(default_factory=list)
    limits: list[Firing] = field(default_factory=list)
    done: threading.Event = field(default_factory=threading.Event)
    error: BaseException | None = None
    result: RunResult | None = None


class PendingRun:
    """A run handed to the loop: ``accepted`` is the loop's answer, ``wait()`` its result."""

    def __init__(self, supervisor: Supervisor, run: _Run) -> None:
        self._sup = supervisor
        self._run = run

    @property
    def accepted(self) -> Future[str]:
        return self._run.accepted

    @property
    def done(self) -> threading.Event:
        return self._run.done

    def wait(self, poll_s: float = 0.05) -> RunResult:
        """The run's result once it ended (TransitionError if it was refused; ProcedureError, with the
        rig stopped safely, if the procedure failed). If the loop went away during the run, the run
        ends with status "error" and the reason it went (RigError if it went before it accepted the
        run); a run the loop ended before it went keeps its own result, whichever thread saw the
        loop go first."""
        run = self._run
        while not run.done.wait(poll_s):
            try:
                self._sup._check_alive()
            except RigError:
                if not run.done.is_set():  # the loop ended the run before it went: its own result
                    raise
        if run.error is not None:
            raise run.error
        assert run.result is not None
        result = run.result
        failure = self._sup._failure_of(run)
        if failure is not None:
            raise failure
        if result.status == "error" and result.error is not None:
            raise ProcedureError(f"procedure failed; the rig was stopped safely: {result.error}") from result.error
        return result


class _Commands:
    """Operator commands and front-end requests to the loop; each a Future (TransitionError if refused)."""

    def __init__(self, sup: Supervisor) -> None:
        self._sup = sup

    def put(self, command: str, procedure: Any = None, source: str = "operator") -> Future[str]:
        if command not in OPERATOR_TRIGGERS and command not in FRONT_END_REQUESTS:
            raise TransitionError(f"unknown operator command {command!r} (known: {', '.join(OPERATOR_TRIGGERS)})")
        if command == "run" and procedure is not None:
            return self._sup.start_run(procedure, source=source, auto_arm=False, drive=False).accepted
        return self._sup._send(command, {"source": source})


class Operator:
    """The operator's buttons. Each returns a Future; ``.result(timeout)`` raises if refused.
    ``source`` names who pressed it (the UI, a signal, a script) in the event the loop records."""

    def __init__(self, commands: _Commands) -> None:
        self._commands = commands

    def arm(self, source: str = "operator") -> Future[str]:
        """Energise the shutoff valve and close the force loop at zero force (from ready)."""
        return self._commands.put("arm", source=source)

    def run(self, procedure: Any, source: str = "operator") -> Future[str]:
        """Start a procedure (from armed): force command ramps in from zero."""
        return self._commands.put("run", procedure, source=source)

    def hold(self, source: str = "operator") -> Future[str]:
        """Freeze the running procedure at its present commands."""
        return self._commands.put("hold", source=source)

    def resume(self, source: str = "operator") -> Future[str]:
        """Continue a held procedure from where it was frozen."""
        return self._commands.put("resume", source=source)

    def stop(self, source: str = "operator") -> Future[str]:
        """End the procedure: ramp force to zero, then de-energise (from arming, armed, running, holding)."""
        return self._commands.put("stop", source=source)

    def disarm(self, source: str = "operator") -> Future[str]:
        """Leave armed without running: ramp to zero (it is zero), then de-energise."""
        return self._commands.put("disarm", source=source)

    def reset(self, source: str = "operator") -> Future[str]:
        """Clear a trip or emergency stop once the rig is depressurised with the bypass open."""
        return self._commands.put("reset", source=source)

    def estop(self, source: str = "operator") -> Future[str]:
        """Emergency stop from any state: solenoid off and valve zero at the next cycle."""
        return self._commands.put("estop", source=source)


class LimitsView:
    """The loop's limit detectors as the front end sees them: their specs and counts in warning."""

    def __init__(self, detectors: tuple[DetectorSpec, ...], sup: Supervisor) -> None:
        self.detectors = detectors
        self._sup = sup

    def pending_cycles(self) -> np.ndarray:
        """Consecutive violating cycles per detector (0: clear), from the loop's latest status."""
        st = self._sup._latest_status()
        n = len(self.detectors)
        if st is None:
            return np.zeros(n, dtype=np.int64)
        return st[STATUS_FIELDS : STATUS_FIELDS + n].astype(np.int64)


class PacerView:
    """A paced loop's timing figures, from its latest status."""

    def __init__(self, sup: Supervisor, method: str = "") -> None:
        self._sup = sup
        self.method = method

    def _v(self, i: int) -> float:
        st = self._sup._latest_status()
        return 0.0 if st is None else float(st[i])

    @property
    def cycles(self) -> int:
        return int(self._v(ST_PACER_CYCLES))

    @property
    def overruns(self) -> int:
        return int(self._v(ST_OVERRUNS))

    @property
    def skipped_deadlines(self) -> int:
        return int(self._v(ST_SKIPPED))

    def stats(self) -> PacerStats:
        return PacerStats(
            self.cycles,
            self.overruns,
            self.skipped_deadlines,
            self._v(ST_MAX_LATE),
            self._v(ST_MAX_PERIOD),
            self._v(ST_MAX_COMPUTE),
        )


@dataclass(frozen=True)
class BackendInfo:
    """What the front end knows of a backend that lives in the loop's process."""

    name: str
    paced: bool
    has_truth: bool


def backend_kind(name: str) -> BackendInfo:
    """Whether a backend by name is paced and has truth, without building it here."""
    sim = name == "sim"
    virtual = name.endswith("-virtual")
    return BackendInfo(name, paced=not (sim or virtual), has_truth=sim)


class Supervisor:
    """Runs the rig through one backend, in a loop of its own; whatever happens it ends safe and says why."""

    def __init__(
        self,
        config: RigConfig,
        backend: str | Backend,
        *,
        options: Mapping[str, Any] | None = None,
        stream: Stream | None = None,
        realtime: bool | None = None,
        pacing: str | None = None,
        settings: SupervisorSettings | None = None,
        pacer_factory: Callable[[], Pacer] | None = None,
        timing_limits: str = "act",
        law: Any = None,
    ) -> None:
        """``backend``: a name in rig.backend.BACKENDS (the loop runs in a child process, ``options``
        passed to the backend's factory there: JSON values only) or a Backend object (the loop runs on
        a thread here). ``pacing``: paced (wall clock), lockstep (on demand, deterministic) or free (as
        fast as it goes, all the time); default from ``realtime`` or the backend. ``timing_limits``:
        "indicate" makes the overrun-kind limits only indicate (a lockstep simulator paced to the wall
        clock: its plant waits for late cycles); recorded as an info event at open and each run."""
        from rig.supervisor.control_loop import loop_detectors

        self.config = config
        self.settings = settings if settings is not None else supervisor_settings(config)
        self.timing_limits = timing_limits
        specs, self.relaxed_limits = loop_detectors(config, timing_limits)
        self._in_process = not isinstance(backend, str)
        if isinstance(backend, str):
            if backend not in backend_names():
                raise BackendError(f"unknown backend {backend!r} (known: {', '.join(backend_names())})")
            info = backend_kind(backend)
            self.backend: Any = info
            self._backend_obj: Backend | None = None
        else:
            self.backend = backend
            self._backend_obj = backend
            info = BackendInfo(backend.name, bool(backend.paced), bool(backend.has_truth))
        self.backend_info = info
        self._options = dict(options or {})
        if pacing is None:
            paced = info.paced if realtime is None else bool(realtime)
            pacing = "paced" if paced else "lockstep"
        self.pacing = pacing
        self.realtime = pacing == "paced"
        if pacer_factory is not None and not self._in_process:
            raise RigError("a pacer factory cannot cross into the loop's process: give a backend object")
        self._pacer_factory = pacer_factory
        self._law = law
        self.rate_Hz = float(config.control.rate_Hz)
        self.period_s = 1.0 / self.rate_Hz
        self.stream = stream if stream is not None else Stream()
        self.limits = LimitsView(tuple(specs), self)
        self.pacer: PacerView | None = PacerView(self) if self.realtime else None
        self._commands = _Commands(self)
        self.operator = Operator(self._commands)
        self.last_result: RunResult | None = None
        self.thread_error: BaseException | None = None
        self.realtime_notes: list[str] = []
        self._cs: ChannelSet | None = None
        self._client: Any = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._loop_thread: threading.Thread | None = None
        self._pump_thread: threading.Thread | None = None
        self._pump_lock = threading.RLock()
        self._stop_pump = threading.Event()
        self._pump_wake = threading.Event()  # set by a command sent: the pump looks at once
        self._runs: list[_Run] = []  # runs started here and not yet ended
        self._run: _Run | None = None  # the run in progress (the loop's latest)
        self._loop_dead = ""  # why the loop is gone, once it is
        self._closed = False
        self._final_status: np.ndarray | None = None
        self._free = False
        self._loop: Any = None  # the loop object itself, when it runs on a thread here
        self._sp: SetpointWriter | None = None
        self._closers: list[Callable[[], None]] = []  # peers to end before the channel set goes
        self._loop_stderr: list[str] | None = None  # the ended loop process's stderr lines

    # -- state -------------------------------------------------------------------------------------
    @property
    def channel_set(self) -> ChannelSet | None:
        """The shared-memory channels to the loop (None until open): peers such as the recorder attach."""
        return self._cs

    @property
    def loop_on_thread(self) -> bool:
        """The loop runs on a thread of this process (a backend object), not in a process of its own."""
        return self._in_process

    def add_closer(self, closer: Callable[[], None]) -> None:
        """``closer()`` is called when the supervisor closes, before its channel set is removed."""
        self._closers.append(closer)

    def published_counts(self) -> tuple[int, int]:
        """(rows, events) of the loop's rings already delivered to the stream: a subscriber made now
        receives the rows and events from these counts on."""
        if self._cs is None:
            return (0, 0)
        with self._pump_lock:
            held = sum(p.shape[0] for p in self._pending)
            return (self._s_reader.read_count - held, self._order.events_released)

    def read_counts(self) -> tuple[int, int]:
        """(rows, events) this front end has read from the loop's rings: what a peer must reach to
        have seen everything delivered to the stream so far."""
        if self._cs is None:
            return (0, 0)
        with self._pump_lock:
            return (self._s_reader.read_count, self._e_reader.read_count)

    @property
    def runs_on_thread(self) -> bool:
        """Runs are queued to the loop (it always runs elsewhere): the run engine starts them with start_run."""
        return True

    @property
    def is_open(self) -> bool:
        return self._cs is not None and not self._closed

    def _latest_status(self) -> np.ndarray | None:
        cs = self._cs
        if self._closed:
            return self._final_status
        if cs is None or cs.status is None:
            return None
        ring = cs.status
        n = ring.written
        if n <= 0:
            return None
        row: np.ndarray = ring.data[(n - 1) % ring.capacity].copy()
        return row

    @property
    def state(self) -> State:
        st = self._latest_status()
        if st is None:
            return State.OFF
        return State.from_code(int(st[ST_STATE]))

    def _run_active(self) -> bool:
        st = self._latest_status()
        return st is not None and bool(st[ST_RUN_ACTIVE])

    @property
    def cycle(self) -> int:
        st = self._latest_status()
        return 0 if st is None else int(st[ST_CYCLE])

    @property
    def time_s(self) -> float:
        st = self._latest_status()
        return 0.0 if st is None else float(st[ST_TIME])

    # -- life ----------------------------------------------------------------------------------------
    def open(self) -> None:
        """Start the loop (its process, or its thread) and wait until it is ready."""
        if self._cs is not None:
            return
        remove_stale_segments()
        has_truth = self.backend_info.has_truth
        spec = ChannelSetSpec(
            sample_width=len(CONTROL_CHANNELS) + (len(TRUTH_CHANNELS) if has_truth else 0),
            setpoint_width=SP_WIDTH,
            status_width=status_width(len(self.limits.detectors)),
            recorder_channel=True,
            sample_capacity_rows=32768,
            setpoint_capacity_rows=8192,
            event_capacity=8192,
        )
        cs = ChannelSet.create(spec)
        self._cs = cs
        try:
            self._client = cs.commands.client()
            self._sp = SetpointWriter(cs.setpoints)
            cs.heartbeats.join("front")
            self._s_reader = cs.samples.reader(SAMPLE_READER, blocking=self.pacing == "lockstep", start="oldest")
            self._e_reader = cs.events.reader(SAMPLE_READER, start="oldest")
            self._order = LoopOrderReader(self._s_reader, self._e_reader)
            self._pending: list[np.ndarray] = []  # rows read and not yet published (short of a block)
            self._start_loop(cs)
            self._pump_thread = threading.Thread(
                target=_pump_main, args=(weakref.ref(self),), name="rig-front-pump", daemon=True
            )
            _OPEN.add(self)
            self._pump_thread.start()
            deadline = time.monotonic() + OPEN_TIMEOUT_S
            while self._latest_status() is None:
                self._check_alive()
                if time.monotonic() > deadline:
                    raise BackendError(f"the control loop did not start within {OPEN_TIMEOUT_S:g} s")
                time.sleep(0.005)
            self.flush()
        except BaseException:
            self._teardown(kill=True)
            raise

    def _start_loop(self, cs: ChannelSet) -> None:
        if self._in_process:
            from rig.supervisor.control_loop import ControlLoop

            assert self._backend_obj is not None
            loop = ControlLoop(
                self.config,
                self._backend_obj,
                cs,
                pacing=self.pacing,
                settings=self.settings,
                pacer_factory=self._pacer_factory,
                timing_limits=self.timing_limits,
                law=self._law,
            )
            self._loop = loop
            self._loop_thread = threading.Thread(
                target=self._loop_thread_main, args=(loop,), name="rig-supervisor", daemon=True
            )
            self._loop_thread.start()
            return
        spec = {
            "channels": cs.description(),
            "config_text": self.config.text,
            "config_source": self.config.source,
            "backend": self.backend_info.name,
            "options": self._options,
            "pacing": self.pacing,
            "timing_limits": self.timing_limits,
        }
        self._proc = start_child("rig.supervisor.loop_main", spec)

    def _loop_thread_main(self, loop: Any) -> None:
        try:
            loop.serve()
        except BaseException as exc:  # noqa: BLE001 - the rig is already safe; on record for the front end
            self.thread_error = exc

    def close(self) -> None:
        """Bring the rig to the safe state (a safe stop; an emergency stop if that takes too long),
        end the loop and disconnect. Safe to call twice."""
        if self._cs is None or self._closed:
            return
        try:
            if not self._loop_dead:
                try:
                    fut = self._send("shutdown", {"source": "supervisor shutting down"})
                    self._wait_future(fut, CLOSE_TIMEOUT_S)
                except (RigError, TimeoutError):
                    pass
                self._wait_loop_end(CLOSE_TIMEOUT_S)
        finally:
            self._teardown(kill=True)

    def _wait_loop_end(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._proc is not None and self._proc.poll() is not None:
                break
            if self._loop_thread is not None and not self._loop_thread.is_alive():
                break
            if self._proc is None and self._loop_thread is None:
                break
            time.sleep(0.005)
        self.flush()

    def _teardown(self, kill: bool) -> None:
        try:
            self._final_status = self._latest_status()
        except (ValueError, OSError):
            self._final_status = None
        self._closed = True
        _OPEN.discard(self)
        self._stop_pump.set()
        if self._pump_thread is not None and self._pump_thread is not threading.current_thread():
            self._pump_thread.join(5.0)
        if self._proc is not None:
            end_child(self._proc, kill=kill)
        if self._loop_thread is not None:
            self._loop_thread.join(5.0)
        cs = self._cs
        if cs is not None:
            if self._client is not None:
                self._client.fail_pending(RigError("the supervisor is closed"))
            for run in list(self._runs):
                self._end_run_lost(run, self._loop_dead or "the supervisor was closed during the run")
            # Peers (the recorder) end now: after every run has ended (whoever waits for one closes its
            # log meanwhile) and before the channels go.
            for closer in reversed(self._closers):
                try:
                    closer()
                except (RigError, OSError, ValueError):
                    pass
            self._closers = []
            try:
                cs.heartbeats.leave("front")
            except (RigError, OSError, ValueError):
                pass
            self.stream.close()
            cs.close()
            cs.unlink()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- liveness -------------------------------------------------------------------------------------
    def _failure_of(self, run: _Run) -> BaseException | None:
        """The loop's own failure that ended ``run`` (a backend error, a bug), to raise from its wait."""
        err = next((e for e in run.events if e.kind == "error" and "type" in e.data), None)
        if err is None:
            return None
        loop = self._loop
        if loop is not None and loop.failure is not None:  # on a thread here: the very exception
            failure: BaseException = loop.failure
            return failure
        if err.data.get("backend"):
            return BackendError(str(err.data.get("error", err.message)))
        return RigError(str(err.message))

    def _check_alive(self) -> None:
        """RigError if the loop is gone (and why); BackendError if its process could not start (exit 2:
        the backend could not be opened, or the spec was refused)."""
        why = self._loop_dead or self._loop_gone()
        if why:
            if not self._loop_dead:
                self._deliver_last_words()
            self._lost_loop(why)
            if self._proc is not None and self._proc.returncode == LOOP_CANNOT_START:
                raise BackendError(f"backend {self.backend_info.name!r}: {why}")
            raise RigError(f"the control loop is gone: {why}")

    def _loop_gone(self) -> str:
        if self._proc is not None:
            code = self._proc.poll()
            if code is not None:
                tail = self._stderr_tail()[-3:]
                return f"the loop process ended (exit {code})" + (f": {' '.join(tail)}" if tail else "")
            cs = self._cs
            if cs is not None and self._latest_status() is not None:
                age = cs.heartbeats.age_s("loop")
                if (
                    age > silence_allowed_s(max(self.settings.loop_timeout_s, 0.05), self.pacing)
                    and not self._waiting_ok()
                ):
                    return f"the loop process is silent ({age:.2f} s without a heartbeat)"
            return ""
        if self._loop_thread is not None and not self._loop_thread.is_alive() and not self._closed:
            return f"the control loop thread ended: {self.thread_error!r}"
        return ""

    def _stderr_tail(self) -> list[str]:
        """The ended loop process's lines on stderr (read once, kept)."""
        if self._loop_stderr is None:
            self._loop_stderr = stderr_lines(self._proc) if self._proc is not None else []
        return self._loop_stderr

    def loop_last_words(self, timeout_s: float = 2.0) -> str:
        """What the loop's process wrote last on stderr once it has ended (its own reason: a driver's
        error as it opened the backend); "" while it runs, or on a thread. Waits up to ``timeout_s``
        for it to end."""
        proc = self._proc
        if proc is None:
            return ""
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return ""
        lines = self._stderr_tail()
        return lines[-1].removeprefix("rig loop: ended: ") if lines else ""

    def _waiting_ok(self) -> bool:
        return False

    def _lost_loop(self, why: str) -> None:
        if self._loop_dead:
            return
        self._loop_dead = why
        ev = Event(self.time_s, "error", self.state.label, f"{why}: the rig is left to its I/O node's watchdog", {})
        self.stream.publish(ev)
        if self._client is not None:
            self._client.fail_pending(RigError(f"the control loop is gone: {why}"))
        for run in list(self._runs):
            self._end_run_lost(run, why)

    def _end_run_lost(self, run: _Run, why: str) -> None:
        if run.done.is_set():
            return
        if run.result is not None:  # it ended before the loop went away (only its tail is missing)
            if run in self._runs:
                self._runs.remove(run)
            run.done.set()
            return
        run.error = RigError(f"the control loop is gone: {why}") if not run.accepted.done() else None
        t = self.time_s
        start = run.start_event.time_s if run.start_event is not None else t
        segments = tuple(run.stream.results) if run.stream is not None else ()
        run.result = RunResult("error", why, start, t, 0, segments, tuple(run.limits), tuple(run.events))
        self.last_result = run.result
        if run in self._runs:
            self._runs.remove(run)
        run.done.set()

    # -- commands --------------------------------------------------------------------------------------
    def _send(self, command: str, payload: dict[str, Any]) -> Future[str]:
        if self._cs is None:
            self.open()
        if self._loop_dead:
            f: Future[str] = Future()
            f.set_exception(RigError(f"the control loop is gone: {self._loop_dead}"))
            return f
        sent: Future[str] = self._client.send(command, payload)
        self._pump_wake.set()  # its answer, and what it starts, are read at once
        return sent

    def _wait_future(self, fut: Future[str], timeout_s: float | None = None) -> str:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not fut.done():
            self._client.poll(0.002)
            if not fut.done():
                self._check_alive()
            if deadline is not None and time.monotonic() > deadline:
                raise TimeoutError(f"no answer from the control loop within {timeout_s} s")
        return fut.result()

    def step(self, cycles: int = 1) -> None:
        """Let the loop run ``cycles`` periods (lockstep: exactly these; paced: wait for them to pass),
        then deliver everything it published to the stream's subscribers."""
        if self._cs is None:
            self.open()
        if self._free:
            raise RigError("the control loop is already running on its own (start_thread): it cannot be stepped")
        self._wait_future(self._send("step", {"cycles": int(cycles)}))
        self.flush()

    def start_thread(self) -> None:
        """Let the loop run on its own all the time (a lockstep loop too, as fast as it goes), driven by
        ``operator`` commands; ``stop_thread`` brings the rig to safe and puts it back on demand."""
        if self._cs is None:
            self.open()
        self._wait_future(self._send("free", {"on": True}))
        self._free = True

    def stop_thread(self, timeout_s: float = 30.0) -> None:
        """Bring the rig to a safe state (a safe stop; an emergency stop if that takes too long) and
        put a lockstep loop back on demand."""
        if self._cs is None or not self._free or self._closed:
            return
        self._wait_future(self._send("shutdown", {"source": "supervisor shutting down", "end": False}))
        deadline = time.monotonic() + timeout_s
        while self.state not in SAFE_STATES or self._run_active():
            self._check_alive()
            if time.monotonic() > deadline:
                raise RigError(f"the rig did not reach the safe state within {timeout_s} s")
            time.sleep(0.005)
        self._free = False
        self.flush()

    def inject(self, fault: Any) -> None:
        """Inject a fault into a simulated backend (a rig.sim fault or its fields)."""
        fields = fault if isinstance(fault, Mapping) else {k: getattr(fault, k) for k in fault.__dataclass_fields__}
        self._wait_future(self._send("inject", {"fault": dict(fields)}))

    # -- runs -----------------------------------------------------------------------------------------
    def run(self, procedure: Iterable[Segment], *, max_cycles: int | None = None, name: str | None = None) -> RunResult:
        """Arm, run ``procedure``, then stop safely; returns how it ended (for scripts). Blocks the
        calling thread; operator commands from other threads (hold, resume, stop, estop) still apply.
        ``max_cycles`` stops the run (status 'stopped') after that many cycles."""
        return self.start_run(procedure, name=name, source="script", max_cycles=max_cycles).wait()

    def start_run(
        self,
        procedure: Iterable[Segment],
        name: str | None = None,
        source: str = "script",
        *,
        auto_arm: bool = True,
        drive: bool = True,
        max_cycles: int | None = None,
        recorded: bool = False,
    ) -> PendingRun:
        """Hand the loop a run of ``procedure`` and return at once: from ready it arms first
        (``auto_arm``), from armed it starts. ``drive``: a lockstep loop runs the whole run (and its
        tail) by itself; otherwise only as far as it is stepped."""
        if self._cs is None:
            self.open()
        try:
            iter(procedure)
        except TypeError:
            raise ProcedureError(f"procedure {procedure!r}: not an iterable of segments") from None
        name = (
            name or getattr(procedure, "name", None) or getattr(procedure, "__name__", None) or type(procedure).__name__
        )
        payload = {
            "name": str(name),
            "source": source,
            "auto_arm": auto_arm,
            "drive": drive,
            "max_cycles": max_cycles,
            "recorded": recorded,
        }
        with self._pump_lock:
            st = self._latest_status()
            xc = float(st[ST_XC]) if st is not None and math.isfinite(st[ST_XC]) else 0.0
            number = (int(st[ST_RUN]) if st is not None else 0) + 1  # the loop numbers runs as it accepts them
            run = _Run(str(name), procedure, Future(), drive, number=number)
            # The first rows (and the segments' descriptions) go before the request, so the loop starts
            # the run on a full ring in the very cycle it takes it: a stepped or lockstep run is the
            # same however fast this side is.
            run.stream = SetpointStream(
                procedure,
                self.rate_Hz,
                Setpoint(0.0, xc),
                number,
                on_segment=lambda info: self._tell_segment(run, info),
                on_error=self._tell_procedure_error,
                taper_limits=TaperLimits.from_config(self.config),
            )
            self._fill(run)
            run.accepted = self._send("start_run", payload)
            self._runs.append(run)
        run.accepted.add_done_callback(partial(self._on_accepted, run))
        return PendingRun(self, run)

    def _tell_procedure_error(self, message: str) -> None:
        self._send("procedure_error", {"message": message})

    def _on_accepted(self, run: _Run, fut: Future[str]) -> None:
        """The loop's answer to start_run (in the thread that polled the replies): a refusal ends it."""
        exc = fut.exception()
        if exc is None:
            return
        with self._pump_lock:
            run.error = exc
            if run.stream is not None:
                run.stream.abort()
            if run in self._runs:
                self._runs.remove(run)
            run.done.set()

    def _tell_segment(self, run: _Run, info: SegmentInfo) -> None:
        assert run.stream is not None
        self._send("segment", run.stream.as_dict(info))

    def _fill(self, run: _Run) -> None:
        stream = run.stream
        if stream is None or stream.finished or self._sp is None or run.done.is_set():
            return
        try:
            stream.fill(self._sp)
        except RigError as exc:  # a refusal the stream could not turn into an error row
            run.error = exc

    # -- the pump ---------------------------------------------------------------------------------------
    def flush(self) -> None:
        """Deliver now everything the loop has published so far (rows and events)."""
        if self._cs is None:
            return
        with self._pump_lock:
            if self._client is not None:
                self._client.poll(0.0)
            self._pump_once()

    def _pump_iteration(self) -> bool:
        """One turn of the pump: heartbeat, replies, rings to the stream, setpoints, the loop's health."""
        cs = self._cs
        assert cs is not None
        cs.heartbeats.beat("front")
        with self._pump_lock:
            if self._client is not None:
                self._client.poll(0.0)
            moved = self._pump_once(partial=False)
            for run in list(self._runs):
                self._fill(run)
        if not self._loop_dead:
            why = self._loop_gone()
            if why:
                self._deliver_last_words()
                self._lost_loop(why)
        return moved

    def _deliver_last_words(self) -> None:
        """What the loop published before it ended (a run's end, the replies to its last commands)
        goes out before the loop is called lost, whichever thread notices first: a run the loop
        ended (a safe stop the front end asked for) keeps its own result and reason."""
        if self._cs is None or self._closed:
            return
        with self._pump_lock:
            try:
                if self._client is not None:
                    self._client.poll(0.0)
                self._pump_once()
            except (RigError, OSError, ValueError):  # the rings are going with the loop: nothing more to read
                pass

    def _pump_once(self, partial: bool = True) -> bool:
        """Events and rows from the rings to the stream, in the loop's order; True if anything came.
        Rows go out in blocks of block_rows; a shorter block only before an event or when ``partial``
        (a flush: whoever asked wants everything there is)."""
        got = self._order.read()
        for item in got:
            if isinstance(item, Event):
                self._publish_pending(everything=True)
                self.stream.publish(item)
                self._on_event(item)  # after publishing: a run's end wakes whoever waits only once it is out
            else:
                self._pending.append(item)
        self._publish_pending(everything=partial)
        return got.moved

    def _publish_pending(self, everything: bool) -> None:
        """The rows held back, as blocks of block_rows (the rest too when ``everything``)."""
        if not self._pending:
            return
        rows = self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending)
        self._pending = []
        b = self.settings.block_rows
        n = rows.shape[0]
        end = n if everything else n - n % b
        n_control = len(CONTROL_CHANNELS)
        for k in range(0, end, b):
            e = min(k + b, end)
            block = rows[k:e]
            truth = block[:, n_control:].copy() if block.shape[1] > n_control else None
            self.stream.publish(SampleBlock(block[:, :n_control].copy(), truth))
        if end < n:
            self._pending.append(rows[end:])

    def _on_event(self, ev: Event) -> None:
        """Runs' bookkeeping from the loop's events (in the pump's thread, under its lock)."""
        kind = ev.kind
        if kind == "info" and str(ev.message).startswith("realtime: "):
            self.realtime_notes.append(ev.message[len("realtime: ") :])
            if self.pacer is not None and ev.data.get("method"):
                self.pacer.method = str(ev.data["method"])
        if kind == "tail_end":
            self._tail_done()
            return
        run = self._current(ev)
        if run is None:
            ended = [r for r in self._runs if r.end_event is not None]  # its tail's events
            if ended:
                ended[-1].events.append(ev)
            return
        run.events.append(ev)
        if kind == "limit":
            d = ev.data
            run.limits.append(
                Firing(
                    str(d.get("limit", "")),
                    str(d.get("kind", "")),
                    str(d.get("channel", "")),
                    str(d.get("action", "")),
                    float(d.get("value", math.nan)),
                    float(d.get("threshold", math.nan)),
                    ev.message,
                )
            )
        elif kind == "segment_end" and run.stream is not None:
            d = ev.data
            index = int(d.get("index", -1))
            if 0 <= index < len(run.stream.segments):
                run.stream.segment_ended(
                    index,
                    int(d.get("cycles", 0)),
                    float(d.get("force_error_rms_N", math.nan)),
                    float(d.get("force_error_max_N", math.nan)),
                    completed=bool(d.get("completed", True)),
                )
                self._fill(run)
        elif kind == "run_end":
            run.end_event = ev
            self._finish(run, ev)
            if self._run is run:
                self._run = None  # the run is over; only its tail is to come
        elif kind == "tail_end":
            self._tail_done()

    def _tail_done(self) -> None:
        for run in list(self._runs):
            if run.end_event is not None:
                self._runs.remove(run)
                run.done.set()

    def _current(self, ev: Event) -> _Run | None:
        if ev.kind == "run_start":
            number = int(ev.data.get("run", 0))
            for run in self._runs:
                if run.number == number:
                    run.start_event = ev
                    run.number = number
                    self._run = run
                    return run
            return None
        return self._run

    def _finish(self, run: _Run, ev: Event) -> None:
        d = ev.data
        stream = run.stream
        segments: tuple[SegmentResult, ...] = ()
        error: BaseException | None = None
        if stream is not None:
            stream.abort()
            segments = tuple(stream.results)
            error = stream.error
        status = str(d.get("status", "error"))
        start = float(d.get("start_time_s", run.start_event.time_s if run.start_event else ev.time_s))
        run.result = RunResult(
            status,
            str(d.get("reason", "")),
            start,
            float(d.get("end_time_s", ev.time_s)),
            int(d.get("cycles", 0)),
            segments,
            tuple(run.limits),
            tuple(run.events),
            error if status == "error" else None,
        )
        self.last_result = run.result


# Supervisors open in this process (tests close what a test left open; see tests/conftest.py).
_OPEN: weakref.WeakSet[Supervisor] = weakref.WeakSet()


def close_all() -> None:
    """Close every supervisor still open in this process (their loops end safe)."""
    for sup in list(_OPEN):
        try:
            sup.close()
        except (RigError, OSError):
            pass


def _pump_main(ref: weakref.ReferenceType[Supervisor]) -> None:
    """The pump's thread: holds its supervisor only weakly, so a supervisor nobody holds goes away (its
    loop then sees the front end silent and ends safe on its own)."""
    moved_at = time.monotonic()
    while True:
        sup = ref()
        if sup is None or sup._stop_pump.is_set():
            return
        wake = sup._pump_wake
        wake.clear()
        try:
            moved = sup._pump_iteration()
        except BaseException as exc:  # noqa: BLE001 - the pump must go on; on record for the caller
            sup.thread_error = exc
            moved = False
        del sup
        now = time.monotonic()
        if moved:
            moved_at = now
        else:
            wake.wait(PUMP_S if now - moved_at < PUMP_FAST_S else PUMP_IDLE_S)


def supervisor_for(config: RigConfig, backend: str | Backend, **kw: Any) -> Supervisor:
    """A supervisor on ``backend`` (a name: the loop in its own process; an object: on a thread)."""
    return Supervisor(config, backend, **kw)
