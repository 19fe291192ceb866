"""The Supervisor: lifecycle, limits and interlocks, and the fixed-rate read / compute / write loop.

Each cycle: read the sample into an array; apply queued operator commands; run the compiled cycle
(rig.supervisor.kernel: the state's sequence, the procedure's setpoint, the force law, the row);
check every limit on the cycle's row and act (a trip makes this very cycle's command safe); write
the command; publish the row. What the compiled cycle did by itself (a state change, a segment's
start or end, the release of the shutoff valve) it leaves in a record that this module turns into
events. Lockstep backends run as fast as the machine allows and deterministically; paced ones (or
``realtime=True``) follow rig.supervisor.pacing's absolute deadlines.

Safe state: force command zero, valve command zero, shutoff solenoid de-energised (bypass open).
However a run ends (completed, stopped, tripped, emergency stop, procedure error) the rig is
brought there, and the run's end is an event with its status and reason.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.backend import Backend, Command, Sample
from rig.channels import CONTROL_INDEX, TRUTH_CHANNELS
from rig.control.law import AdaptiveForceLaw
from rig.errors import BackendError, ConfigError, ProcedureError, RigError, TransitionError
from rig.procedure.protocol import Segment, Setpoint
from rig.stream import Stream
from rig.supervisor import interlocks
from rig.supervisor.kernel import apply_transition, cycle_step, fill_commands
from rig.supervisor.lifecycle import (
    SAFE_STATES,
    TRIGGER_CODE,
    EntryAction,
    Lifecycle,
    State,
    entry_array,
    transition_array,
)
from rig.supervisor.limits import DetectorSpec, Firing, LimitChecker, limits_config, most_severe
from rig.supervisor.operator import FRONT_END_REQUESTS, CommandQueue, Operator, OperatorRequest
from rig.supervisor.outputs import (
    C_SEQ,
    C_SOL,
    C_VALVE,
    C_XC,
    K_AREA,
    K_ARM_LINE_PA,
    K_ARM_SUPPLY_PA,
    K_ARM_TIMEOUT_S,
    K_DISARM_STEP,
    K_DISARM_TIMEOUT_S,
    K_FMAX,
    K_HOLD_TIMEOUT_S,
    K_PERIOD,
    K_RAMP_STEP,
    K_SAFE_SUPPLY_PA,
    K_SETTLE_S,
    K_VLIM,
    L_KIND,
    L_NEW,
    L_OLD,
    L_TRIGGER,
    L_V1,
    L_V2,
    L_V3,
    L_V4,
    LOG_REFUSED,
    LOG_RELEASE,
    LOG_ROWS,
    LOG_SEGMENT,
    LOG_TRANSITION,
    LOG_WIDTH,
    M_BYPASS,
    M_P1,
    M_P2,
    M_POS,
    M_PS,
    M_SEQ,
    M_SOL,
    M_STATUS,
    M_T,
    M_VALVE,
    M_VEL,
    N_COMMAND,
    N_MEASUREMENT,
    N_SETTINGS,
    R_ARM_TIMEOUT,
    R_ARMED,
    R_AUTORUN,
    R_BYPASS_RESPONSE,
    R_COMPLETE,
    R_HOLD_TIMEOUT,
    R_PROCEDURE_ERROR,
    R_SHUTOFF_RESPONSE,
    R_STOPPED,
    REQ_LOG,
    REQ_WAIT_SETPOINT,
    SP_WIDTH,
    W_ACTIONS,
    W_AUTORUN,
    W_COMP,
    W_CYCLE,
    W_FC,
    W_LATENESS,
    W_NLOG,
    W_PERIOD,
    W_RUN,
    W_SEG,
    W_SEG_K,
    W_SEG_MAX,
    W_SEG_N,
    W_SEG_SQ,
    W_SOL,
    W_STATE,
    W_T,
    W_VALVE,
    W_WAIT_SP,
    W_XC,
    Outputs,
    new_workspace,
)
from rig.supervisor.pacing import Pacer, RealtimeSession, enter_realtime
from rig.supervisor.publisher import StreamPublisher
from rig.supervisor.runs import RUN_STATUSES, RunRecord, RunResult
from rig.supervisor.setpoint_ring import SetpointRing
from rig.supervisor.setpoint_stream import SetpointStream
from rig.supervisor.settings import SupervisorSettings, supervisor_settings

if TYPE_CHECKING:
    from rig.config import RigConfig

__all__ = ["RUN_STATUSES", "RunResult", "Supervisor"]

I_COMPUTE = CONTROL_INDEX["compute"]
TIMING_LIMITS = ("act", "indicate")  # what overrun-kind limits do: their configured action, or only indicate
SETPOINT_RING_ROWS = 8192  # the stream's lead: 8 s at 1 kHz
SETPOINT_LOW_ROWS = 2048  # refill the ring when fewer rows than this are queued
_T = TRIGGER_CODE
_A_ARM, _A_DISARM = EntryAction.ARM_BACKEND.bit, EntryAction.DISARM_BACKEND.bit


def _indicating(spec: DetectorSpec) -> DetectorSpec:
    """An overrun-kind detector that only indicates (timing_limits='indicate'); others unchanged."""
    return dataclasses.replace(spec, action="indicate") if spec.kind == "overrun" else spec


def settings_array(config: RigConfig, s: SupervisorSettings) -> np.ndarray:
    """The K_* numbers the compiled cycle needs (rig.supervisor.outputs)."""
    period = 1.0 / float(config.control.rate_Hz)
    k = np.zeros(N_SETTINGS)
    k[K_PERIOD] = period
    k[K_AREA] = config.actuator.area_m2
    k[K_FMAX] = config.actuator.max_force_N
    k[K_VLIM] = config.control.valve_command_limit
    k[K_RAMP_STEP] = s.force_ramp_rate_N_s * period
    k[K_DISARM_STEP] = s.disarm_ramp_rate_N_s * period
    k[K_SETTLE_S] = s.disarm_settle_s
    k[K_DISARM_TIMEOUT_S] = s.disarm_timeout_s
    k[K_SAFE_SUPPLY_PA] = s.safe_supply_pressure_Pa
    k[K_HOLD_TIMEOUT_S] = s.hold_timeout_s
    k[K_ARM_TIMEOUT_S] = s.arm_timeout_s
    k[K_ARM_LINE_PA] = s.arm_min_line_pressure_Pa
    k[K_ARM_SUPPLY_PA] = s.arm_min_supply_pressure_Pa
    return k


class Supervisor:
    """Runs the rig through one backend; whatever happens it ends in the safe state and says why."""

    def __init__(
        self,
        config: RigConfig,
        backend: Backend,
        *,
        stream: Stream | None = None,
        law: AdaptiveForceLaw | None = None,
        realtime: bool | None = None,
        settings: SupervisorSettings | None = None,
        pacer_factory: Callable[[], Pacer] | None = None,
        timing_limits: str = "act",
    ) -> None:
        """``timing_limits="indicate"``: the overrun-kind limits (a late cycle) only indicate, whatever
        their configured action. For a lockstep simulator paced to the wall clock: its plant does not
        advance while the loop is late, so a late cycle harms nothing physical. Recorded as an info
        event when the rig is opened and at each run's start."""
        self.config = config
        self.backend = backend
        self.stream = stream if stream is not None else Stream()
        self.settings = settings if settings is not None else supervisor_settings(config)
        if timing_limits not in TIMING_LIMITS:
            raise ConfigError(
                f"Supervisor: timing_limits = {timing_limits!r}: expected one of {', '.join(TIMING_LIMITS)}"
            )
        self.timing_limits = timing_limits
        specs = limits_config(config).detector
        self.relaxed_limits: tuple[str, ...] = ()  # overrun limits made 'indicate' by timing_limits
        if timing_limits == "indicate":
            self.relaxed_limits = tuple(d.name for d in specs if d.kind == "overrun" and d.action != "indicate")
            specs = tuple(_indicating(d) for d in specs)
        self.limits = LimitChecker(specs, rate_Hz=config.control.rate_Hz)
        self.law = law if law is not None else AdaptiveForceLaw.from_config(config)
        self.rate_Hz = float(config.control.rate_Hz)
        self.period_s = 1.0 / self.rate_Hz
        self.realtime = bool(backend.paced if realtime is None else realtime)
        self._pacer_factory = pacer_factory or (lambda: Pacer(self.rate_Hz, spin_s=self.settings.spin_s))
        self.pacer: Pacer | None = None
        self.lifecycle = Lifecycle()
        self._commands = CommandQueue()
        self.operator = Operator(self._commands)
        # The cycle's arrays (rig.supervisor.outputs): nothing below is allocated per cycle.
        self._w = new_workspace()
        self.outputs = Outputs(self._w)
        self._k = settings_array(config, self.settings)
        self._meas = np.zeros(N_MEASUREMENT)
        self._cmd = np.zeros(N_COMMAND)
        self._row = np.zeros(len(CONTROL_INDEX))
        self._log = np.zeros((LOG_ROWS, LOG_WIDTH))
        self._trans = transition_array()
        self._entry = entry_array()
        self._law_k, self._law_z, self._law_out = self.law.arrays()
        self._sp = SetpointRing(SETPOINT_RING_ROWS, SP_WIDTH)
        self._sp_row = np.zeros(SP_WIDTH)
        self._has_truth = bool(backend.has_truth)
        self._truth = np.zeros(len(TRUTH_CHANNELS))
        self._pub = StreamPublisher(self.stream, self.settings.block_rows, self._has_truth)
        self._loop_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._shutdown = threading.Event()
        self._has_trip_limits = any(d.action == "trip" for d in self.limits.detectors)
        self.cycle = 0
        self.time_s = 0.0
        self.last_result: RunResult | None = None
        self.realtime_notes: list[str] = []
        self._w[W_COMP] = 1.0 if config.speed_compensation.enabled else 0.0
        self._t0_ns: int | None = None
        self._run: RunRecord | None = None
        self._setpoints: SetpointStream | None = None
        self._runs = 0
        self._run_done: threading.Event | None = None
        self._thread_results: dict[int, RunResult] = {}
        self._seen_sample = False
        self.thread_error: BaseException | None = None

    # -- public ----------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.lifecycle.state

    @property
    def runs_on_thread(self) -> bool:
        """True while the loop runs on its own thread (start_thread): runs are queued to it."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def last_sample(self) -> Sample | None:
        """The sample of the last cycle, as an object (built on request; the cycle keeps arrays)."""
        if not self._seen_sample:
            return None
        m = self._meas
        return Sample(
            seq=int(m[M_SEQ]),
            t_s=float(m[M_T]),
            p1_Pa=float(m[M_P1]),
            p2_Pa=float(m[M_P2]),
            velocity_m_s=float(m[M_VEL]),
            position_m=float(m[M_POS]),
            supply_pressure_Pa=float(m[M_PS]),
            valve_command=float(m[M_VALVE]),
            solenoid_energised=bool(m[M_SOL]),
            bypass_open=bool(m[M_BYPASS] > 0.5),
            status=int(m[M_STATUS]),
        )

    def open(self) -> None:
        """Connect the backend: off -> ready."""
        self.lifecycle.target("open")
        self.backend.open()
        self.cycle = 0
        self._t0_ns = None
        self.limits.reset()
        self._w[W_FC] = self._w[W_VALVE] = self._w[W_SOL] = 0.0
        self._w[W_XC] = math.nan
        self._fire("open", "backend opened")
        self._note_timing_limits()

    def close(self) -> None:
        """Bring the rig to the safe state and disconnect: -> off."""
        self.stop_thread()
        if self.state is State.OFF:
            return
        with self._loop_lock:
            if self.state not in SAFE_STATES:
                self._commands.put("estop", source="close")
                self._cycle()
            self._pub.flush()
            self._fire("close", "supervisor closed")
            self.backend.disarm()
            self.backend.close()

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def step(self, cycles: int = 1) -> None:
        """Run ``cycles`` control periods in the caller's thread (lockstep tests and tools)."""
        if not self._loop_lock.acquire(blocking=False):
            raise RigError("the control loop is already running in another thread")
        try:
            if self.state is State.OFF:
                self.open()
            for _ in range(cycles):
                self._guarded_cycle()
        finally:
            self._loop_lock.release()

    def flush(self) -> None:
        """Publish the partial sample block now. A loop on its own thread publishes its own blocks
        (a run's last rows go out before its run_end event): from another thread this does nothing."""
        if self.runs_on_thread and threading.current_thread() is not self._thread:
            return
        self._pub.flush()

    def run(self, procedure: Iterable[Segment], *, max_cycles: int | None = None, name: str | None = None) -> RunResult:
        """Arm, run ``procedure``, then stop safely; returns how it ended (for scripts).

        Blocks the calling thread, which becomes the control loop; operator commands from other
        threads (hold, resume, stop, estop) still apply. ``max_cycles`` stops the run (status
        'stopped') after that many cycles, a guard for unattended scripts.
        """
        if self.runs_on_thread:
            return self._run_on_thread(procedure, name)
        if not self._loop_lock.acquire(blocking=False):
            raise RigError("the control loop is already running in another thread")
        session: RealtimeSession | None = None
        try:
            if self.state is State.OFF:
                self.open()
            if self.state is not State.READY:
                raise TransitionError(
                    f"run refused in state {self.state.label}: the rig must be ready "
                    "(reset a trip or emergency stop first)"
                )
            self._check_can_arm()
            session = self._enter_realtime()
            if self.realtime:
                for _ in range(round(self.settings.paced_warmup_s * self.rate_Hz)):
                    self._guarded_cycle()
                    if self.state is not State.READY:
                        raise TransitionError(
                            f"run refused: the rig left ready during the warm-up (now {self.state.label})"
                        )
            self._begin_run(procedure, auto_run=True, source="script", name=name)
            self._operator_event("arm", True, "arm (run requested)", "script")
            self._fire("arm", "run requested")
            start = self.cycle
            while self._run is not None:
                if (
                    max_cycles is not None
                    and self.cycle - start >= max_cycles
                    and self.state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING)
                ):
                    self._end_run_as("stopped", f"max_cycles {max_cycles} reached")
                    self._fire("stop", f"max_cycles {max_cycles} reached")
                self._guarded_cycle()
            self._pub.flush()
        finally:
            if session is not None:
                session.restore()
            self._loop_lock.release()
        assert self.last_result is not None
        result = self.last_result
        if result.status == "error" and result.error is not None:
            raise ProcedureError(f"procedure failed; the rig was stopped safely: {result.error}") from result.error
        return result

    def start_run(self, procedure: Iterable[Segment], name: str | None = None, source: str = "script") -> PendingRun:
        """The loop runs on its own thread: queue a run of ``procedure`` (arming first from ready, at
        once from armed) and return at once; the run starts at the loop's next cycle. ``source`` names
        who asked, in the run's events."""
        done = threading.Event()
        fut = self._commands.put("start_run", (procedure, name, done), source=source)
        return PendingRun(self, fut, done)

    def _run_on_thread(self, procedure: Iterable[Segment], name: str | None) -> RunResult:
        return self.start_run(procedure, name).wait()

    def start_thread(self) -> threading.Thread:
        """Run the loop on its own thread until stop_thread(); drive it with ``self.operator``."""
        if self._thread is not None and self._thread.is_alive():
            raise RigError("the supervisor thread is already running")
        if self.state is State.OFF:
            self.open()
        self._shutdown.clear()
        started = threading.Event()
        self._thread = threading.Thread(target=self._thread_main, args=(started,), name="rig-supervisor", daemon=True)
        self._thread.start()
        started.wait(5.0)
        return self._thread

    def stop_thread(self, timeout_s: float = 10.0) -> None:
        """Bring the rig to a safe state (stop, or estop if that takes too long) and end the thread."""
        t = self._thread
        if t is None:
            return
        self._shutdown.set()
        t.join(timeout_s)
        if t.is_alive():
            raise RigError(f"supervisor thread did not stop within {timeout_s} s")
        self._thread = None

    # -- thread ----------------------------------------------------------------------------------
    def _thread_main(self, started: threading.Event) -> None:
        with self._loop_lock:
            session = self._enter_realtime()
            started.set()
            try:
                s = self.settings
                grace = (
                    self.config.actuator.max_force_N / s.disarm_ramp_rate_N_s
                    + s.disarm_settle_s
                    + s.disarm_timeout_s
                    + 1.0
                )
                shutdown_at: float | None = None
                while True:
                    if self._shutdown.is_set():
                        if self.state in SAFE_STATES and self._run is None:
                            break
                        if shutdown_at is None:
                            shutdown_at = self.time_s
                            if self.lifecycle.can("stop"):
                                self._end_run_as("stopped", "supervisor shutting down")
                                self._fire("stop", "supervisor shutting down")
                        elif self.time_s - shutdown_at > grace and self.state not in SAFE_STATES:
                            self._estop("supervisor shutdown did not reach the safe state in time")
                    self._guarded_cycle()
            except BaseException as exc:  # noqa: BLE001 - on record as an event; the rig is already safe
                self.thread_error = exc
            finally:
                self._pub.flush()
                session.restore()

    def _enter_realtime(self) -> RealtimeSession:
        if not self.realtime:
            return RealtimeSession([], [])
        session = enter_realtime(self.settings)
        self.pacer = self._pacer_factory()
        for note in session.notes:
            self.realtime_notes.append(note.message)
            self._event(
                "info",
                f"realtime: {note.message}",
                {"realtime": note.feature, "granted": note.granted, "method": self.pacer.method},
            )
        return session

    # -- the cycle -------------------------------------------------------------------------------
    def _guarded_cycle(self) -> None:
        """One cycle; if anything escapes it (backend error, bug, Ctrl-C) the rig is made safe first."""
        try:
            self._cycle()
        except BaseException as exc:
            self._fail_safe(exc)
            raise

    def _fail_safe(self, exc: BaseException) -> None:
        w = self._w
        self._safe_outputs()
        xc = float(w[W_XC]) if math.isfinite(w[W_XC]) else 0.0
        for action in (lambda: self.backend.write(Command(self.cycle, 0.0, False, xc)), self.backend.disarm):
            try:
                action()
            except Exception:  # noqa: BLE001 - the link may be what failed; keep making safe
                pass
        interrupted = isinstance(exc, KeyboardInterrupt)
        reason = "interrupted (Ctrl-C)" if interrupted else f"{type(exc).__name__}: {exc}"
        try:
            if interrupted and self.lifecycle.can("estop") and self.state is not State.ESTOPPED:
                self._end_run_as("estopped", reason)
                self._fire("estop", reason)
            elif self.state not in (State.TRIPPED, State.ESTOPPED, State.OFF):
                self._end_run_as("tripped" if isinstance(exc, BackendError) else "error", reason, exc)
                self._fire("trip", f"loop failed: {reason}")
            self._event(
                "error", f"control loop failed, rig made safe: {reason}", {"error": reason, "type": type(exc).__name__}
            )
            if self._run is not None:
                self._finish_run()
            self._pub.flush()
        except Exception:  # noqa: BLE001 - never mask the original failure
            pass

    def _cycle(self) -> None:
        w = self._w
        pacer = self.pacer if self.realtime else None
        if pacer is not None:
            pacer.wait()
            start_ns = pacer.start_ns
            if self._t0_ns is None:
                self._t0_ns = start_ns - round(self.cycle * self.period_s * 1e9)
            t = (start_ns - self._t0_ns) / 1e9
            w[W_PERIOD] = pacer.period_s
            w[W_LATENESS] = pacer.lateness_s
        else:
            t = self.cycle * self.period_s
            w[W_PERIOD] = self.period_s
            w[W_LATENESS] = 0.0
            start_ns = time.perf_counter_ns()
        w[W_T] = t
        self.time_s = t

        self.backend.read_into(self._meas)
        self._seen_sample = True
        truth = self._truth if self._has_truth and self.backend.truth_row_into(self._truth) else None

        if self._commands.pending:
            for req in self._commands.drain():
                self._apply_request(req)

        row = self._row
        req_bits = self._kernel()
        while req_bits & REQ_WAIT_SETPOINT:
            self._feed_setpoints(wait=True)
            req_bits = self._kernel()
        if req_bits & REQ_LOG:
            self._read_log()
        if self._setpoints is not None and self._sp.queued < SETPOINT_LOW_ROWS:
            self._feed_setpoints(wait=False)

        firings = self.limits.check(row, self.lifecycle.state, int(self._meas[M_STATUS]))
        if firings:
            self._act_on_limits(firings)
            fill_commands(w, row)

        actions = int(w[W_ACTIONS])
        w[W_ACTIONS] = 0.0
        if actions & _A_ARM:
            self.backend.arm()
        cmd = self._cmd
        cmd[C_SEQ] = self.cycle
        cmd[C_VALVE] = w[W_VALVE]
        cmd[C_SOL] = w[W_SOL]
        cmd[C_XC] = w[W_XC]
        self.backend.write_array(cmd)
        if actions & _A_DISARM:
            self.backend.disarm()

        if pacer is not None:
            row[I_COMPUTE] = pacer.cycle_done()
        else:
            row[I_COMPUTE] = (time.perf_counter_ns() - start_ns) / 1e9
        self._pub.commit(row, truth)
        self.cycle += 1
        w[W_CYCLE] = self.cycle
        if self._run is not None and self.state in (State.READY, State.TRIPPED, State.ESTOPPED):
            self._finish_run()

    def _kernel(self) -> int:
        bits = cycle_step(
            self._w,
            self._k,
            self._meas,
            self._row,
            self._law_k,
            self._law_z,
            self._law_out,
            self._trans,
            self._entry,
            self._log,
            self._sp.hdr,
            self._sp.data,
            self._sp_row,
        )
        return int(bits)

    def _feed_setpoints(self, wait: bool) -> None:
        """Top the setpoint ring up from the run's stream (in this thread: the loop and the stream
        share it). ``wait``: the cycle cannot go on without a row (lockstep)."""
        stream = self._setpoints
        if stream is None:
            if wait:  # nothing will ever come: end the stream so the cycle completes the run
                self._w[W_WAIT_SP] = 0.0
            return
        stream.fill(self._sp)
        if wait and self._sp.queued == 0:
            raise RigError(
                "the setpoint stream gave no row although the run needs one (a procedure waiting for a "
                "result it cannot get)"
            )

    # -- what the compiled cycle did ---------------------------------------------------------------
    def _read_log(self) -> None:
        log = self._log
        for i in range(int(self._w[W_NLOG])):
            entry = log[i]
            kind = int(entry[L_KIND])
            if kind == LOG_TRANSITION:
                self._logged_transition(entry)
            elif kind == LOG_RELEASE:
                self._event("info", "shutoff valve de-energised", {"phase": "release"})
            elif kind == LOG_SEGMENT:
                self._logged_segment(entry)
            elif kind == LOG_REFUSED:
                self._event(
                    "error",
                    f"the cycle's trigger {entry[L_TRIGGER]:g} was refused in state {entry[L_OLD]:g} (nothing changed)",
                    {},
                )
        self._sync_state()

    def _logged_transition(self, entry: np.ndarray) -> None:
        old, new = State.from_code(int(entry[L_OLD])), State.from_code(int(entry[L_NEW]))
        trigger = _trigger_name(int(entry[L_TRIGGER]))
        reason_code = int(entry[L_V1])
        v2, v3, v4 = float(entry[L_V2]), float(entry[L_V3]), float(entry[L_V4])
        s = self.settings
        firing: Firing | None = None
        if reason_code == R_ARMED:
            reason = f"armed after {v2:.3f} s: line pressures {v3 / 1e6:.2f} / {v4 / 1e6:.2f} MPa, bypass closed"
        elif reason_code == R_ARM_TIMEOUT:
            firing = interlocks.arm_timeout(s, v2, v3, v4, bool(self._meas[M_BYPASS] > 0.5))
        elif reason_code == R_SHUTOFF_RESPONSE:
            firing = interlocks.shutoff_response(s, v2)
        elif reason_code == R_BYPASS_RESPONSE:
            firing = interlocks.bypass_response(s)
        if firing is not None:
            self._event("limit", firing.message, firing.as_data())
            if self._run is not None:
                self._run.limits.append(firing)
            self._end_run_as("tripped", firing.message)
            reason = firing.message
        elif reason_code == R_COMPLETE:
            reason = "procedure completed"
            self._end_run_as("completed", reason)
        elif reason_code == R_STOPPED:
            reason = f"de-energised: bypass open, supply {v2 / 1e6:.2f} MPa"
        elif reason_code == R_HOLD_TIMEOUT:
            reason = f"held longer than hold_timeout_s = {s.hold_timeout_s:g} s"
            self._end_run_as("stopped", reason)
        elif reason_code == R_AUTORUN:
            self._operator_event("run", True, "run (procedure waiting for armed)", "script")
            reason = "armed with a procedure waiting"
        elif reason_code == R_PROCEDURE_ERROR:
            err = self._setpoints.error if self._setpoints is not None else None
            text = str(err) if err is not None else "the procedure failed"
            self._event("procedure", f"procedure error: {text}", {"error": text})
            self._end_run_as("error", text, err)
            reason = f"procedure error: {text}"
        elif reason_code != R_ARMED:
            reason = f"{trigger}"
        self._state_event(old, new, trigger, reason, firing)

    def _logged_segment(self, entry: np.ndarray) -> None:
        stream = self._setpoints
        index = int(entry[L_V1])
        if stream is None or not 0 <= index < len(stream.info):
            return
        info = stream.info[index]
        if entry[L_V2] < 0:  # a segment begins
            self.limits.set_test_frequency(info.max_frequency_Hz)  # before this cycle's limits are checked
            self._event(
                "segment",
                f"segment {index}: {info.name} ({info.kind}, {info.duration_s:g} s)",
                {
                    "index": index,
                    "name": info.name,
                    "kind": info.kind,
                    "duration_s": info.duration_s,
                    "speed_compensation": bool(self._w[W_COMP]),
                    "max_frequency_Hz": info.max_frequency_Hz,
                    "parameters": info.parameters,
                },
            )
            return
        cycles, rms, mx = int(entry[L_V2]), float(entry[L_V3]), float(entry[L_V4])
        result = stream.segment_ended(index, cycles, rms, mx, completed=cycles >= info.cycles)
        self._event(
            "segment_end",
            f"segment {index} ended: {info.name}, {cycles} cycles, |F - Fc| rms {rms:.4g} N, max {mx:.4g} N",
            {
                "index": index,
                "name": info.name,
                "completed": result.completed,
                "cycles": cycles,
                "force_error_rms_N": rms,
                "force_error_max_N": mx,
                "end_force_N": result.end_setpoint.force_N,
                "end_position_m": result.end_setpoint.position_m,
            },
        )

    # -- operator ---------------------------------------------------------------------------------
    def _apply_request(self, req: OperatorRequest) -> None:
        cmd = req.command
        try:
            msg = self._operator_command(req)
        except TransitionError as exc:
            self._operator_event(cmd, False, str(exc), req.source)
            req.future.set_exception(exc)
        except RigError as exc:  # e.g. a procedure refused when its stream was built
            err = TransitionError(f"{cmd} refused: {exc}")
            self._operator_event(cmd, False, str(err), req.source)
            req.future.set_exception(err)
        else:
            req.future.set_result(msg)

    def _operator_command(self, req: OperatorRequest) -> str:
        cmd, src = req.command, req.source
        lc = self.lifecycle
        if cmd == "estop":
            lc.target("estop")
            self._operator_event(cmd, True, "emergency stop", src)
            self._estop(f"emergency stop ({src})")
            return "emergency stop: solenoid de-energised, valve at zero"
        if cmd not in FRONT_END_REQUESTS:
            lc.target(cmd)
        sample = self.last_sample
        if cmd == "arm":
            self._check_can_arm()
            self._operator_event(cmd, True, "arm", src)
            self._fire("arm", "operator arm")
            return "arming: shutoff valve energised"
        if cmd == "start_run":
            procedure, name, done = req.procedure
            if self.state is State.READY:
                self._check_can_arm()
                self._begin_run(procedure, auto_run=True, source=src, name=name)
                self._run_done = done
                self._operator_event("arm", True, "arm (run requested)", src)
                self._fire("arm", "run requested")
                return "arming, then running"
            if self.state is State.ARMED:
                self._begin_run(procedure, auto_run=False, source=src, name=name)
                self._run_done = done
                self._operator_event("run", True, "run", src)
                self._fire("run", f"run by {src}")
                return "running"
            raise TransitionError(
                f"run refused in state {self.state.label}: the rig must be ready or armed "
                "(reset a trip or emergency stop first)"
            )
        if cmd == "run":
            if req.procedure is None:
                raise TransitionError("run refused: no procedure given")
            self._begin_run(req.procedure, auto_run=False, source=src)
            self._operator_event(cmd, True, "run", src)
            self._fire("run", "operator run")
            return "running"
        if cmd == "reset":
            s = self.settings
            if sample is not None and not sample.supply_pressure_Pa < s.safe_supply_pressure_Pa:
                raise TransitionError(
                    f"reset refused: supply pressure {sample.supply_pressure_Pa:.4g} Pa is "
                    f"above {s.safe_supply_pressure_Pa:g} Pa (shutoff valve still open?)"
                )
            if sample is not None and not sample.bypass_open:
                raise TransitionError("reset refused: the bypass valves do not report open")
            self._operator_event(cmd, True, "reset", src)
            self._fire("reset", f"reset by {src}")
            return "reset: ready"
        self._operator_event(cmd, True, cmd, src)
        if cmd in ("stop", "disarm"):
            self._end_run_as("stopped", f"{cmd} by {src}")
        self._fire(cmd, f"{cmd} by {src}")
        return f"{cmd}: now {self.state.label}"

    def _operator_event(self, cmd: str, accepted: bool, message: str, source: str) -> None:
        text = f"{source} {cmd}" + ("" if accepted else f" refused: {message}")
        self._event("operator", text, {"command": cmd, "accepted": accepted, "source": source, "message": message})

    def _check_can_arm(self) -> None:
        if not self._has_trip_limits:
            raise TransitionError(
                f"arm refused: no trip limit detectors are configured ([[limits.detector]] in {self.config.source})"
            )

    # -- runs ---------------------------------------------------------------------------------------
    def _begin_run(self, procedure: Any, auto_run: bool, source: str, name: str | None = None) -> None:
        if self._run is not None:
            raise TransitionError("run refused: a run is already in progress")
        self._runs += 1
        start = Setpoint(0.0, float(self._w[W_XC]) if math.isfinite(self._w[W_XC]) else 0.0)
        stream = SetpointStream(procedure, self.rate_Hz, start, self._runs)  # ProcedureError: not iterable
        name = (
            name or getattr(procedure, "name", None) or getattr(procedure, "__name__", None) or type(procedure).__name__
        )
        self._sp.clear()
        self._setpoints = stream
        self._w[W_RUN] = self._runs
        self._w[W_WAIT_SP] = 0.0 if self.realtime else 1.0
        self._w[W_AUTORUN] = 1.0 if auto_run else 0.0
        stream.fill(self._sp)
        self._run = RunRecord(self.time_s, self.cycle, procedure, auto_run, str(name))
        self._event("run_start", f"run started: {name}", {"procedure": str(name), "source": source})
        self._note_timing_limits()

    def _note_timing_limits(self) -> None:
        """An info event if the timing limits only indicate (in every run's record, so in its log)."""
        if self.timing_limits != "indicate":
            return
        names = ", ".join(self.relaxed_limits) or "none configured to act"
        self._event(
            "info",
            f"timing limits only indicate ({names}): a lockstep simulated plant does not "
            "advance while the loop is late, so a late cycle harms nothing physical",
            {"timing_limits": self.timing_limits, "relaxed": list(self.relaxed_limits)},
        )

    def _end_run_as(self, status: str, reason: str, error: BaseException | None = None) -> None:
        if self._run is not None:
            self._run.end_as(status, reason, error)

    def _finish_run(self) -> None:
        run = self._run
        assert run is not None
        stream = self._setpoints
        w = self._w
        segments: tuple = ()
        if stream is not None:
            index = int(w[W_SEG])
            if 0 <= index < len(stream.info) and index > len(stream.results) - 1:  # ended inside this segment
                n = w[W_SEG_N]
                rms = math.sqrt(w[W_SEG_SQ] / n) if n > 0 else math.nan
                mx = float(w[W_SEG_MAX]) if n > 0 else math.nan
                cycles = int(w[W_SEG_K])
                stream.segment_ended(index, cycles, rms, mx, completed=cycles >= stream.info[index].cycles)
            stream.abort()
            segments = tuple(stream.results)
        self._setpoints = None
        self._sp.clear()
        w[W_AUTORUN] = 0.0
        if not run.status:
            run.end_as("stopped", f"ended in state {self.state.label}")
        data = {
            "status": run.status,
            "reason": run.reason,
            "duration_s": self.time_s - run.start_time_s,
            "cycles": self.cycle - run.start_cycle,
            "segments": len(segments),
        }
        self._event("run_end", f"run {run.status}: {run.reason}", data)
        self.limits.set_test_frequency(0.0)
        self._run = None
        result = RunResult(
            run.status,
            run.reason,
            run.start_time_s,
            self.time_s,
            self.cycle - run.start_cycle,
            segments,
            tuple(run.limits),
            tuple(run.events),
            run.error,
        )
        self.last_result = result
        done, self._run_done = self._run_done, None
        if done is not None:  # Supervisor.run on another thread waits for this run
            self._thread_results[id(done)] = result
            done.set()

    # -- limits and trips -----------------------------------------------------------------------------
    def _act_on_limits(self, firings: list[Firing]) -> None:
        for f in firings:
            self._event("limit", f.message, f.as_data())
            if self._run is not None:
                self._run.limits.append(f)
        worst = most_severe(firings)
        assert worst is not None
        state = self.lifecycle.state
        if worst.action == "trip":
            if state in (State.TRIPPED, State.ESTOPPED):
                self._safe_outputs()  # already off; the limit is on record
            elif state is not State.OFF:
                self._end_run_as("tripped", worst.message)
                self._fire("trip", worst.message, worst)
        elif worst.action == "stop":
            if state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING):
                self._end_run_as("stopped", worst.message)
                self._fire("stop", worst.message, worst)
        elif worst.action == "hold":
            if state is State.RUNNING:
                self._fire("hold", worst.message, worst)

    def _safe_outputs(self) -> None:
        w = self._w
        w[W_FC] = w[W_VALVE] = w[W_SOL] = 0.0
        self._law_z[:] = 0.0

    def _estop(self, reason: str) -> None:
        self._end_run_as("estopped", reason)
        self._fire("estop", reason)
        self._safe_outputs()
        self._w[W_ACTIONS] = float(int(self._w[W_ACTIONS]) | _A_DISARM)

    # -- state changes ----------------------------------------------------------------------------------
    def _fire(self, trigger: str, reason: str, firing: Firing | None = None) -> None:
        """Fire ``trigger`` (TransitionError if the table refuses it), take the entry actions, record it."""
        old = self.lifecycle.state
        self.lifecycle.target(trigger)  # the refusal names what is allowed instead
        new_code = apply_transition(self._w, self._k, self._law_z, self._trans, self._entry, _T[trigger])
        new = State.from_code(int(new_code))
        self.lifecycle.state = new
        actions = int(self._w[W_ACTIONS])
        if actions & _A_ARM:  # the backend's outputs are enabled before this cycle's command
            self._w[W_ACTIONS] = float(actions & ~_A_ARM)
            self.backend.arm()
        self._state_event(old, new, trigger, reason, firing)

    def _sync_state(self) -> None:
        code = int(self._w[W_STATE])
        if code != self.lifecycle.state.code:
            self.lifecycle.state = State.from_code(code)

    def _state_event(self, old: State, new: State, trigger: str, reason: str, firing: Firing | None) -> None:
        data: dict[str, Any] = {"from": old.label, "to": new.label, "trigger": trigger, "reason": reason}
        if firing is not None:
            data["limit"] = firing.name
        text = f"{old.label} -> {new.label}: {reason}" if old is not new else f"still {new.label}: {reason}"
        self.lifecycle.state = new
        self._event("state", text, data)

    def _event(self, kind: str, message: str, data: dict[str, Any]) -> None:
        ev = self._pub.event(self.time_s, kind, self.lifecycle.state.label, message, data)
        if self._run is not None:
            self._run.events.append(ev)


class PendingRun:
    """A run queued on a loop that runs on its own thread: wait for its result."""

    def __init__(self, supervisor: Supervisor, accepted: Any, done: threading.Event) -> None:
        self._sup = supervisor
        self.accepted = accepted  # Future: the loop's answer to the request (TransitionError if refused)
        self.done = done

    def wait(self, poll_s: float = 0.05) -> RunResult:
        """The run's result once it ended (TransitionError if it was refused; ProcedureError, with the
        rig stopped safely, if the procedure failed; RigError if the loop itself ended)."""
        sup = self._sup
        while not self.done.wait(poll_s):
            if self.accepted.done() and self.accepted.exception() is not None:
                raise self.accepted.exception()
            if sup._thread is None or not sup._thread.is_alive():
                if self.accepted.done() and self.accepted.exception() is not None:
                    raise self.accepted.exception()
                raise RigError(f"the control loop ended during the run: {sup.thread_error!r}")
        result = sup._thread_results.pop(id(self.done))
        if result.status == "error" and result.error is not None:
            raise ProcedureError(f"procedure failed; the rig was stopped safely: {result.error}") from result.error
        return result


def _trigger_name(code: int) -> str:
    from rig.supervisor.lifecycle import TRIGGERS

    return TRIGGERS[code] if 0 <= code < len(TRIGGERS) else f"trigger {code}"
