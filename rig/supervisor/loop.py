"""The Supervisor: lifecycle, limits and interlocks, and the fixed-rate read / compute / write loop.

Each cycle: read a Sample; apply queued operator commands; advance the state's sequence (arming
checks, the procedure's setpoints, the stop ramp); run the force law where the loop is closed;
check every limit on the cycle's row and act (a trip makes this very cycle's command safe);
write the Command; publish the row. Lockstep backends run as fast as the machine allows and
deterministically; paced ones (or ``realtime=True``) follow rig.supervisor.pacing's absolute deadlines.

Safe state: force command zero, valve command zero, shutoff solenoid de-energised (bypass open).
However a run ends (completed, stopped, tripped, emergency stop, procedure error) the rig is
brought there, and the run's end is an event with its status and reason.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.backend import Backend, Command, Sample
from rig.channels import CONTROL_INDEX
from rig.errors import BackendError, ConfigError, ProcedureError, RigError, TransitionError
from rig.procedure.protocol import Segment, SegmentResult, Setpoint
from rig.stream import Event, Stream
from rig.supervisor.lifecycle import SAFE_STATES, Lifecycle, State
from rig.supervisor.limits import DetectorSpec, Firing, LimitChecker, limits_config, most_severe
from rig.supervisor.operator import CommandQueue, Operator, OperatorRequest
from rig.supervisor.pacing import Pacer, RealtimeSession, enter_realtime
from rig.supervisor.publisher import StreamPublisher
from rig.supervisor.runner import ProcedureRunner
from rig.supervisor.settings import SupervisorSettings, supervisor_settings

if TYPE_CHECKING:
    from rig.config import RigConfig

_I = CONTROL_INDEX
I_TIME, I_SEQ, I_FC, I_F = _I["time"], _I["seq"], _I["force_command"], _I["force"]
I_P1, I_P2, I_DP, I_PS, I_V = _I["p1"], _I["p2"], _I["dp"], _I["supply_pressure"], _I["velocity"]
I_XC, I_X, I_VALVE = _I["position_command"], _I["position"], _I["valve_command"]
I_LAW0, I_LAW1 = _I["V_I"], _I["Y"] + 1  # V_I, V_P, V_D, V_C, V_S, X, Y: law outputs 2..8
I_COMP, I_SOL, I_BYP, I_STATE = _I["speed_compensation"], _I["solenoid"], _I["bypass_open"], _I["state"]
I_PERIOD, I_LATE, I_COMPUTE = _I["period"], _I["lateness"], _I["compute"]
assert [n for n in _I if I_LAW0 <= _I[n] < I_LAW1] == ["V_I", "V_P", "V_D", "V_C", "V_S", "X", "Y"]

RUN_STATUSES = ("completed", "stopped", "tripped", "estopped", "error")
TIMING_LIMITS = ("act", "indicate")  # what overrun-kind limits do: their configured action, or only indicate
_STATUS_RANK = {"completed": 0, "stopped": 1, "error": 2, "tripped": 3, "estopped": 4}


@dataclass(frozen=True)
class RunResult:
    """How a run ended, and what happened in it."""

    status: str  # completed | stopped | tripped | estopped | error
    reason: str
    start_time_s: float
    end_time_s: float
    cycles: int
    segments: tuple[SegmentResult, ...] = ()
    limits: tuple[Firing, ...] = ()
    events: tuple[Event, ...] = ()
    error: BaseException | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == "completed"


@dataclass
class _Run:
    start_time_s: float
    start_cycle: int
    procedure: Any
    auto_run: bool
    status: str = ""
    reason: str = ""
    error: BaseException | None = None
    runner: ProcedureRunner | None = None
    limits: list[Firing] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def end_as(self, status: str, reason: str, error: BaseException | None = None) -> None:
        """Record why the run is ending; a more severe ending overrides a milder one."""
        if not self.status or _STATUS_RANK[status] > _STATUS_RANK[self.status]:
            self.status, self.reason = status, reason
            if error is not None:
                self.error = error


def _indicating(spec: DetectorSpec) -> DetectorSpec:
    """An overrun-kind detector that only indicates (timing_limits='indicate'); others unchanged."""
    return dataclasses.replace(spec, action="indicate") if spec.kind == "overrun" else spec


def _segment_parameters(seg: Segment) -> dict[str, Any]:
    """The segment as its table (what a procedure file would say), for the log's segment event: the
    report and the log reader take a segment's parameters from there, not by re-reading the procedure."""
    to_table = getattr(seg, "to_table", None)
    if to_table is None:
        return {}
    try:
        table = to_table()
    except Exception:  # noqa: BLE001 - a custom segment's own method: its parameters are not essential
        return {}
    return {str(k): v for k, v in table.items() if isinstance(v, (bool, int, float, str))}


def _toward(value: float, target: float, step: float) -> float:
    if value < target:
        return min(target, value + step)
    return max(target, value - step)


class Supervisor:
    """Runs the rig through one backend; whatever happens it ends in the safe state and says why."""

    def __init__(
        self,
        config: RigConfig,
        backend: Backend,
        *,
        stream: Stream | None = None,
        law: Any = None,
        realtime: bool | None = None,
        settings: SupervisorSettings | None = None,
        pacer_factory: Any = None,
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
        self.limits = LimitChecker(specs)
        if law is None:
            from rig.control.law import AdaptiveForceLaw

            law = AdaptiveForceLaw.from_config(config)
        self.law = law
        self._law_array = getattr(law, "step_array", None)
        self.rate_Hz = float(config.control.rate_Hz)
        self.period_s = 1.0 / self.rate_Hz
        self.realtime = bool(backend.paced if realtime is None else realtime)
        self._pacer_factory = pacer_factory or (lambda: Pacer(self.rate_Hz, spin_s=self.settings.spin_s))
        self.pacer: Pacer | None = None
        self.lifecycle = Lifecycle()
        self._commands = CommandQueue()
        self.operator = Operator(self._commands)
        self._area = config.actuator.area_m2
        self._max_force = config.actuator.max_force_N
        self._vlim = config.control.valve_command_limit
        self._truth_fn = getattr(backend, "truth_row", None)
        self._pub = StreamPublisher(self.stream, self.settings.block_rows, self._truth_fn is not None)
        self._row = np.zeros(len(CONTROL_INDEX))
        self._loop_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._shutdown = threading.Event()
        self._has_trip_limits = any(d.action == "trip" for d in self.limits.detectors)
        self.cycle = 0
        self.time_s = 0.0
        self.last_result: RunResult | None = None
        self.last_sample: Sample | None = None
        self.realtime_notes: list[str] = []
        self._reset_outputs()
        self._xc: float | None = None
        self._comp = bool(config.speed_compensation.enabled)
        self._t0_ns: int | None = None
        self._state_t = 0.0
        self._phase = ""
        self._phase_t = 0.0
        self._ramp_in = False
        self._disarm_after_write = False
        self._run: _Run | None = None
        self.thread_error: BaseException | None = None

    # -- public ----------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.lifecycle.state

    def open(self) -> None:
        """Connect the backend: off -> ready."""
        self.lifecycle.target("open")
        self.backend.open()
        self.cycle = 0
        self._t0_ns = None
        self.limits.reset()
        self._reset_outputs()
        self._xc = None
        self._transition("open", "backend opened")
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
            self._transition("close", "supervisor closed")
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
        """Publish the partial sample block now."""
        self._pub.flush()

    def run(self, procedure: Iterable[Segment], *, max_cycles: int | None = None, name: str | None = None) -> RunResult:
        """Arm, run ``procedure``, then stop safely; returns how it ended (for scripts).

        Blocks the calling thread, which becomes the control loop; operator commands from other
        threads (hold, resume, stop, estop) still apply. ``max_cycles`` stops the run (status
        'stopped') after that many cycles, a guard for unattended scripts.
        """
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
            self._enter_arming("run requested")
            start = self.cycle
            while self._run is not None:
                if (
                    max_cycles is not None
                    and self.cycle - start >= max_cycles
                    and self.state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING)
                ):
                    self._run.end_as("stopped", f"max_cycles {max_cycles} reached")
                    self._transition("stop", f"max_cycles {max_cycles} reached")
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
                grace = self._max_force / s.disarm_ramp_rate_N_s + s.disarm_settle_s + s.disarm_timeout_s + 1.0
                shutdown_at: float | None = None
                while True:
                    if self._shutdown.is_set():
                        if self.state in SAFE_STATES and self._run is None:
                            break
                        if shutdown_at is None:
                            shutdown_at = self.time_s
                            if self.lifecycle.can("stop"):
                                self._end_run_as("stopped", "supervisor shutting down")
                                self._transition("stop", "supervisor shutting down")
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
        self._safe_outputs()
        xc = self._xc if self._xc is not None else 0.0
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
                self._transition("estop", reason)
            elif self.state not in (State.TRIPPED, State.ESTOPPED, State.OFF):
                self._end_run_as("tripped" if isinstance(exc, BackendError) else "error", reason, exc)
                self._transition("trip", f"loop failed: {reason}")
            self._event(
                "error", f"control loop failed, rig made safe: {reason}", {"error": reason, "type": type(exc).__name__}
            )
            if self._run is not None:
                self._finish_run()
            self._pub.flush()
        except Exception:  # noqa: BLE001 - never mask the original failure
            pass

    def _cycle(self) -> None:
        pacer = self.pacer if self.realtime else None
        if pacer is not None:
            timing = pacer.wait()
            if self._t0_ns is None:
                self._t0_ns = timing.start_ns - round(self.cycle * self.period_s * 1e9)
            t = (timing.start_ns - self._t0_ns) / 1e9
            period, lateness = timing.period_s, timing.lateness_s
            c0 = timing.start_ns
        else:
            t = self.cycle * self.period_s
            period, lateness = self.period_s, 0.0
            c0 = time.perf_counter_ns()
        self.time_s = t

        sample = self.backend.read()
        self.last_sample = sample
        pub = self._pub
        row = self._row
        truth = self._truth_fn() if self._truth_fn is not None else None
        p1, p2, vel = sample.p1_Pa, sample.p2_Pa, sample.velocity_m_s
        force = self._area * (p1 - p2)
        if self._xc is None:
            self._xc = sample.position_m if math.isfinite(sample.position_m) else 0.0

        for req in self._commands.drain():
            self._apply_request(req)

        self._sequence(sample, force)
        state = self.lifecycle.state

        law_on = self._solenoid and state.force_loop_active
        if law_on:
            if self._law_array is not None:
                out = self._law_array(self._fc, p1, p2, vel, self._comp)
                valve = float(out[0])
                row[I_LAW0:I_LAW1] = out[2:9]
            else:
                o = self.law.step(self._fc, p1, p2, vel, self._comp)
                valve = o.valve_command
                row[I_LAW0:I_LAW1] = (o.V_I, o.V_P, o.V_D, o.V_C, o.V_S, o.X, o.Y)
            if not math.isfinite(valve):
                valve = 0.0
            elif valve > self._vlim:
                valve = self._vlim
            elif valve < -self._vlim:
                valve = -self._vlim
        else:
            valve = 0.0
            row[I_LAW0:I_LAW1] = 0.0
        self._valve = valve

        row[I_TIME] = t
        row[I_SEQ] = sample.seq
        row[I_F] = force
        row[I_P1] = p1
        row[I_P2] = p2
        row[I_DP] = p1 - p2
        row[I_PS] = sample.supply_pressure_Pa
        row[I_V] = vel
        row[I_X] = sample.position_m
        row[I_BYP] = 1.0 if sample.bypass_open else 0.0
        row[I_PERIOD] = period
        row[I_LATE] = lateness
        self._fill_commands(row)
        row[I_STATE] = state.code

        firings = self.limits.check(row, state, sample.status)
        if firings:
            self._act_on_limits(firings)
            self._fill_commands(row)
            row[I_STATE] = self.lifecycle.state.code

        self.backend.write(Command(self.cycle, self._valve, self._solenoid, self._xc))
        if self._disarm_after_write:
            self._disarm_after_write = False
            self.backend.disarm()
        if self._run is not None and self._run.runner is not None and self.state is State.RUNNING:
            self._run.runner.record(self._fc, force)

        if pacer is not None:
            row[I_COMPUTE] = pacer.cycle_done()
        else:
            row[I_COMPUTE] = (time.perf_counter_ns() - c0) / 1e9
        pub.commit(row, truth)
        self.cycle += 1
        if self._run is not None and self.state in (State.READY, State.TRIPPED, State.ESTOPPED):
            self._finish_run()

    def _fill_commands(self, row: np.ndarray) -> None:
        row[I_FC] = self._fc
        row[I_XC] = self._xc
        row[I_VALVE] = self._valve
        row[I_COMP] = 1.0 if self._comp else 0.0
        row[I_SOL] = 1.0 if self._solenoid else 0.0

    def _reset_outputs(self) -> None:
        self._fc = 0.0
        self._valve = 0.0
        self._solenoid = False

    # -- per-state sequence ----------------------------------------------------------------------
    def _sequence(self, sample: Sample, force: float) -> None:
        state = self.lifecycle.state
        s = self.settings
        t = self.time_s
        if state is State.RUNNING:
            self._running_step()
        elif state is State.HOLDING:
            if s.hold_timeout_s > 0 and t - self._state_t >= s.hold_timeout_s:
                reason = f"held longer than hold_timeout_s = {s.hold_timeout_s:g} s"
                self._end_run_as("stopped", reason)
                self._transition("stop", reason)
        elif state is State.ARMED:
            self._fc = 0.0
            if self._run is not None and self._run.auto_run and self._run.runner is None:
                self._operator_event("run", True, "run (procedure waiting for armed)", "script")
                self._start_running("armed with a procedure waiting")
        elif state is State.ARMING:
            self._arming_step(sample)
        elif state is State.STOPPING:
            self._stopping_step(sample)

    def _running_step(self) -> None:
        run = self._run
        assert run is not None and run.runner is not None
        runner = run.runner
        try:
            sp = runner.step()
        except ProcedureError as exc:
            self._event("procedure", f"procedure error: {exc}", {"error": str(exc)})
            self._end_run_as("error", str(exc), exc)
            self._transition("stop", f"procedure error: {exc}")
            return
        seg = runner.started_segment
        if seg is not None:
            if seg.speed_compensation is not None:
                self._comp = bool(seg.speed_compensation)
            self._event(
                "segment",
                f"segment {runner.index}: {seg.name} ({seg.kind}, {seg.duration_s:g} s)",
                {
                    "index": runner.index,
                    "name": seg.name,
                    "kind": seg.kind,
                    "duration_s": float(seg.duration_s),
                    "speed_compensation": self._comp,
                    "max_frequency_Hz": float(getattr(seg, "max_frequency_Hz", 0.0) or 0.0),
                    "parameters": _segment_parameters(seg),
                },
            )
        if sp is None:
            self._end_run_as("completed", "procedure completed")
            self._transition("complete", "procedure completed")
            return
        target = max(-self._max_force, min(self._max_force, sp[0]))
        if self._ramp_in:
            self._fc = _toward(self._fc, target, self.settings.force_ramp_rate_N_s * self.period_s)
            if self._fc == target:
                self._ramp_in = False
        else:
            self._fc = target
        self._xc = sp[1]

    def _arming_step(self, sample: Sample) -> None:
        s = self.settings
        ok_p = sample.p1_Pa >= s.arm_min_line_pressure_Pa and sample.p2_Pa >= s.arm_min_line_pressure_Pa
        ok_s = sample.supply_pressure_Pa >= s.arm_min_supply_pressure_Pa
        ok_b = not sample.bypass_open
        if ok_p and ok_s and ok_b:
            self._transition(
                "armed",
                f"armed after {self.time_s - self._state_t:.3f} s: line pressures "
                f"{sample.p1_Pa / 1e6:.2f} / {sample.p2_Pa / 1e6:.2f} MPa, bypass closed",
            )
            return
        if self.time_s - self._state_t >= s.arm_timeout_s:
            causes = []
            if not ok_s:
                causes.append(
                    f"supply pressure {sample.supply_pressure_Pa:.4g} Pa below {s.arm_min_supply_pressure_Pa:g} Pa"
                )
            if not ok_p:
                causes.append(
                    f"line pressures p1 {sample.p1_Pa:.4g} Pa, p2 {sample.p2_Pa:.4g} Pa "
                    f"(need {s.arm_min_line_pressure_Pa:g} Pa each)"
                )
            if not ok_b:
                causes.append("bypass valves still open")
            value = sample.supply_pressure_Pa if not ok_s else (min(sample.p1_Pa, sample.p2_Pa) if not ok_p else 1.0)
            thr = s.arm_min_supply_pressure_Pa if not ok_s else (s.arm_min_line_pressure_Pa if not ok_p else 0.0)
            channel = "supply_pressure" if not ok_s else ("p1" if not ok_p else "bypass_open")
            msg = f"arm_timeout: not armed after {s.arm_timeout_s:g} s: {'; '.join(causes)} -> trip"
            self._act_on_limits([Firing("arm_timeout", "interlock", channel, "trip", float(value), float(thr), msg)])

    def _stopping_step(self, sample: Sample) -> None:
        s = self.settings
        t = self.time_s
        if self._phase == "ramp":
            self._fc = _toward(self._fc, 0.0, s.disarm_ramp_rate_N_s * self.period_s)
            if self._fc == 0.0:
                self._phase, self._phase_t = "settle", t
        if self._phase == "settle" and t - self._phase_t >= s.disarm_settle_s:
            self._release()
        if self._phase == "release":
            bypass_ok = sample.bypass_open
            supply_ok = sample.supply_pressure_Pa < s.safe_supply_pressure_Pa
            if bypass_ok and supply_ok:
                self._transition(
                    "stopped", f"de-energised: bypass open, supply {sample.supply_pressure_Pa / 1e6:.2f} MPa"
                )
            elif t - self._phase_t >= s.disarm_timeout_s:
                if not supply_ok:
                    f = Firing(
                        "shutoff_response",
                        "interlock",
                        "supply_pressure",
                        "trip",
                        float(sample.supply_pressure_Pa),
                        s.safe_supply_pressure_Pa,
                        f"shutoff_response: supply pressure {sample.supply_pressure_Pa:.4g} Pa still above "
                        f"{s.safe_supply_pressure_Pa:g} Pa {s.disarm_timeout_s:g} s after de-energising "
                        "the shutoff valve -> trip",
                    )
                else:
                    f = Firing(
                        "bypass_response",
                        "interlock",
                        "bypass_open",
                        "trip",
                        0.0,
                        1.0,
                        f"bypass_response: bypass valves not open {s.disarm_timeout_s:g} s after "
                        "de-energising the shutoff valve -> trip",
                    )
                self._act_on_limits([f])

    def _release(self) -> None:
        """De-energise the shutoff valve: the bypass opens and the force loop is opened."""
        self._fc = 0.0
        self._solenoid = False
        self._valve = 0.0
        self.law.reset()
        self._phase, self._phase_t = "release", self.time_s
        self._event("info", "shutoff valve de-energised", {"phase": "release"})

    # -- operator ---------------------------------------------------------------------------------
    def _apply_request(self, req: OperatorRequest) -> None:
        cmd = req.command
        try:
            msg = self._operator_command(req)
        except TransitionError as exc:
            self._operator_event(cmd, False, str(exc), req.source)
            req.future.set_exception(exc)
        except RigError as exc:  # e.g. a procedure refused when its runner was built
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
        lc.target(cmd)
        sample = self.last_sample
        if cmd == "arm":
            self._check_can_arm()
            self._operator_event(cmd, True, "arm", src)
            self._enter_arming("operator arm")
            return "arming: shutoff valve energised"
        if cmd == "run":
            if req.procedure is None:
                raise TransitionError("run refused: no procedure given")
            self._begin_run(req.procedure, auto_run=False, source=src)
            self._operator_event(cmd, True, "run", src)
            self._start_running("operator run")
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
            self._transition("reset", f"reset by {src}")
            return "reset: ready"
        self._operator_event(cmd, True, cmd, src)
        if cmd in ("stop", "disarm"):
            self._end_run_as("stopped", f"{cmd} by {src}")
        self._transition(cmd, f"{cmd} by {src}")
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
        try:
            iter(procedure)
        except TypeError:
            raise ProcedureError(f"procedure {procedure!r}: not an iterable of segments") from None
        name = (
            name or getattr(procedure, "name", None) or getattr(procedure, "__name__", None) or type(procedure).__name__
        )
        self._run = _Run(self.time_s, self.cycle, procedure, auto_run)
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

    def _start_running(self, reason: str) -> None:
        run = self._run
        assert run is not None
        assert self._xc is not None
        run.runner = ProcedureRunner(run.procedure, self.rate_Hz, Setpoint(self._fc, self._xc))
        self._ramp_in = True
        self._transition("run", reason)

    def _end_run_as(self, status: str, reason: str, error: BaseException | None = None) -> None:
        if self._run is not None:
            self._run.end_as(status, reason, error)

    def _finish_run(self) -> None:
        run = self._run
        assert run is not None
        if run.runner is not None and not run.runner.finished:
            run.runner.abort()
        if not run.status:
            run.end_as("stopped", f"ended in state {self.state.label}")
        segments = tuple(run.runner.results) if run.runner is not None else ()
        data = {
            "status": run.status,
            "reason": run.reason,
            "duration_s": self.time_s - run.start_time_s,
            "cycles": self.cycle - run.start_cycle,
            "segments": len(segments),
        }
        self._event("run_end", f"run {run.status}: {run.reason}", data)
        self._run = None
        self.last_result = RunResult(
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
                self._trip(worst)
        elif worst.action == "stop":
            if state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING):
                self._end_run_as("stopped", worst.message)
                self._transition("stop", worst.message, worst)
        elif worst.action == "hold":
            if state is State.RUNNING:
                self._transition("hold", worst.message, worst)

    def _safe_outputs(self) -> None:
        self._reset_outputs()
        self.law.reset()
        self._ramp_in = False

    def _trip(self, firing: Firing) -> None:
        self._safe_outputs()
        self._end_run_as("tripped", firing.message)
        self._transition("trip", firing.message, firing)
        self._disarm_after_write = True

    def _estop(self, reason: str) -> None:
        self._safe_outputs()
        self._end_run_as("estopped", reason)
        self._transition("estop", reason)
        self._disarm_after_write = True

    # -- state changes ----------------------------------------------------------------------------------
    def _enter_arming(self, reason: str) -> None:
        self.lifecycle.target("arm")
        self.backend.arm()
        self.law.reset()
        self._fc = 0.0
        self._valve = 0.0
        self._solenoid = True
        self._transition("arm", reason)

    def _transition(self, trigger: str, reason: str, firing: Firing | None = None) -> None:
        old, new = self.lifecycle.fire(trigger)
        self._state_t = self.time_s
        if new is State.STOPPING and old is not State.STOPPING:
            if self._run is not None and self._run.runner is not None:
                self._run.runner.abort()
            self._ramp_in = False
            self._phase, self._phase_t = (
                ("ramp", self.time_s)
                if self._solenoid and old is not State.ARMING
                else ("settle", self.time_s - self.settings.disarm_settle_s)
            )
        elif new is State.ARMED:
            self._fc = 0.0
            self.law.reset()
        elif new in (State.READY, State.OFF):
            self._safe_outputs()
            if old is State.STOPPING:
                self._disarm_after_write = True
        elif new in (State.TRIPPED, State.ESTOPPED):
            if self._run is not None and self._run.runner is not None:
                self._run.runner.abort()
        data: dict[str, Any] = {"from": old.label, "to": new.label, "trigger": trigger, "reason": reason}
        if firing is not None:
            data["limit"] = firing.name
        text = f"{old.label} -> {new.label}: {reason}" if old is not new else f"still {new.label}: {reason}"
        self._event("state", text, data)

    def _event(self, kind: str, message: str, data: dict[str, Any]) -> None:
        ev = self._pub.event(self.time_s, kind, self.lifecycle.state.label, message, data)
        if self._run is not None:
            self._run.events.append(ev)
