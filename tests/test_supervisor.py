"""The supervisor on the simulated demonstrator: runs, arming, operator commands, events, the stream."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_INDEX
from rig.config import RigConfig, load_config
from rig.errors import ConfigError, ProcedureError, RigError, TransitionError, TransportError
from rig.procedure.protocol import SegmentResult, Setpoint
from rig.procedure.segments import Hold, Ramp
from rig.stream import Event, SampleBlock, Subscription
from rig.supervisor import Supervisor
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec, LimitsConfig, limits_config
from rig.supervisor.pacing import Pacer
from rig.supervisor.settings import SupervisorSettings
from sim_backend.backend import SimBackend

C = CONTROL_INDEX


@pytest.fixture(scope="module")
def config() -> RigConfig:
    return load_config()


def make(config: RigConfig, **kw) -> tuple[Supervisor, SimBackend, Subscription]:
    backend = SimBackend(config, faults=kw.pop("faults", ()))
    sup = Supervisor(config, backend, **kw)
    return sup, backend, sup.stream.subscribe("test", maxsize=1_000_000)


def collect(sub: Subscription) -> tuple[np.ndarray, np.ndarray | None, list[Event]]:
    rows, truth, events = [], [], []
    for item in sub.get_all():
        if isinstance(item, SampleBlock):
            rows.append(item.rows)
            if item.truth is not None:
                truth.append(item.truth)
        else:
            events.append(item)
    r = np.vstack(rows) if rows else np.zeros((0, len(CONTROL_CHANNELS)))
    return r, (np.vstack(truth) if truth else None), events


def with_limits(config: RigConfig, *extra: DetectorSpec, drop: tuple[str, ...] = ()) -> RigConfig:
    dets = tuple(d for d in limits_config(config).detector if d.name not in drop) + extra
    return config.replace(limits=LimitsConfig(dets))


def with_settings(config: RigConfig, **values) -> RigConfig:
    return config.replace(supervisor=values)


def step_until(sup: Supervisor, state: State, max_cycles: int = 5000) -> None:
    for _ in range(max_cycles):
        if sup.state is state:
            return
        sup.step()
    raise AssertionError(f"never reached {state.label}; now {sup.state.label}")


def arm(sup: Supervisor) -> None:
    sup.step()
    f = sup.operator.arm()
    sup.step()
    assert f.result(0).startswith("arming")
    step_until(sup, State.ARMED)


SHORT = [Ramp(force_N=20_000.0, duration_s=0.3), Hold(duration_s=0.2), Ramp(force_N=0.0, duration_s=0.3)]


# -- a whole run ---------------------------------------------------------------------------------------
def test_a_run_goes_through_the_lifecycle_and_ends_safe(config):
    sup, backend, sub = make(config)
    result = sup.run(SHORT)
    rows, truth, events = collect(sub)
    assert result.status == "completed" and result.ok
    assert sup.state is State.READY
    states = [e.data["to"] for e in events if e.kind == "state"]
    assert states == ["ready", "arming", "armed", "running", "stopping", "ready"]
    kinds = [e.kind for e in events]
    assert kinds[1] == "run_start" and kinds[-2:] == ["run_end", "tail_end"]
    end = events[-2]
    assert end.data["status"] == "completed"
    # the run's rows, then its tail (trip_tail_s of the way to the safe state, on record)
    tail = rows[rows[:, C["time"]] > end.time_s + 1e-9]
    assert tail.shape[0] == round(config.supervisor.trip_tail_s * config.control.rate_Hz)
    during = (rows[:, C["time"]] >= result.start_time_s) & (rows[:, C["time"]] <= end.time_s)
    rows, truth = rows[during], truth[during]
    assert [e.data["name"] for e in events if e.kind == "segment"] == [s.name for s in SHORT]
    # every column filled, every cycle, time in order; truth alongside
    assert rows.shape[0] == result.cycles
    assert np.all(np.isfinite(rows))
    assert np.all(np.diff(rows[:, C["time"]]) > 0)
    assert truth is not None and truth.shape[0] == rows.shape[0]
    # the state column stores State.code
    assert set(np.unique(rows[:, C["state"]]).astype(int)) == {1, 2, 3, 4, 6}
    # the force followed: within 3 kN once settled at 20 kN (the ramp-in at 50 kN/s ends at 0.4 s)
    held = np.flatnonzero(
        (rows[:, C["state"]] == State.RUNNING.code) & (np.abs(rows[:, C["force_command"]] - 20e3) < 1)
    )
    assert len(held) > 80
    assert np.max(np.abs(rows[held[30:], C["force"]] - 20e3)) < 3000
    # ends de-energised with the bypass open
    last = rows[-1]
    assert last[C["solenoid"]] == 0 and last[C["valve_command"]] == 0 and last[C["force_command"]] == 0
    assert last[C["bypass_open"]] == 1
    assert result.segments[0].completed and "force_error_rms_N" in result.segments[0].metrics


def test_runs_are_deterministic(config):
    def once() -> np.ndarray:
        sup, _, sub = make(config)
        sup.run(SHORT)
        rows, _, _ = collect(sub)
        return np.delete(rows, C["compute"], axis=1)  # compute is measured wall time

    assert np.array_equal(once(), once())


def test_arming_ramps_the_force_command_from_zero(config):
    """A procedure that starts at 30 kN at once still sees the command ramp in at force_ramp_rate_N_s."""
    cfg = with_settings(config, force_ramp_rate_N_s=60_000.0)
    sup, _, sub = make(cfg)
    sup.run([Ramp(force_N=30_000.0, duration_s=0.001), Hold(duration_s=0.8)])
    rows, _, _ = collect(sub)
    run = rows[rows[:, C["state"]] == State.RUNNING.code]
    fc = run[:, C["force_command"]]
    assert fc[0] <= 60.0 + 1e-9
    assert np.max(np.diff(fc)) <= 60.0 + 1e-6  # 60 kN/s at 1 kHz
    assert fc[-1] == 30_000.0  # then it follows the procedure


def test_stop_ramps_to_zero_before_de_energising(config):
    cfg = with_settings(config, disarm_ramp_rate_N_s=40_000.0)
    sup, _, sub = make(cfg)
    sup.run([Ramp(force_N=20_000.0, duration_s=0.4), Hold(duration_s=0.1)])
    rows, _, _ = collect(sub)
    stopping = rows[rows[:, C["state"]] == State.STOPPING.code]
    fc, sol = stopping[:, C["force_command"]], stopping[:, C["solenoid"]]
    assert np.all(np.diff(fc) <= 0) and np.min(np.diff(fc)) >= -40.0 - 1e-6
    first_off = int(np.argmax(sol == 0))
    assert fc[first_off - 1] == 0.0 and np.all(fc[:first_off] >= 0)
    assert np.all(sol[first_off:] == 0)


# -- nothing moves unless armed ------------------------------------------------------------------------
def test_nothing_moves_unless_armed(config):
    sup, backend, sub = make(config)
    sup.step(300)
    refused = [sup.operator.run(SHORT), sup.operator.hold(), sup.operator.resume()]
    sup.step(300)
    for f in refused:
        with pytest.raises(TransitionError, match="refused in state ready"):
            f.result(0)
    rows, truth, events = collect(sub)
    assert sup.state is State.READY
    assert np.all(rows[:, C["valve_command"]] == 0) and np.all(rows[:, C["solenoid"]] == 0)
    assert np.all(rows[:, C["force_command"]] == 0)
    assert np.ptp(rows[:, C["position_command"]]) == 0.0
    assert np.ptp(truth[:, TRUTH_INDEX["drive_position"]]) < 20e-6  # the noise of one reading
    assert np.max(np.abs(truth[:, TRUTH_INDEX["force"]])) < 500.0
    assert np.max(truth[:, TRUTH_INDEX["supply_pressure"]]) < 1e6
    ops = [e for e in events if e.kind == "operator"]
    assert [e.data["accepted"] for e in ops] == [False, False, False]
    assert "allowed from ready: arm, estop" in ops[0].data["message"]


def test_arming_without_trip_limits_is_refused(config):
    sup, _, _ = make(with_limits(config, drop=tuple(d.name for d in limits_config(config).detector)))
    with pytest.raises(TransitionError, match="no trip limit detectors"):
        sup.run(SHORT)
    sup.step()
    f = sup.operator.arm()
    sup.step()
    with pytest.raises(TransitionError, match="no trip limit detectors"):
        f.result(0)
    assert sup.state is State.READY


# -- operator commands ---------------------------------------------------------------------------------
def test_illegal_operator_commands_are_refused_with_a_clear_error(config):
    sup, _, sub = make(config)
    arm(sup)
    bad = {"reset": sup.operator.reset(), "resume": sup.operator.resume(), "arm": sup.operator.arm()}
    sup.step()
    for cmd, f in bad.items():
        with pytest.raises(TransitionError) as info:
            f.result(0)
        assert f"'{cmd}' refused in state armed: allowed from armed: run, disarm, stop, estop" in str(info.value)
    with pytest.raises(TransitionError, match="unknown operator command 'launch'"):
        sup._commands.put("launch")
    f = sup.operator.run(None)
    sup.step()
    with pytest.raises(TransitionError, match="no procedure given"):
        f.result(0)
    assert sup.state is State.ARMED
    _, _, events = collect(sub)
    refused = [e for e in events if e.kind == "operator" and not e.data["accepted"]]
    assert len(refused) == 4


def test_hold_halts_the_procedure_smoothly_and_resume_continues(config):
    sup, _, sub = make(config)
    arm(sup)
    proc = [Ramp(force_N=10_000.0, duration_s=0.2, position_m=0.005), Hold(duration_s=0.1)]
    sup.operator.run(proc)
    sup.step(100)
    assert sup.state is State.RUNNING
    sup.operator.hold()
    sup.step(1)
    assert sup.state is State.HOLDING
    sup.step(400)
    f = sup.operator.resume()
    sup.step(1)
    assert f.result(0) == "resume: now running"
    step_until(sup, State.READY)
    rows, _, events = collect(sub)
    held = rows[rows[:, C["state"]] == State.HOLDING.code]
    assert len(held) == 1 + 400  # the cycle that took the hold, then 400 more
    settled = held[100:]  # the ramp has come to a halt: the commands stay where it halted
    assert np.ptp(settled[:, C["force_command"]]) == 0 and np.ptp(settled[:, C["position_command"]]) == 0
    assert 0.0 < settled[0, C["position_command"]] < 0.005
    # halted and restarted without a step: the setpoint never moves faster than the ramp itself
    xc = rows[:, C["position_command"]]
    assert np.max(np.abs(np.diff(xc))) * 1000.0 <= (0.005 - xc[0]) / 0.2 * (1 + 1e-9)
    # every row of the procedure was applied, once: the segments ended with all their cycles
    ends = [e.data for e in events if e.kind == "segment_end"]
    assert [(d["cycles"], d["completed"]) for d in ends] == [(200, True), (100, True)]
    assert [e.data["status"] for e in events if e.kind == "run_end"] == ["completed"]


def test_operator_stop_ends_the_run_as_stopped(config):
    sup, _, sub = make(config)
    arm(sup)
    sup.operator.run([Ramp(force_N=15_000.0, duration_s=0.5), Hold(duration_s=5.0)])
    sup.step(700)
    f = sup.operator.stop()
    step_until(sup, State.READY)
    assert f.result(0).startswith("stop")
    assert sup.last_result.status == "stopped" and "stop by operator" in sup.last_result.reason
    assert not sup.last_result.segments[-1].completed
    rows, _, _ = collect(sub)
    assert rows[-1, C["solenoid"]] == 0 and rows[-1, C["force_command"]] == 0


def test_trip_needs_a_reset(config):
    cfg = with_limits(config, DetectorSpec("test_trip", "trip", channel="force_command", high=5_000.0))
    cfg = with_settings(cfg, trip_tail_s=0.0)  # no recorded tail: the rig is still pressurised after the run
    sup, _, sub = make(cfg)
    result = sup.run([Ramp(force_N=10_000.0, duration_s=0.5)])
    assert result.status == "tripped" and "test_trip" in result.reason
    assert sup.state is State.TRIPPED
    f_arm, f_reset = sup.operator.arm(), sup.operator.reset()
    sup.step()
    with pytest.raises(TransitionError, match="'arm' refused in state tripped: allowed from tripped: reset"):
        f_arm.result(0)
    with pytest.raises(TransitionError, match="reset refused: supply pressure"):
        f_reset.result(0)  # still pressurised one cycle after the trip
    with pytest.raises(TransitionError, match="must be ready"):
        sup.run(SHORT)
    sup.step(300)  # the supply decays through the de-energised shutoff valve
    f = sup.operator.reset()
    sup.step()
    assert f.result(0) == "reset: ready" and sup.state is State.READY
    again = sup.run([Ramp(force_N=2_000.0, duration_s=0.2), Ramp(force_N=0.0, duration_s=0.2)])
    assert again.status == "completed"  # armed and ran again after the reset
    _, _, events = collect(sub)
    assert [e.data["to"] for e in events if e.kind == "state"].count("tripped") == 1


def _reach(sup: Supervisor, state: State) -> None:
    """Bring a fresh supervisor into ``state`` by ordinary means."""
    sup.step(5)
    if state is State.READY:
        return
    if state is State.ESTOPPED:
        sup.operator.estop()
        sup.step()
        return
    sup.operator.arm()
    sup.step()
    if state is State.ARMING:
        return
    step_until(sup, State.ARMED)
    if state is State.ARMED:
        return
    if state is State.TRIPPED:  # the test_trip detector: position setpoint beyond 50 mm
        sup.operator.run([Ramp(force_N=0.0, duration_s=0.5, position_m=0.06)])  # slow enough for no velocity limit
        step_until(sup, State.TRIPPED)
        return
    sup.operator.run([Ramp(force_N=10_000.0, duration_s=0.2), Hold(duration_s=5.0)])
    sup.step(150)
    if state is State.RUNNING:
        return
    if state is State.HOLDING:
        sup.operator.hold()
        sup.step()
        return
    sup.operator.stop()
    sup.step(3)


LIVE = [
    State.READY,
    State.ARMING,
    State.ARMED,
    State.RUNNING,
    State.HOLDING,
    State.STOPPING,
    State.TRIPPED,
    State.ESTOPPED,
]


@pytest.mark.parametrize("state", LIVE, ids=lambda s: s.label)
def test_estop_works_from_every_state(config, state):
    cfg = with_limits(config, DetectorSpec("test_trip", "trip", channel="position_command", abs_max=0.05))
    sup, _, sub = make(cfg)
    _reach(sup, state)
    assert sup.state is state
    had_run = sup._run is not None
    collect(sub)
    f = sup.operator.estop()
    sup.step()
    assert f.result(0).startswith("emergency stop")
    assert sup.state is State.ESTOPPED
    sup.flush()
    rows, _, events = collect(sub)
    # the very cycle that took the estop wrote the safe command
    r = rows[-1]
    assert r[C["state"]] == State.ESTOPPED.code
    assert r[C["solenoid"]] == 0 and r[C["valve_command"]] == 0 and r[C["force_command"]] == 0
    assert any(e.kind == "operator" and e.data["command"] == "estop" for e in events)
    if had_run:
        assert events[-1].kind == "run_end" and events[-1].data["status"] == "estopped"
    sup.step(300)
    f = sup.operator.reset()
    sup.step()
    assert f.result(0) == "reset: ready"


# -- procedures ----------------------------------------------------------------------------------------
def test_a_generator_procedure_receives_segment_results(config):
    seen: list[SegmentResult] = []

    def procedure() -> Iterator:
        result = yield Ramp(force_N=10_000.0, duration_s=0.3)
        seen.append(result)
        if result.completed and result.metrics["force_error_max_N"] < 20_000:
            result = yield Ramp(force_N=0.0, duration_s=0.2)
            seen.append(result)

    sup, _, _ = make(config)
    out = sup.run(procedure())
    assert out.status == "completed"
    assert [r.name for r in seen] == ["ramp to 10000 N", "ramp to 0 N"]
    assert seen[0].end_setpoint == Setpoint(10_000.0, pytest.approx(seen[0].end_setpoint.position_m))
    assert seen[0].metrics["cycles"] == 300


def test_a_failing_procedure_stops_the_rig_safely_and_raises(config):
    def procedure() -> Iterator:
        yield Ramp(force_N=10_000.0, duration_s=0.3)
        raise RuntimeError("operator script bug")

    sup, _, sub = make(config)
    with pytest.raises(ProcedureError, match="stopped safely"):
        sup.run(procedure())
    assert sup.state is State.READY
    assert sup.last_result.status == "error"
    rows, _, events = collect(sub)
    assert rows[-1, C["solenoid"]] == 0
    assert [e.data["status"] for e in events if e.kind == "run_end"] == ["error"]


def test_a_non_segment_in_a_procedure_is_an_error(config):
    sup, _, _ = make(config)
    with pytest.raises(ProcedureError, match="not a segment"):
        sup.run([Ramp(force_N=1000.0, duration_s=0.1), "hold for a while"])
    with pytest.raises(ProcedureError, match="not an iterable"):
        sup.run(42)
    assert sup.state is State.READY


def test_stop_and_hold_limits_act(config):
    cfg = with_limits(
        config,
        DetectorSpec("hold_at_6k", "hold", channel="force_command", high=6_000.0),
        DetectorSpec("stop_at_7mm", "stop", channel="position_command", high=0.007),
    )
    cfg = with_settings(cfg, hold_timeout_s=0.2)
    sup, _, sub = make(cfg)
    result = sup.run([Ramp(force_N=8_000.0, duration_s=0.4)])
    assert result.status == "stopped" and "hold_timeout_s" in result.reason
    _, _, events = collect(sub)
    assert [e.data["limit"] for e in events if e.kind == "limit"] == ["hold_at_6k"]
    sup2, _, _ = make(cfg)
    result = sup2.run([Ramp(force_N=0.0, duration_s=0.4, position_m=0.01)])
    assert result.status == "stopped" and result.reason.startswith("stop_at_7mm")


def test_max_cycles_guard_stops_a_run(config):
    sup, _, _ = make(config)
    result = sup.run([Hold(duration_s=100.0)], max_cycles=500)
    assert result.status == "stopped" and "max_cycles" in result.reason
    assert sup.state is State.READY


# -- the stream ----------------------------------------------------------------------------------------
def test_blocks_and_events_in_time_order_and_a_slow_subscriber_does_not_block(config):
    cfg = with_settings(config, block_rows=25)
    sup, _, sub = make(cfg)
    slow = sup.stream.subscribe("slow", maxsize=2)
    sup.run(SHORT)
    items = sub.get_all()
    times = []
    for it in items:
        if isinstance(it, SampleBlock):
            assert it.rows.shape[0] <= 25
            times.extend(it.rows[:, C["time"]])
        else:
            times.append(it.time_s)
    assert np.all(np.diff(times) >= 0)
    late = slow.get_all()
    assert slow.dropped_blocks > 0 and late[-1].kind == "overflow"
    assert sum(1 for it in late if isinstance(it, Event) and it.kind == "run_end") == 1  # events kept


# -- threads and pacing -----------------------------------------------------------------------------------
def test_the_loop_on_its_own_thread_is_driven_by_operator_commands(config):
    sup, _, sub = make(config)
    sup.start_thread()
    try:
        assert sup.operator.arm().result(5.0).startswith("arming")
        for _ in range(500):
            if sup.state is State.ARMED:
                break
            threading.Event().wait(0.01)
        assert sup.state is State.ARMED
        assert sup.operator.run(SHORT).result(5.0) == "running"
        with pytest.raises(RigError, match="already running"):
            sup.step()
        for _ in range(1000):
            if sup.last_result is not None:
                break
            threading.Event().wait(0.01)
        assert sup.last_result is not None and sup.last_result.status == "completed"
    finally:
        sup.stop_thread()
    assert sup.state is State.READY
    sup.close()
    assert sup.state is State.OFF


def test_stop_thread_brings_an_armed_rig_to_safe(config):
    sup, _, _ = make(config)
    sup.start_thread()
    sup.operator.arm().result(5.0)
    sup.stop_thread()
    assert sup.state in (State.READY, State.TRIPPED, State.ESTOPPED)


class FakeClock:
    """A monotonic clock in ns that sleeping advances; ``jumps`` adds one-off delays at given waits;
    ``stall_while(cond, ns)`` adds one at the first wait where ``cond()`` holds (a stall while running,
    whatever number of cycles the loop idled before its run began)."""

    def __init__(self) -> None:
        self.now = 1_000_000_000
        self.jumps: dict[int, int] = {}
        self.waits = 0
        self._stall: tuple[Callable[[], bool], int] | None = None

    def clock(self) -> int:
        return self.now

    def stall_while(self, cond: Callable[[], bool], ns: int) -> None:
        self._stall = (cond, ns)

    def sleep_until(self, t_ns: int) -> None:
        self.waits += 1
        if self.waits % 10 == 0:
            # a paced loop sleeps nearly all of its period; one that never did would keep the GIL
            # from the front end's threads in this process (its heartbeat would go silent)
            time.sleep(5e-5)
        extra = self.jumps.pop(self.waits, 0)
        if self._stall is not None and self._stall[0]():
            extra += self._stall[1]
            self._stall = None
        self.now = max(self.now, t_ns) + 20_000 + extra


def paced(config: RigConfig, clock: FakeClock, **kw):
    quiet = SupervisorSettings(
        realtime_priority=0, lock_memory=False, freeze_gc=False, spin_s=0.0, gil_switch_interval_s=0.0
    )
    return make(
        config,
        realtime=True,
        settings=quiet,
        **kw,
        pacer_factory=lambda: Pacer(1000.0, spin_s=0.0, clock_ns=clock.clock, sleep_until_ns=clock.sleep_until),
    )


def test_a_paced_loop_records_period_and_lateness(config):
    clock = FakeClock()
    sup, _, sub = paced(config, clock)
    result = sup.run(SHORT)
    rows, _, events = collect(sub)
    assert result.status == "completed"
    per = rows[:, C["period"]]
    assert np.allclose(per[2:], 0.001) and np.allclose(rows[1:, C["lateness"]], 20e-6)
    assert sup.pacer is not None and sup.pacer.overruns == 0
    notes = [e for e in events if e.kind == "info" and "realtime" in e.data]
    assert [e.data["realtime"] for e in notes] == ["timer_slack"]  # the only request these settings make


def test_a_long_cycle_is_a_limit_like_any_other(config):
    clock = FakeClock()
    sup, _, sub = paced(config, clock)
    clock.stall_while(lambda: sup.state is State.RUNNING, 15_000_000)  # one 15 ms stall, while running
    result = sup.run(SHORT)
    assert result.status == "tripped" and result.reason.startswith("loop_stall")
    rows, _, events = collect(sub)
    lim = [e.data["limit"] for e in events if e.kind == "limit"]
    assert lim[:2] == ["loop_overrun", "loop_stall"]
    assert sup.pacer.overruns >= 1 and sup.pacer.skipped_deadlines >= 14
    stalled = rows[np.argmax(rows[:, C["period"]] > 0.010)]
    assert stalled[C["solenoid"]] == 0 and stalled[C["force_command"]] == 0


def test_timing_limits_can_only_indicate_for_a_lockstep_plant(config):
    """timing_limits='indicate': the same 15 ms stall is on record, and the run completes."""
    clock = FakeClock()
    sup, _, sub = paced(config, clock, timing_limits="indicate")
    clock.stall_while(lambda: sup.state is State.RUNNING, 15_000_000)
    assert sup.relaxed_limits == ("loop_stall",)
    assert {d.name: d.action for d in sup.limits.detectors if d.kind == "overrun"} == {
        "loop_overrun": "indicate",
        "loop_stall": "indicate",
    }
    result = sup.run(SHORT)
    assert result.status == "completed"
    rows, _, events = collect(sub)
    stalls = [e for e in events if e.kind == "limit" and e.data["limit"] == "loop_stall"]
    assert len(stalls) == 1 and stalls[0].data["action"] == "indicate"
    assert rows[:, C["period"]].max() > 0.010 and sup.pacer.overruns >= 1
    notes = [e for e in events if e.kind == "info" and e.data.get("timing_limits") == "indicate"]
    assert len(notes) == 2 and notes[0].data["relaxed"] == ["loop_stall"]  # when opened, and in the run
    assert "loop_stall" in notes[0].message and "harms nothing physical" in notes[0].message
    assert notes[1] in result.events


def test_timing_limits_is_act_or_indicate(config):
    with pytest.raises(ConfigError, match="timing_limits = 'ignore'"):
        make(config, timing_limits="ignore")


def test_the_pacer_sleeps_to_absolute_deadlines():
    """Deadlines are absolute: 20 cycles can never take less than 19 periods (no drift either way)."""
    import time

    pacer = Pacer(1000.0, spin_s=0.0)
    t0 = time.monotonic_ns()
    starts = []
    for _ in range(20):
        pacer.wait()
        starts.append(pacer.start_ns)
    assert starts[-1] - t0 >= 19 * 1_000_000
    assert all(s >= t0 + k * 1_000_000 for k, s in enumerate(starts))
    assert "CLOCK_MONOTONIC" in pacer.method or "time.sleep" in pacer.method


def test_realtime_requests_are_noted_whether_granted_or_not():
    from rig.supervisor.pacing import enter_realtime

    session = enter_realtime(SupervisorSettings(realtime_priority=10, lock_memory=True, freeze_gc=True))
    try:
        notes = {n.feature: n for n in session.notes}
        assert {"sched_fifo", "mlockall", "gc_freeze"} <= set(notes)
        fifo = notes["sched_fifo"]
        assert ("SCHED_FIFO priority 10" in fifo.message) and (fifo.granted or "not permitted" in fifo.message)
        assert notes["mlockall"].granted or "memory not locked" in notes["mlockall"].message
    finally:
        session.restore()


class FailingBackend(SimBackend):
    """The simulator, whose link fails (or whose operator presses Ctrl-C) after ``after`` reads."""

    def __init__(self, config: RigConfig, after: int, exc: BaseException) -> None:
        super().__init__(config)
        self.after, self.exc, self.reads = after, exc, 0
        self.commands: list = []

    def read(self):
        self.reads += 1
        if self.reads > self.after:
            raise self.exc
        return super().read()

    def write(self, command) -> None:
        self.commands.append(command)
        super().write(command)


@pytest.mark.parametrize(
    ("exc", "status", "state"),
    [
        (TransportError("can0: bus-off"), "tripped", State.TRIPPED),
        (KeyboardInterrupt(), "estopped", State.ESTOPPED),
    ],
)
def test_a_failing_backend_or_ctrl_c_leaves_the_rig_safe(config, exc, status, state):
    backend = FailingBackend(config, after=900, exc=exc)
    sup = Supervisor(config, backend)
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    with pytest.raises(type(exc)):
        sup.run(SHORT)
    assert sup.state is state
    assert sup.last_result.status == status
    last = backend.commands[-1]
    assert (last.valve_command, last.solenoid_energise) == (0.0, False)
    assert not backend.rig.outputs_enabled
    _, _, events = collect(sub)
    # the failure, the segment it cut short, the run's end, and no tail (no cycles after a failure)
    assert [e.kind for e in events][-4:] == ["error", "segment_end", "run_end", "tail_end"]


def test_close_from_armed_makes_safe_and_disconnects(config):
    sup, backend, _ = make(config)
    arm(sup)
    sup.close()
    assert sup.state is State.OFF
    assert not backend.rig.outputs_enabled and not backend._open
