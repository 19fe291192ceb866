"""Hold and resume never jolt the specimen: the moving part tapers out and back in, within limits.

The paper's 2 Hz disturbance (Figure 12, compensation off) shortened to a few seconds, on the
simulated rig in lockstep: a hold and a resume mid-disturbance leave a force error no larger than
1.2 x the same test's without them (issue 14), and the driving actuator's commanded velocity and
acceleration stay within the configured limits throughout.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.channels import CONTROL_INDEX
from rig.config import RigConfig, load_config
from rig.procedure.protocol import Setpoint
from rig.procedure.segments import Hold, Ramp, SineDisturbance, SineForce, Sweep
from rig.stream import Event, SampleBlock, Subscription
from rig.supervisor import Supervisor
from rig.supervisor.hold_taper import TaperLimits, hold_taper_s, taper_peaks
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec, LimitsConfig, limits_config
from sim_backend.backend import SimBackend

C = CONTROL_INDEX
DT = 1e-3
AMPLITUDE_M, FREQUENCY_HZ = 0.0125, 2.0  # Figure 12


@pytest.fixture(scope="module")
def config() -> RigConfig:
    return load_config()


def _collect(sub: Subscription) -> tuple[np.ndarray, list[Event]]:
    rows, events = [], []
    for item in sub.get_all():
        if isinstance(item, SampleBlock):
            rows.append(item.rows)
        else:
            events.append(item)
    return np.vstack(rows), events


def _step_until(sup: Supervisor, state: State, max_cycles: int = 20_000) -> None:
    for _ in range(max_cycles):
        if sup.state is state:
            return
        sup.step()
    raise AssertionError(f"never reached {state.label}; now {sup.state.label}")


def _disturbance() -> list:
    return [
        Hold(duration_s=0.3),
        SineDisturbance(
            amplitude_m=AMPLITUDE_M, frequency_Hz=FREQUENCY_HZ, cycles=6, taper_cycles=1.0, speed_compensation=False
        ),
        Hold(duration_s=0.3),
    ]


def _run(config: RigConfig, proc: list, hold_at: int | None, held_for: int = 600) -> tuple[np.ndarray, list[Event]]:
    """Run ``proc`` to its end; with ``hold_at``, a hold that many cycles into the run and a resume
    ``held_for`` cycles later."""
    sup = Supervisor(config, SimBackend(config))
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    try:
        sup.step()
        sup.operator.arm()
        _step_until(sup, State.ARMED)
        sup.operator.run(proc)
        if hold_at is not None:
            _step_until(sup, State.RUNNING)
            sup.step(hold_at)
            sup.operator.hold()
            sup.step(1)
            assert sup.state is State.HOLDING
            sup.step(held_for)
            sup.operator.resume()
            sup.step(1)
            assert sup.state is State.RUNNING
        _step_until(sup, State.READY)
        return _collect(sub)
    finally:
        sup.close()


def _live(rows: np.ndarray) -> np.ndarray:
    state = rows[:, C["state"]]
    return rows[(state == State.RUNNING.code) | (state == State.HOLDING.code)]


def test_a_hold_and_resume_mid_disturbance_do_not_jolt_the_specimen(config):
    plain, _ = _run(config, _disturbance(), None)
    # hold where the disturbance moves fastest (through its mean, 1.25 cycles into the full amplitude)
    hold_at = int(round((0.3 + 1.75 / FREQUENCY_HZ) / DT))
    held, events = _run(config, _disturbance(), hold_at)
    err_plain = np.max(np.abs(_live(plain)[:, C["force"]] - _live(plain)[:, C["force_command"]]))
    err_held = np.max(np.abs(_live(held)[:, C["force"]] - _live(held)[:, C["force_command"]]))
    assert err_plain > 1000.0  # compensation off: the disturbance shows in the force (Figure 12a)
    assert err_held <= 1.2 * err_plain, (err_held, err_plain)
    # the hold kept the mean: the driving actuator came to rest near its mean, not where it was
    holding = held[held[:, C["state"]] == State.HOLDING.code]
    assert abs(holding[-1, C["position_command"]] - holding[0, C["position_command"]]) > 0.5 * AMPLITUDE_M
    assert abs(holding[-1, C["position_command"]]) < 1e-3
    # and the whole disturbance was still applied: every cycle of the segment, once
    ends = [e.data for e in events if e.kind == "segment_end"]
    assert [d["cycles"] for d in ends] == [300, 3000, 300] and all(d["completed"] for d in ends)


def test_the_commanded_motion_stays_within_the_segments_own_and_the_limits(config):
    held, _ = _run(config, _disturbance(), int(round(1.175 / DT)))
    xc = _live(held)[:, C["position_command"]]
    v = np.diff(xc) / DT
    a = np.diff(xc, 2) / DT**2
    peak_v = 2 * math.pi * FREQUENCY_HZ * AMPLITUDE_M
    assert np.max(np.abs(v)) <= peak_v * 1.001  # a hold's taper never moves it faster than the sine does
    assert np.max(np.abs(v)) <= config.sensors.velocity_max_m_s
    assert np.max(np.abs(a)) <= config.driving_actuator.max_acceleration_m_s2


def test_the_acceleration_limit_lengthens_a_hold_of_a_position_ramp(config):
    limit = 0.5  # m/s^2: far below what halting a 25 mm/s ramp in a few cycles would need
    cfg = config.replace(driving_actuator={"max_acceleration_m_s2": limit})
    proc = [Ramp(force_N=0.0, duration_s=2.0, position_m=0.05, shape="cosine"), Hold(duration_s=0.2)]
    held, _ = _run(cfg, proc, 1000, held_for=400)
    xc = _live(held)[:, C["position_command"]]
    a = np.diff(xc, 2) / DT**2
    assert np.max(np.abs(a)) <= limit
    holding = held[held[:, C["state"]] == State.HOLDING.code]
    assert np.ptp(holding[-100:, C["position_command"]]) == 0.0  # then held where it halted


def test_a_force_oscillation_and_a_swept_sine_taper_on_hold(config):
    for seg in (
        SineForce(amplitude_N=5000.0, frequency_Hz=2.0, cycles=4, mean_N=10_000.0),
        Sweep(
            start_frequency_Hz=1.0,
            stop_frequency_Hz=5.0,
            amplitude_N=5000.0,
            mean_N=10_000.0,
            mode="swept",
            duration_s=2.0,
        ),
    ):
        held, _ = _run(
            config,
            [Ramp(force_N=10_000.0, duration_s=0.3), seg, Ramp(force_N=0.0, duration_s=0.3)],
            1100,
            held_for=1500,
        )
        holding = held[held[:, C["state"]] == State.HOLDING.code]
        fc = holding[:, C["force_command"]]
        assert abs(fc[-1] - 10_000.0) < 1.0  # the mean force is held, the oscillation gone
        live = _live(held)[:, C["force_command"]]
        # no step anywhere: the largest change of the force command in a cycle is the sine's own
        assert np.max(np.abs(np.diff(live))) <= 2 * math.pi * 5.0 * 5000.0 * DT * 1.01


def test_a_swept_sine_starts_and_ends_at_its_mean():
    seg = Sweep(
        start_frequency_Hz=1.0, stop_frequency_Hz=7.3, amplitude_N=20_000.0, mean_N=0.0, mode="swept", duration_s=3.1
    )
    t = np.array([0.0, seg.duration_s])
    f, _ = seg.setpoints(t, Setpoint())
    assert np.allclose(f, 0.0, atol=1e-6)
    t = np.arange(0, 3101) * DT
    f, _ = seg.setpoints(t, Setpoint())
    assert np.max(np.abs(np.diff(f))) <= 2 * math.pi * 7.3 * 20_000.0 * DT * 1.01


def test_the_taper_bound_holds_for_sampled_tapers():
    """hold_taper_s's bound against the discrete taper the cycle makes, at many phases."""
    limits = TaperLimits(0.5, 3.0)
    t = np.arange(0, 4000) * DT
    x = AMPLITUDE_M * np.sin(2 * np.pi * FREQUENCY_HZ * t)
    taper = hold_taper_s(np.zeros_like(x), x, DT, 0.25, limits)
    assert taper >= 0.25
    v_bound, a_bound = taper_peaks(
        taper, 0.0, 0.0, AMPLITUDE_M, 2 * np.pi * 2 * AMPLITUDE_M, (4 * np.pi) ** 2 * AMPLITUDE_M
    )
    assert a_bound <= 3.0 and v_bound <= 0.5
    n = int(round(taper / DT))
    s = np.arange(1, n + 1) * DT
    g = np.cos(0.5 * np.pi * s / taper) ** 2
    for phase in np.linspace(0, 2 * np.pi, 16, endpoint=False):
        tau = np.cumsum(g) * DT  # read at the rate g
        xc = g * AMPLITUDE_M * np.sin(2 * np.pi * FREQUENCY_HZ * tau + phase)
        xc = np.concatenate(
            [[AMPLITUDE_M * np.sin(phase - 2 * np.pi * FREQUENCY_HZ * DT)], [AMPLITUDE_M * np.sin(phase)], xc]
        )
        assert np.max(np.abs(np.diff(xc, 2))) / DT**2 <= a_bound * 1.01
        assert np.max(np.abs(np.diff(xc))) / DT <= v_bound * 1.01


def _with(config: RigConfig, *extra: DetectorSpec, **supervisor) -> RigConfig:
    cfg = config.replace(limits=LimitsConfig(tuple(limits_config(config).detector) + extra))
    return cfg.replace(supervisor={"hold_timeout_s": 0.0, **supervisor})


def test_a_hold_limit_whose_condition_stays_escalates_to_stop(config):
    cfg = _with(
        config, DetectorSpec("hold_at_6k", "hold", channel="force_command", high=6_000.0), hold_escalation_s=0.3
    )
    sup = Supervisor(cfg, SimBackend(cfg))
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    try:
        result = sup.run([Ramp(force_N=8_000.0, duration_s=0.4)])
    finally:
        sup.close()
    assert result.status == "stopped" and "hold_at_6k still violated" in result.reason
    assert "hold_escalation_s" in result.reason
    rows, _ = _collect(sub)
    holding = rows[rows[:, C["state"]] == State.HOLDING.code]
    assert 0.3 <= len(holding) * DT <= 0.4  # the taper (none: a ramp of force), then 0.3 s


def test_a_hold_limit_whose_condition_clears_stays_held(config):
    cfg = _with(
        config, DetectorSpec("hold_at_6k", "hold", channel="force_command", high=6_000.0), hold_escalation_s=0.3
    )
    proc = [Ramp(force_N=5_000.0, duration_s=0.2), SineForce(amplitude_N=2000.0, frequency_Hz=2.0, cycles=6)]
    sup = Supervisor(cfg, SimBackend(cfg))
    try:
        sup.step()
        sup.operator.arm()
        _step_until(sup, State.ARMED)
        sup.operator.run(proc)
        _step_until(sup, State.HOLDING)
        sup.step(2000)  # the oscillation has tapered out to the 5 kN mean: the limit's condition is gone
        assert sup.state is State.HOLDING
        sup.operator.stop()
        _step_until(sup, State.READY)
    finally:
        sup.close()


def test_a_stop_mid_disturbance_tapers_it_out_too(config):
    sup = Supervisor(config, SimBackend(config))
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    try:
        sup.step()
        sup.operator.arm()
        _step_until(sup, State.ARMED)
        sup.operator.run(_disturbance())
        _step_until(sup, State.RUNNING)
        sup.step(int(round((0.3 + 1.75 / FREQUENCY_HZ) / DT)))  # where it moves fastest
        sup.operator.stop()
        _step_until(sup, State.READY)
        rows, events = _collect(sub)
    finally:
        sup.close()
    xc = rows[:, C["position_command"]]
    v = np.diff(xc) / DT
    assert np.max(np.abs(v)) <= 2 * math.pi * FREQUENCY_HZ * AMPLITUDE_M * 1.001  # no step to rest
    assert np.max(np.abs(np.diff(xc, 2))) / DT**2 <= config.driving_actuator.max_acceleration_m_s2
    assert abs(xc[-1]) < 1e-3  # at rest at the disturbance's mean
    assert [e.data["status"] for e in events if e.kind == "run_end"] == ["stopped"]
