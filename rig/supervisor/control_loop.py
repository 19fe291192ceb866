"""The control loop: the 1 kHz read / compute / write cycle and everything it owns, behind its rings.

It runs in a process of its own (rig.supervisor.loop_main) or, for a backend object that cannot
cross a process boundary (tests, tools), on a thread of the front end's process; either way it
talks to the world only through its channel set (rig.supervisor.channel_set): rows into the sample
ring, events into the event ring, setpoints from the setpoint ring, operator commands and their
replies over the command channel, its heartbeat and its status.

Each cycle: read the sample into an array; apply waiting commands; run the compiled cycle
(rig.supervisor.kernel: the state's sequence, the procedure's setpoint, the force law, the row);
check every limit on the row and act (a trip makes this very cycle's command safe); write the
command; publish the row. What the compiled cycle did by itself (a state change, a segment's start
or end, the release of the shutoff valve) it leaves in a record that this module turns into events.

Pacing: ``paced`` follows absolute wall-clock deadlines (hardware; the simulator in the terminal UI)
and cycles all the time; ``free`` cycles as fast as it can all the time; ``lockstep`` cycles only
on demand (a run started with ``drive``, or cycles granted by ``step``), as fast as it can, and
waits for the setpoint stream and for the recorder, so a lockstep run is deterministic. The front
end and the recorder are watched: if the front end goes silent the loop stops the rig safely and
ends; if the recorder goes silent during a recorded run, the run is stopped (its log is lost).

Safe state: force command zero, valve command zero, shutoff solenoid de-energised (bypass open).
However a run ends (completed, stopped, tripped, emergency stop, procedure error) the rig is
brought there, and the run's end is an event with its status and reason.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.backend import Backend, Command
from rig.channels import CONTROL_INDEX, TRUTH_CHANNELS
from rig.control.law import AdaptiveForceLaw
from rig.errors import BackendError, ConfigError, RigError, TransitionError
from rig.stream import Event
from rig.supervisor import interlocks
from rig.supervisor.channel_set import SETPOINT_READER, ChannelSet
from rig.supervisor.frames import FrameTap
from rig.supervisor.heartbeats import silence_allowed_s
from rig.supervisor.kernel import apply_transition, commit_row, cycle_step, fill_commands
from rig.supervisor.lifecycle import (
    OPERATOR_TRIGGERS,
    SAFE_STATES,
    TRIGGER_CODE,
    TRIGGERS,
    EntryAction,
    Lifecycle,
    State,
    entry_array,
    transition_array,
)
from rig.supervisor.limits import DetectorSpec, Firing, LimitChecker, limits_config, most_severe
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
    M_PS,
    M_STATUS,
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
    W_TAPER_END_T,
    W_TT,
    W_VALVE,
    W_WAIT_SP,
    W_XC,
    new_workspace,
)
from rig.supervisor.pacing import Pacer, RealtimeSession, enter_realtime
from rig.supervisor.runs import RunRecord
from rig.supervisor.settings import SupervisorSettings, supervisor_settings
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

I_COMPUTE = CONTROL_INDEX["compute"]
PACINGS = ("paced", "lockstep", "free")
TIMING_LIMITS = ("act", "indicate")  # what overrun-kind limits do: their configured action, or only indicate
STATUS_EVERY = 16  # cycles between two status rows and heartbeats
WATCH_EVERY = 64  # cycles between two looks at the front end's and the recorder's heartbeats
IDLE_POLL_S = 2e-4  # an idle lockstep loop looks for commands this often, for IDLE_FAST_S after the last
IDLE_FAST_S = 0.1  # ... command or cycle (a script stepping the loop command by command stays quick)
IDLE_SLOW_POLL_S = 2e-3  # then this often: an idle loop costs next to no CPU (commands wait <= 2 ms)
IDLE_WATCH_S = 0.01  # an idle loop looks at its peers' heartbeats this often (each look reads /proc)
WAIT_POLL_S = 5e-5  # a lockstep loop waiting for setpoints or the recorder looks this often
BEAT_NS = 2_000_000  # at most one heartbeat (and status row) per 2 ms
_T = TRIGGER_CODE
_A_ARM, _A_DISARM = EntryAction.ARM_BACKEND.bit, EntryAction.DISARM_BACKEND.bit


def _indicating(spec: DetectorSpec) -> DetectorSpec:
    """An overrun-kind detector that only indicates (timing_limits='indicate'); others unchanged."""
    return dataclasses.replace(spec, action="indicate") if spec.kind == "overrun" else spec


def loop_detectors(config: RigConfig, timing_limits: str) -> tuple[tuple[DetectorSpec, ...], tuple[str, ...]]:
    """The detectors the loop checks, and those timing_limits='indicate' relaxed (by name)."""
    if timing_limits not in TIMING_LIMITS:
        raise ConfigError(f"Supervisor: timing_limits = {timing_limits!r}: expected one of {', '.join(TIMING_LIMITS)}")
    specs = limits_config(config).detector
    if timing_limits != "indicate":
        return tuple(specs), ()
    relaxed = tuple(d.name for d in specs if d.kind == "overrun" and d.action != "indicate")
    return tuple(_indicating(d) for d in specs), relaxed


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


class LoopEnded(RigError):
    """The loop was told to close, or lost its front end: it has made the rig safe and stops."""


class ControlLoop:
    """The cycle and its state, driven through a channel set; whatever happens it ends safe and says why."""

    def __init__(
        self,
        config: RigConfig,
        backend: Backend,
        channels: ChannelSet,
        *,
        pacing: str = "lockstep",
        settings: SupervisorSettings | None = None,
        pacer_factory: Callable[[], Pacer] | None = None,
        timing_limits: str = "act",
        law: AdaptiveForceLaw | None = None,
    ) -> None:
        if pacing not in PACINGS:
            raise ConfigError(f"control loop: pacing = {pacing!r}: expected one of {', '.join(PACINGS)}")
        self.config = config
        self.backend = backend
        self.cs = channels
        # A backend with a bus (CAN) hands its raw frames to the recorder's bus capture through the
        # frames ring; the tap pushes a row and never waits.
        self._frame_tap: FrameTap | None = None
        if channels.frames is not None and hasattr(backend, "frame_tap"):
            self._frame_tap = FrameTap(channels.frames)
            backend.frame_tap = self._frame_tap
        self.pacing = pacing
        self.settings = settings if settings is not None else supervisor_settings(config)
        self.timing_limits = timing_limits
        specs, self.relaxed_limits = loop_detectors(config, timing_limits)
        self.limits = LimitChecker(specs, rate_Hz=config.control.rate_Hz)
        self.law = law if law is not None else AdaptiveForceLaw.from_config(config)
        self.rate_Hz = float(config.control.rate_Hz)
        self.period_s = 1.0 / self.rate_Hz
        self._pacer_factory = pacer_factory or (lambda: Pacer(self.rate_Hz, spin_s=self.settings.spin_s))
        self.pacer: Pacer | None = None
        self.lifecycle = Lifecycle()
        # The cycle's arrays (rig.supervisor.outputs): nothing below is allocated per cycle.
        self._w = new_workspace()
        self._k = settings_array(config, self.settings)
        self._meas = np.zeros(N_MEASUREMENT)
        self._cmd = np.zeros(N_COMMAND)
        # The row: the control channels, then (a simulator) the true plant values, published together.
        self._has_truth = bool(backend.has_truth) and channels.samples.width > len(CONTROL_INDEX)
        self._row = np.zeros(channels.samples.width)
        self._truth_view = self._row[len(CONTROL_INDEX) : len(CONTROL_INDEX) + len(TRUTH_CHANNELS)]
        self._control_row = self._row[: len(CONTROL_INDEX)]
        self._log = np.zeros((LOG_ROWS, LOG_WIDTH))
        self._trans = transition_array()
        self._entry = entry_array()
        self._law_k, self._law_z, self._law_out = self.law.arrays()
        self._sp_row = np.zeros(channels.setpoints.width)
        # The rings.
        self._samples = channels.samples
        self._sample_writer = channels.samples.writer()
        self._s_hdr, self._s_data = channels.samples.header, channels.samples.data
        self._events = channels.events.writer()
        self._server = channels.commands.server()
        self._sp_reader = channels.setpoints.reader(SETPOINT_READER, blocking=True, start="oldest")
        self._sp_hdr, self._sp_data = channels.setpoints.header, channels.setpoints.data
        assert self._sp_reader.slot is not None
        self._sp_slot = int(self._sp_reader.slot)
        self._hb = channels.heartbeats
        self._hb.join("loop")
        self._status_ring = channels.status
        self._status_writer = self._status_ring.writer() if self._status_ring is not None else None
        self._status = np.zeros(status_width(len(specs)))
        self._has_trip_limits = any(d.action == "trip" for d in self.limits.detectors)
        self._held_by: str | None = None  # the hold-action limit a hold in progress came from
        self._fault_notes: list[tuple[float, str, dict[str, Any]]] = []  # (loop time, fault, fields) to name
        self._faults_seen = 0
        self.cycle = 0
        self.time_s = 0.0
        self._w[W_COMP] = 1.0 if config.speed_compensation.enabled else 0.0
        self._t0_ns: int | None = None
        self._run: RunRecord | None = None
        self._runs = 0
        self._drive = False  # lockstep: cycle until the run (and its tail) ends
        self._tail_until: float | None = None
        self._grants = 0  # lockstep: cycles still to run for step requests
        self._step_waiters: list[tuple[int, int]] = []  # (request id, cycle count to reach)
        self._segments: dict[int, dict[str, Any]] = {}  # the running stream's segments, as the front end told
        self._procedure_error = ""
        self._max_cycles: int | None = None
        self._recorded = False
        self._front_seen = False
        self._quit = False
        self._free = False  # a lockstep loop told to cycle all the time (its front end's start_thread)
        self.failure: BaseException | None = None  # what ended the cycling (the rig was made safe first)
        self._shutting_down: float | None = None  # the loop time a shutdown was asked at
        self._shutdown_why = ""  # set by a signal handler: shut down at the next period
        self._end_after_shutdown = True
        self._autorun_reason = "armed with a procedure waiting"
        self._last_beat_ns = 0
        self._busy_at = time.monotonic()  # last command or cycle (the idle poll is quick for a while after)
        self._watched_at = 0.0  # last look at the peers' heartbeats while idle
        self._recorder_grace_s = silence_allowed_s(self.settings.recorder_grace_s, self.pacing)
        self._front_grace_s = silence_allowed_s(self.settings.front_end_grace_s, self.pacing)
        self._stale_ns = int(self._recorder_grace_s * 1e9)

    # -- state ------------------------------------------------------------------------------------
    @property
    def state(self) -> State:
        return self.lifecycle.state

    @property
    def active(self) -> bool:
        """Whether the loop runs cycles now (paced and free always; lockstep on demand)."""
        if self.pacing != "lockstep" or self._free:
            return True
        return self._drive or self._grants > 0

    # -- life -------------------------------------------------------------------------------------
    def serve(self) -> None:
        """Open, cycle until told to close (or the front end is lost), then close; the rig ends safe."""
        session: RealtimeSession | None = None
        try:
            session = self._enter_realtime()
            self.open()
            cycling = False
            while not self._quit:
                if self.active and self.failure is None:
                    cycling = True
                    try:
                        self._guarded_cycle()
                    except LoopEnded:
                        raise
                    except BaseException as exc:  # noqa: BLE001 - the rig is safe; the loop stays to say so
                        self.failure = exc
                        if self._tail_until is not None:  # no tail without cycles
                            self._tail_done()
                else:
                    if cycling:  # the first idle turn after cycles: the idle poll starts quick
                        cycling = False
                        self._busy_at = time.monotonic()
                    self._idle()
        finally:
            if session is not None:
                session.restore()
            self._close_backend()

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
        self._schedule_faults()
        # One cycle in ready, so the status has a sample (the position setpoint to start a run from).
        self._guarded_cycle()
        self._write_status()

    def _close_backend(self) -> None:
        try:
            if self.state not in (State.OFF,) and self.failure is None:
                if self.state not in SAFE_STATES:
                    self._estop("supervisor closed")
                    try:
                        self._guarded_cycle()
                    except BaseException:  # noqa: BLE001 - the rig is made safe by _fail_safe
                        pass
                self._fire("close", "supervisor closed")
        finally:
            self._write_status()
            try:
                self.backend.disarm()
            finally:
                try:
                    self.backend.close()
                finally:
                    self._hb.leave("loop")
                    self._sample_writer.close()

    def _enter_realtime(self) -> RealtimeSession:
        if self.pacing != "paced":
            return RealtimeSession([], [])
        session = enter_realtime(self.settings)
        self.pacer = self._pacer_factory()
        for note in session.notes:
            self._event(
                "info",
                f"realtime: {note.message}",
                {"realtime": note.feature, "granted": note.granted, "method": self.pacer.method},
            )
        return session

    def _idle(self) -> None:
        """Lockstep with nothing to do: wait for a command, keep the heartbeat and the watch going.
        What a command does now belongs to the next cycle, so it is timed as that cycle."""
        if self.pacing == "lockstep" and self.failure is None:
            self.time_s = self._w[W_T] = self.cycle * self.period_s
        self._beat()
        if self._shutdown_why and self._shutting_down is None:
            self._command("shutdown", {"source": self._shutdown_why}, -1)
            return
        now = time.monotonic()
        if self._server.pending:
            self._drain()
            self._busy_at = now
            return
        if now - self._watched_at >= IDLE_WATCH_S:
            self._watched_at = now
            self._watch()
        time.sleep(IDLE_POLL_S if now - self._busy_at < IDLE_FAST_S else IDLE_SLOW_POLL_S)

    # -- the cycle -------------------------------------------------------------------------------
    def _guarded_cycle(self) -> None:
        """One cycle; if anything escapes it (backend error, bug, Ctrl-C) the rig is made safe first."""
        try:
            self._cycle()
        except LoopEnded:
            raise
        except BaseException as exc:
            self._fail_safe(exc)
            raise

    def _fail_safe(self, exc: BaseException) -> None:
        w = self._w
        self._safe_outputs()
        xc = float(w[W_XC]) if math.isfinite(w[W_XC]) else 0.0

        def write_safe() -> None:
            self.backend.write(Command(self.cycle, 0.0, False, xc))

        actions: tuple[Callable[[], None], ...] = (write_safe, self.backend.disarm)
        for action in actions:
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
                self._end_run_as("tripped" if isinstance(exc, BackendError) else "error", reason)
                self._fire("trip", f"loop failed: {reason}")
            self._event(
                "error",
                f"control loop failed, rig made safe: {reason}",
                {"error": reason, "type": type(exc).__name__, "backend": isinstance(exc, BackendError)},
            )
            if self._run is not None:
                self._finish_run()
            self._write_status()
        except Exception:  # noqa: BLE001 - never mask the original failure
            pass

    def _cycle(self) -> None:
        w = self._w
        pacer = self.pacer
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
        if self._has_truth:
            self.backend.truth_row_into(self._truth_view)

        if self._server.pending:
            self._drain()

        row = self._row
        now_ns = time.monotonic_ns()
        req_bits = self._kernel(now_ns)
        while req_bits & REQ_WAIT_SETPOINT:
            self._wait_setpoints()
            now_ns = time.monotonic_ns()
            req_bits = self._kernel(now_ns)
        if req_bits & REQ_LOG:
            self._read_log()

        if self._fault_notes and t >= self._fault_notes[0][0]:
            self._faults_started(t)
        firings = self.limits.check(self._control_row, self.lifecycle.state, int(self._meas[M_STATUS]))
        if firings:
            self._act_on_limits(firings)
            fill_commands(w, row)
        if self._held_by is not None:
            self._escalate_hold()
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

        compute = pacer.cycle_done() if pacer is not None else (time.perf_counter_ns() - start_ns) / 1e9
        wait = self.pacing == "lockstep"
        while not commit_row(row, compute, self._s_hdr, self._s_data, wait, now_ns, self._stale_ns):
            self._wait_recorder()
            now_ns = time.monotonic_ns()
        self.cycle += 1
        w[W_CYCLE] = self.cycle
        if self._grants > 0:
            self._grants -= 1
        if self.cycle % STATUS_EVERY == 0:
            self._beat()
            if self.cycle % WATCH_EVERY == 0:
                self._watch()
        if self._shutdown_why and self._shutting_down is None:
            self._command("shutdown", {"source": self._shutdown_why}, -1)
        if self._shutting_down is not None:
            self._shutdown_step()
        run = self._run
        if run is not None:
            if self._max_cycles is not None and self.cycle - run.start_cycle >= self._max_cycles:
                self._max_cycles_reached()
            if self.state in (State.READY, State.TRIPPED, State.ESTOPPED):
                self._finish_run()
        elif self._tail_until is not None and t >= self._tail_until:
            self._tail_done()
        if self._step_waiters:  # last: everything this cycle published is out before the answer
            self._answer_steps()

    def _kernel(self, now_ns: int) -> int:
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
            self._sp_hdr,
            self._sp_data,
            self._sp_slot,
            now_ns,
            self._sp_row,
        )
        return int(bits)

    def _wait_setpoints(self) -> None:
        """Lockstep: the cycle needs the stream's next row; wait for it (commands still apply)."""
        reader = self._sp_reader
        while reader.available == 0:
            self._beat()
            if self._server.pending:
                self._drain()
                if self._run is None or self.state not in (State.ARMED, State.RUNNING):
                    return  # a command ended the wait (stop, estop): the cycle goes on without a row
            self._watch()
            time.sleep(WAIT_POLL_S)

    def _wait_recorder(self) -> None:
        """Lockstep: the recorder has not read the oldest row yet; wait for it (it is alive: the room
        check ignores a reader whose last read is older than the recorder's grace)."""
        self._beat()
        if self._server.pending:
            self._drain()
        time.sleep(WAIT_POLL_S)

    # -- heartbeats, status, the watch over the peers -----------------------------------------------
    def _beat(self) -> None:
        now = time.monotonic_ns()
        if now - self._last_beat_ns < BEAT_NS:
            return
        self._last_beat_ns = now
        self._hb.beat("loop")
        self._write_status()

    def _write_status(self) -> None:
        if self._status_writer is None:
            return
        s, w = self._status, self._w
        s[ST_CYCLE] = self.cycle
        s[ST_TIME] = self.time_s
        s[ST_STATE] = self.lifecycle.state.code
        s[ST_XC] = w[W_XC]
        s[ST_RUN] = self._runs
        s[ST_RUN_ACTIVE] = 1.0 if self._run is not None else 0.0
        p = self.pacer
        if p is not None:
            s[ST_PACER_CYCLES] = p.cycles
            s[ST_OVERRUNS] = p.overruns
            s[ST_SKIPPED] = p.skipped_deadlines
            s[ST_MAX_LATE] = p.max_lateness_s
            s[ST_MAX_PERIOD] = p.max_period_s
            s[ST_MAX_COMPUTE] = p.max_compute_s
        pending = self.limits.pending_cycles()
        s[STATUS_FIELDS : STATUS_FIELDS + pending.shape[0]] = pending
        self._status_writer.push(s)

    def _watch(self) -> None:
        """Stop the rig safely when the front end has gone silent (and then end), or when the
        recorder has during a recorded run."""
        hb = self._hb
        if not self._front_seen:
            self._front_seen = hb.pid("front") > 0
        elif not hb.alive("front", self._front_grace_s) and not hb.left("front"):
            self._front_lost()
        if self._recorded and self._run is not None and not hb.alive("recorder", self._recorder_grace_s):
            self._recorded = False
            self._event("error", "the recorder is silent: the run's log is lost; stopping the rig", {})
            if self.lifecycle.can("stop"):
                self._end_run_as("stopped", "log lost (the recorder is silent)")
                self._fire("stop", "log lost (the recorder is silent)")

    def _front_lost(self) -> None:
        """The front end is gone: stop safely (emergency stop if that takes too long), then end."""
        if self._quit:
            return
        self._event("error", "the front end is silent: stopping the rig safely and ending the loop", {})
        if self.lifecycle.can("stop") and self.state not in SAFE_STATES:
            self._end_run_as("stopped", "front end lost")
            self._fire("stop", "front end lost")
        s = self.settings
        grace = self.config.actuator.max_force_N / s.disarm_ramp_rate_N_s + s.disarm_settle_s + s.disarm_timeout_s + 1
        grace += float(self._w[W_TT])  # a stop tapers the disturbance out first
        until = self.time_s + grace
        while self.state not in SAFE_STATES or self._run is not None:
            if self.time_s > until and self.state not in SAFE_STATES:
                self._estop("front end lost: the stop did not reach the safe state in time")
            self._guarded_cycle()
        self._quit = True

    # -- commands --------------------------------------------------------------------------------
    def _drain(self) -> None:
        for req in self._server.drain():
            try:
                msg = self._command(req.command, req.payload, req.id)
            except TransitionError as exc:
                operator_run = req.command == "start_run" and not req.payload.get("auto_arm", True)
                if req.command in OPERATOR_TRIGGERS or operator_run:
                    src = str(req.payload.get("source", "operator"))
                    self._operator_event("run" if operator_run else req.command, False, str(exc), src)
                self._server.reply(req.id, False, str(exc))
            except RigError as exc:
                err = TransitionError(f"{req.command} refused: {exc}")
                self._server.reply(req.id, False, str(err))
            else:
                if msg is not None:
                    self._server.reply(req.id, True, msg)
        self._write_status()

    def _command(self, cmd: str, payload: dict[str, Any], request_id: int) -> str | None:
        """Carry out one request; its reply message (None: the reply comes later)."""
        src = str(payload.get("source", "operator"))
        if self.failure is not None and cmd not in ("close", "shutdown", "ping", "step", "estop"):
            raise TransitionError(
                f"{cmd} refused: the control loop failed ({type(self.failure).__name__}: {self.failure}); "
                "the rig was made safe: close the supervisor and open it again"
            )
        if cmd == "free":
            self._free = bool(payload.get("on", True))
            return "free" if self._free else "on demand"
        if cmd in OPERATOR_TRIGGERS:
            return self._operator_command(cmd, src)
        if cmd == "start_run":
            return self._start_run(payload, src)
        if cmd == "segment":
            self._segments[int(payload["index"])] = payload
            return "ok"
        if cmd == "procedure_error":
            self._procedure_error = str(payload.get("message", "the procedure failed"))
            return "ok"
        if cmd == "step":
            n = int(payload.get("cycles", 1))
            if n < 0:
                raise TransitionError(f"step refused: cycles = {n}: must be >= 0")
            if self.pacing == "lockstep":
                self._grants += n
            target = self.cycle + n
            if n == 0 or (self.pacing == "lockstep" and self._grants == 0):
                return f"cycle {self.cycle}"
            self._step_waiters.append((request_id, target))
            return None
        if cmd == "inject":
            inject = getattr(self.backend, "inject", None)
            if inject is None:
                raise TransitionError(f"inject refused: backend {self.backend.name!r} takes no faults")
            inject(dict(payload["fault"]))  # a simulated backend builds its fault from the fields
            self._schedule_faults()
            return "injected"
        if cmd == "close":  # at once: an emergency stop if the rig is not safe
            if self.state not in SAFE_STATES:
                self._estop(f"supervisor closed ({src})")
            self._quit = True
            return "closing"
        if cmd == "shutdown":  # a safe stop first (an emergency stop if that takes too long), then end
            if self.failure is not None:
                self._quit = True
                return "closing"
            self._shutting_down = self.time_s
            self._end_after_shutdown = bool(payload.get("end", True))
            self._drive = True
            if self.lifecycle.can("stop") and self.state not in SAFE_STATES:
                self._end_run_as("stopped", "supervisor shutting down")
                self._fire("stop", "supervisor shutting down")
            self._shutdown_step()
            return "shutting down"
        if cmd == "ping":
            return json.dumps({"cycle": self.cycle, "state": self.state.label})
        raise TransitionError(f"unknown request {cmd!r}")

    def _schedule_faults(self) -> None:
        """A simulated backend's faults not yet seen, each to be named in a 'fault' event when it starts."""
        schedule = getattr(self.backend, "fault_schedule", None)
        if not callable(schedule):
            return
        now_s, faults = schedule()
        for start_s, text, data in faults[self._faults_seen :]:
            self._fault_notes.append((self.time_s + max(0.0, start_s - now_s), text, data))
        self._faults_seen = len(faults)
        self._fault_notes.sort(key=lambda note: note[0])

    def _faults_started(self, t: float) -> None:
        while self._fault_notes and t >= self._fault_notes[0][0]:
            _, text, data = self._fault_notes.pop(0)
            self._event("fault", f"fault injected: {text}", dict(data))

    def request_shutdown(self, why: str) -> None:
        """From a signal handler: a safe stop and an end, as the front end's shutdown asks (the cycle
        acts on it at its next period; the handler only sets a flag)."""
        self._shutdown_why = why

    def _shutdown_step(self) -> None:
        """While shutting down: end once safe with no run left; estop if the stop takes too long."""
        assert self._shutting_down is not None
        if self.state in SAFE_STATES and self._run is None:
            self._shutting_down = None
            self._drive = False
            if self._end_after_shutdown:
                self._quit = True
            else:
                self._free = False
            self._write_status()
            return
        s = self.settings
        grace = self.config.actuator.max_force_N / s.disarm_ramp_rate_N_s + s.disarm_settle_s + s.disarm_timeout_s + 1
        grace += float(self._w[W_TT])  # a stop tapers the disturbance out first
        if self.time_s - self._shutting_down > grace and self.state not in SAFE_STATES:
            self._estop("supervisor shutdown did not reach the safe state in time")

    def _answer_steps(self) -> None:
        still = []
        for rid, target in self._step_waiters:
            if self.cycle >= target or (self.pacing == "lockstep" and self._grants == 0):
                self._write_status()
                self._server.reply(rid, True, f"cycle {self.cycle}")
            else:
                still.append((rid, target))
        self._step_waiters = still

    def _operator_command(self, cmd: str, src: str) -> str:
        lc = self.lifecycle
        if cmd == "estop":
            lc.target("estop")
            self._operator_event(cmd, True, "emergency stop", src)
            self._estop(f"emergency stop ({src})")
            return "emergency stop: solenoid de-energised, valve at zero"
        if cmd == "run":  # a run needs its procedure: the front end sends start_run
            raise TransitionError("run refused: no procedure given")
        lc.target(cmd)
        m = self._meas
        if cmd == "arm":
            self._check_can_arm()
            self._operator_event(cmd, True, "arm", src)
            self._fire("arm", "operator arm")
            return "arming: shutoff valve energised"
        if cmd == "reset":
            s = self.settings
            supply = float(m[M_PS])
            if not supply < s.safe_supply_pressure_Pa:
                raise TransitionError(
                    f"reset refused: supply pressure {supply:.4g} Pa is "
                    f"above {s.safe_supply_pressure_Pa:g} Pa (shutoff valve still open?)"
                )
            if not m[M_BYPASS] > 0.5:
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
    def _start_run(self, payload: dict[str, Any], src: str) -> str:
        """A run: from ready it arms first (``auto_arm``), from armed it starts once its first setpoint
        is there. Its segments, setpoints and end come through the setpoint ring and 'segment' requests."""
        if self._run is not None:
            raise TransitionError("run refused: a run is already in progress")
        name = str(payload.get("name") or "procedure")
        auto_arm = bool(payload.get("auto_arm", True))
        state = self.state
        try:
            self._may_start(state, auto_arm)
        except RigError:
            self._sp_reader.drop()  # the refused run's rows, streamed ahead, are no part of any run
            self._segments = {}
            self._procedure_error = ""
            raise
        return self._begin(payload, name, state, src)

    def _may_start(self, state: State, auto_arm: bool) -> None:
        if state is State.READY and auto_arm:
            self._check_can_arm()
        elif state is not State.ARMED:
            if not auto_arm:
                self.lifecycle.target("run")  # the table's refusal names what is allowed
            raise TransitionError(
                f"run refused in state {state.label}: the rig must be ready (reset a trip or emergency stop first)"
                if auto_arm
                else f"run refused in state {state.label}"
            )

    def _begin(self, payload: dict[str, Any], name: str, state: State, src: str) -> str:
        self._runs += 1  # the front end streamed this run's first rows (and told its segments) before asking
        w = self._w
        w[W_RUN] = self._runs
        w[W_WAIT_SP] = 1.0 if self.pacing == "lockstep" else 0.0
        w[W_AUTORUN] = 1.0
        self._drive = bool(payload.get("drive", False))
        self._tail_until = None
        max_cycles = payload.get("max_cycles")
        self._max_cycles = int(max_cycles) if max_cycles is not None else None
        self._recorded = bool(payload.get("recorded", False))
        self._run = RunRecord(self.time_s, self.cycle, None, True, name)
        self._event("run_start", f"run started: {name}", {"procedure": name, "source": src, "run": self._runs})
        self._note_timing_limits()
        if state is State.READY:
            self._autorun_reason = "armed with a procedure waiting"
            self._operator_event("arm", True, "arm (run requested)", src)
            self._fire("arm", "run requested")
            msg = "arming, then running"
        else:
            self._autorun_reason = f"run by {src}"
            self._operator_event("run", True, "run", src)
            msg = "running"
        self._write_status()
        return msg

    def _max_cycles_reached(self) -> None:
        n = self._max_cycles
        self._max_cycles = None
        if self.state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING):
            self._end_run_as("stopped", f"max_cycles {n} reached")
            self._fire("stop", f"max_cycles {n} reached")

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

    def _end_run_as(self, status: str, reason: str) -> None:
        if self._run is not None:
            self._run.end_as(status, reason)

    def _segment_in_progress(self) -> dict[str, Any] | None:
        """The figures of the segment the run ended in, when it ended before that segment's end."""
        w = self._w
        index = int(w[W_SEG])
        info = self._segments.get(index)
        if index < 0 or info is None or info.get("_ended"):
            return None
        n = w[W_SEG_N]
        cycles = int(w[W_SEG_K])
        return {
            "index": index,
            "name": info.get("name", ""),
            "completed": cycles >= int(info.get("cycles", 0)),
            "cycles": cycles,
            "force_error_rms_N": math.sqrt(w[W_SEG_SQ] / n) if n > 0 else math.nan,
            "force_error_max_N": float(w[W_SEG_MAX]) if n > 0 else math.nan,
        }

    def _finish_run(self) -> None:
        run = self._run
        assert run is not None
        w = self._w
        last = self._segment_in_progress()
        if last is not None:
            self._event(
                "segment_end",
                f"segment {last['index']} ended early: {last['name']}, {last['cycles']} cycles",
                last,
            )
        self._sp_reader.drop()
        self._segments = {}
        self._procedure_error = ""
        w[W_AUTORUN] = 0.0
        self._max_cycles = None
        self._recorded = False
        if not run.status:
            run.end_as("stopped", f"ended in state {self.state.label}")
        data = {
            "status": run.status,
            "reason": run.reason,
            "start_time_s": run.start_time_s,
            "end_time_s": self.time_s,
            "duration_s": self.time_s - run.start_time_s,
            "cycles": self.cycle - run.start_cycle,
            "segments": len(self._segments),
            "run": self._runs,
        }
        self._event("run_end", f"run {run.status}: {run.reason}", data)
        self.limits.set_test_frequency(0.0)
        self._run = None
        tail = self.settings.trip_tail_s
        self._tail_until = self.time_s + tail
        if tail <= 0:
            self._tail_done()
        self._write_status()

    def _tail_done(self) -> None:
        """The run's tail has passed (the rig's way to the safe state is on record): a lockstep loop
        stops cycling until asked again."""
        self._tail_until = None
        self._event("tail_end", "run tail recorded", {"run": self._runs})
        self._drive = False
        self._write_status()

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
        code = int(entry[L_TRIGGER])
        trigger = TRIGGERS[code] if 0 <= code < len(TRIGGERS) else f"trigger {code}"
        reason_code = int(entry[L_V1])
        v2, v3, v4 = float(entry[L_V2]), float(entry[L_V3]), float(entry[L_V4])
        s = self.settings
        firing: Firing | None = None
        reason = trigger
        if reason_code == R_ARMED:
            reason = f"armed after {v2:.3f} s: line pressures {v3 / 1e6:.2f} / {v4 / 1e6:.2f} MPa, bypass closed"
        elif reason_code == R_ARM_TIMEOUT:
            firing = interlocks.arm_timeout(s, v2, v3, v4, bool(self._meas[M_BYPASS] > 0.5))
        elif reason_code == R_SHUTOFF_RESPONSE:
            firing = interlocks.shutoff_response(s, v2)
        elif reason_code == R_BYPASS_RESPONSE:
            firing = interlocks.bypass_response(s)
        elif reason_code == R_COMPLETE:
            reason = "procedure completed"
            self._end_run_as("completed", reason)
        elif reason_code == R_STOPPED:
            reason = f"de-energised: bypass open, supply {v2 / 1e6:.2f} MPa"
        elif reason_code == R_HOLD_TIMEOUT:
            reason = f"held longer than hold_timeout_s = {s.hold_timeout_s:g} s"
            self._end_run_as("stopped", reason)
        elif reason_code == R_AUTORUN:
            reason = self._autorun_reason
        elif reason_code == R_PROCEDURE_ERROR:
            if not self._procedure_error and self._server.pending:
                self._drain()  # the front end said why before it wrote the error row
            text = self._procedure_error or "the procedure failed"
            self._event("procedure", f"procedure error: {text}", {"error": text})
            self._end_run_as("error", text)
            reason = f"procedure error: {text}"
        if firing is not None:
            self._event("limit", firing.message, firing.as_data())
            if self._run is not None:
                self._run.limits.append(firing)
            self._end_run_as("tripped", firing.message)
            reason = firing.message
        self._state_event(old, new, trigger, reason, firing)

    def _logged_segment(self, entry: np.ndarray) -> None:
        index = int(entry[L_V1])
        info = self._segments.get(index)
        if info is None and self._server.pending:
            self._drain()  # the front end sent the segment before its rows
            info = self._segments.get(index)
        info = info or {"index": index, "name": f"segment {index}", "kind": "", "duration_s": 0.0, "cycles": 0}
        if entry[L_V2] < 0:  # a segment begins
            freq = float(info.get("max_frequency_Hz", 0.0) or 0.0)
            self.limits.set_test_frequency(freq)  # before this cycle's limits are checked
            what = f"{info.get('name', '')} ({info.get('kind', '')}, {float(info.get('duration_s', 0)):g} s)"
            self._event(
                "segment",
                f"segment {index}: {what}",
                {
                    "index": index,
                    "name": info.get("name", ""),
                    "kind": info.get("kind", ""),
                    "duration_s": float(info.get("duration_s", 0.0)),
                    "speed_compensation": bool(self._w[W_COMP]),
                    "max_frequency_Hz": freq,
                    "parameters": info.get("parameters", {}),
                    "acquisition_rate_Hz": info.get("acquisition_rate_Hz"),
                },
            )
            return
        cycles, rms, mx = int(entry[L_V2]), float(entry[L_V3]), float(entry[L_V4])
        info["_ended"] = True
        name = info.get("name", "")
        self._event(
            "segment_end",
            f"segment {index} ended: {name}, {cycles} cycles, |F - Fc| rms {rms:.4g} N, max {mx:.4g} N",
            {
                "index": index,
                "name": name,
                "completed": cycles >= int(info.get("cycles", 0)),
                "cycles": cycles,
                "force_error_rms_N": rms,
                "force_error_max_N": mx,
            },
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
                self._end_run_as("tripped", worst.message)
                self._fire("trip", worst.message, worst)
        elif worst.action == "stop":
            if state in (State.ARMING, State.ARMED, State.RUNNING, State.HOLDING):
                self._end_run_as("stopped", worst.message)
                self._fire("stop", worst.message, worst)
        elif worst.action == "hold":
            if state is State.RUNNING:
                self._fire("hold", worst.message, worst)
            if self.state is State.HOLDING:
                self._held_by = worst.name

    def _escalate_hold(self) -> None:
        """A limit's hold becomes a stop when the limit's condition still holds hold_escalation_s after
        the hold's taper ended."""
        end = float(self._w[W_TAPER_END_T])
        if self.state is not State.HOLDING:
            self._held_by = None
            return
        wait_s = self.settings.hold_escalation_s
        if not math.isfinite(end) or self.time_s - end < wait_s:
            return
        name, self._held_by = self._held_by, None
        if name is not None and self.limits.violated(name):
            reason = f"limit {name} still violated {wait_s:g} s after the hold's taper (hold_escalation_s)"
            self._end_run_as("stopped", reason)
            self._fire("stop", reason)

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
        self._write_status()  # first: whoever sees the event finds the front end's state agreeing with it
        self._event("state", text, data)

    def _event(self, kind: str, message: str, data: dict[str, Any]) -> None:
        ev = Event(self.time_s, kind, self.lifecycle.state.label, message, data, self._samples.written)
        self._events.put(ev, truncate=True)
        if self._run is not None:
            self._run.events.append(ev)
