"""The batched twin (sim_backend.twin.batch): each case is the simulator backend's own period, so it
agrees with SimulatedRig sample by sample; cases are independent; unstable cases are flagged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from engine_runs import disturbance_procedure, run_text, segment_figures

from rig.backend import Command
from rig.control.law import AdaptiveForceLaw
from sim_backend.backend import SimBackend
from sim_backend.twin.batch import Recording, TwinBatch, fast
from sim_backend.twin.kernel import ST_RUNNING

CHANNELS = ("force", "dp", "position", "velocity", "valve_command", "V_S")


def _lockstep(cfg, force_N, position_m, compensation, seed):
    """The simulator backend and the force law in lockstep (armed at once, the law always running), as
    the batch replays them. Per cycle: time, the law's force A (p1 - p2), dp, position, velocity, valve
    command, V_S."""
    backend = SimBackend(cfg, seed=seed)
    backend.open()
    backend.arm()
    law = AdaptiveForceLaw.from_config(cfg)
    out = np.empty((len(force_N), 7))
    for k in range(len(force_N)):
        s = backend.read()
        y = law.step_array(float(force_N[k]), s.p1_Pa, s.p2_Pa, s.velocity_m_s, bool(compensation[k]))
        out[k] = (k / cfg.control.rate_Hz, y[1], s.p1_Pa - s.p2_Pa, s.position_m, s.velocity_m_s, y[0], y[6])
        backend.write(Command(k, float(y[0]), True, float(position_m[k])))
    return out


def _schedule(n: int, amplitude_m: float = 0.008, force_N: float = 4000.0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(n) / 1000.0
    ramp = np.clip((t - 0.4) / 0.3, 0.0, 1.0)
    return force_N * ramp, amplitude_m * np.sin(2 * math.pi * 2.0 * t) * ramp


@pytest.mark.parametrize("integrator", ["rk4", "split"])
def test_each_case_equals_the_simulator_backend_sample_by_sample(cfg, integrator):
    n = 900
    configs = [
        cfg.replace(simulation={"integrator": integrator}),
        cfg.replace(simulation={"integrator": integrator}, hydraulics={"bulk_modulus_Pa": 0.9e9}),
        cfg.replace(simulation={"integrator": integrator}, servovalve={"natural_frequency_Hz": 70.0}),
    ]
    seeds = [3, 4, 5]
    force, pos = _schedule(n)
    comp = np.r_[np.zeros(n // 2), np.ones(n - n // 2)]
    batch = TwinBatch(configs, seeds)
    # _lockstep's loop: armed from the first cycle, solenoid energised, the law always running
    rec = batch.replay(np.full(n, ST_RUNNING), np.ones(n), force, pos, comp, record=Recording(("time",) + CHANNELS))
    for c, (config, seed) in enumerate(zip(configs, seeds, strict=True)):
        ref = _lockstep(config, force, pos, comp.astype(bool), seed)
        got = rec[c]
        assert got[:, 0] == pytest.approx(ref[:, 0], abs=1e-9)  # the node's clock adds periods
        for j in range(1, 6):
            assert np.array_equal(got[:, j], ref[:, j]), CHANNELS[j - 1]
        assert np.array_equal(got[:, 6], ref[:, 6])


def test_cases_do_not_depend_on_their_neighbours(cfg):
    n = 600
    force, pos = _schedule(n)
    comp = np.ones(n)
    configs = [cfg, cfg.replace(hydraulics={"bulk_modulus_Pa": 0.7e9}), cfg]
    big = TwinBatch(configs, seeds=[1, 2, 1])
    big.arm()
    a = big.run(force, pos, comp, record=Recording(CHANNELS))
    alone = TwinBatch([configs[1]], seeds=[2])
    alone.arm()
    b = alone.run(force, pos, comp, record=Recording(CHANNELS))
    assert np.array_equal(a[1], b[0])
    assert np.array_equal(a[0], a[2])  # same configuration and seed: the same run
    assert not np.array_equal(a[0], a[1])


def test_arming_follows_the_supervisor_checks_and_the_ramp_in(cfg):
    batch = TwinBatch([cfg, cfg.replace(servovalve={"null_leakage_m3_s": 2.5e-6})], seeds=[1, 1])
    rec, cycles = batch.arm(record=Recording(("time", "state", "p1", "p2", "bypass_open")))
    armed = batch.sq[:, 6]
    assert np.all(np.isfinite(armed))
    assert armed[1] > 1.5 * armed[0]  # half the leakage: the lines take about twice as long to fill
    k = int(round(armed[0] * 1000))
    assert rec[0, k, 1] == 3.0 and rec[0, k - 1, 1] == 2.0  # armed on the cycle its checks hold
    assert rec[0, k + 1, 1] == 4.0 and cycles[0] == k + 2  # then the run starts, as the supervisor's autorun
    assert np.isnan(rec[0, k + 2, 0])  # each case on its own clock: nothing more recorded for it
    assert min(rec[0, k, 2], rec[0, k, 3]) >= cfg.supervisor.arm_min_line_pressure_Pa
    n = 200
    rec = batch.run(np.full(n, 20000.0), np.zeros(n), np.ones(n), record=Recording(("force_command",)))
    step = cfg.supervisor.force_ramp_rate_N_s / cfg.control.rate_Hz
    assert rec[0, 0, 0] == pytest.approx(step)
    assert rec[0, 9, 0] == pytest.approx(10 * step)


def test_an_unstable_case_trips_and_is_flagged_not_averaged(cfg):
    n = 2000
    unstable = cfg.replace(control={"proportional_gain_1_N": 2.0e-4, "derivative_gain_s_N": 0.0})
    batch = TwinBatch([cfg, unstable], seeds=[1, 1], oscillation_trip_N=1000.0)
    batch.arm()
    rec = batch.run(np.full(n, 5000.0), np.zeros(n), np.ones(n), record=Recording(("force",)))
    assert not batch.tripped[0] and batch.tripped[1]
    assert set(batch.trip_causes(1)) & {"oscillation", "force"}
    t_trip = batch.envelope(1)["trip_at_s"]
    assert math.isfinite(t_trip)
    assert np.isnan(rec[1, -1, 0])  # nothing recorded after the trip
    assert np.all(np.isfinite(rec[0]))


def test_the_split_step_passes_the_step_halving_check_and_stays_with_rk4(cfg, tmp_path):
    # section 6's cases through the run engine, read from the logs by the report's analysis
    text = disturbance_procedure("steps", [(0.0, 0.0125, 2.0, False, 6), (33000.0, 0.0125, 1.0, True, 6)])
    split = fast(cfg)
    base = segment_figures(run_text(tmp_path, text, split).log)
    fine = segment_figures(run_text(tmp_path, text, split, substep_factor=2).log)
    rk4 = segment_figures(run_text(tmp_path, text, cfg).log)
    for case, key in (("case 0", "dp_amplitude_Pa"), ("case 1", "residual_force_N")):
        assert fine[case][key] == pytest.approx(base[case][key], rel=0.01)
        assert base[case][key] == pytest.approx(rk4[case][key], rel=0.01)


def test_a_compliant_fixture_yields_to_the_force_as_its_spring_says(quiet_cfg):
    k_fix = 2.0e7
    configs = [quiet_cfg, quiet_cfg.replace(rig={"fixture_stiffness_N_m": k_fix, "fixture_damping_N_s_m": 2.0e4})]
    batch = TwinBatch(configs, seeds=[1, 1])
    batch.arm()
    n = 1500
    rec = batch.run(
        np.full(n, 10000.0), np.zeros(n), np.ones(n), record=Recording(("force", "truth.car_body_position"))
    )
    assert np.all(rec[0, :, 1] == 0.0)  # the demonstrator's fixture is rigid (Figure 10)
    force, z = rec[1, -1, 0], rec[1, -1, 1]
    assert force == pytest.approx(10000.0, rel=0.02)
    assert z == pytest.approx(-force / k_fix, rel=0.05)  # the pair's reaction pushes the fixture back
