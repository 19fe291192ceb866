"""The twin as a whole: arming hydraulics, speed compensation, determinism, step-size independence."""

from __future__ import annotations

import numpy as np
import pytest
from engine_runs import channel, disturbance_procedure, run_text, segment_figures

from rig.backend import Command
from rig.plant.physics import S_BYPASS, S_VZ, S_Z
from sim_backend.backend import SimBackend

# Section 6's cases, each run through the run engine and read from its log by the report's analysis
CASE_0N_2HZ_OFF = (0.0, 0.0125, 2.0, False, 6)
CASE_0N_2HZ_ON = (0.0, 0.0125, 2.0, True, 6)
CASE_33KN_1HZ_ON = (33000.0, 0.0125, 1.0, True, 6)


def _hold(backend, n, energise, valve=0.0, setpoint=0.0):
    s = None
    for k in range(n):
        s = backend.read()
        backend.write(Command(k, valve, energise, setpoint))
    return backend.read() if s is not None else s


def test_arming_raises_line_pressures_and_closes_bypass_and_disarming_undoes_it(cfg):
    b = SimBackend(cfg)
    b.open()
    s = b.read()
    assert s.bypass_open and not s.solenoid_energised
    b.arm()
    s = _hold(b, 2000, True)
    assert not s.bypass_open and s.solenoid_energised
    assert s.supply_pressure_Pa == pytest.approx(cfg.hydraulics.supply_pressure_Pa, rel=0.01)
    assert min(s.p1_Pa, s.p2_Pa) > 0.25 * cfg.hydraulics.supply_pressure_Pa
    s = _hold(b, 300, False)
    assert s.bypass_open and s.supply_pressure_Pa < 0.1 * cfg.hydraulics.supply_pressure_Pa


def test_commands_do_nothing_until_the_node_outputs_are_enabled(cfg):
    b = SimBackend(cfg)
    b.open()
    s = _hold(b, 500, True, valve=0.5)
    assert not s.solenoid_energised and s.valve_command == 0.0 and s.bypass_open
    assert b.rig.x[S_BYPASS] == pytest.approx(1.0)


def test_speed_compensation_reduces_the_pressure_oscillation(cfg, tmp_path):
    text = disturbance_procedure("comp", [CASE_0N_2HZ_OFF, CASE_0N_2HZ_ON])
    fig = segment_figures(run_text(tmp_path, text, cfg).log)
    off, on = fig["case 0"], fig["case 1"]
    assert off["dp_amplitude_Pa"] / on["dp_amplitude_Pa"] > 3.0
    assert on["residual_force_N"] < off["residual_force_N"] / 3.0


def test_same_seed_same_run_other_seed_other_noise(cfg, tmp_path):
    text = disturbance_procedure("seeded", [(0.0, 0.0125, 2.0, True, 2)], settle_s=0.2)
    a = run_text(tmp_path, text, cfg, seed=7).log
    b = run_text(tmp_path, text, cfg, seed=7).log
    c = run_text(tmp_path, text, cfg, seed=8).log
    assert len({a, b, c}) == 3  # three logs
    for name in ("force", "dp"):
        assert np.array_equal(channel(a, name), channel(b, name)), name
    assert not np.array_equal(channel(a, "force"), channel(c, "force"))


def test_results_change_less_than_1_percent_when_the_step_is_halved(cfg, tmp_path):
    text = disturbance_procedure("steps", [CASE_0N_2HZ_OFF, CASE_33KN_1HZ_ON])
    base = segment_figures(run_text(tmp_path, text, cfg).log)
    fine = segment_figures(run_text(tmp_path, text, cfg, substep_factor=2).log)
    assert fine["case 0"]["dp_amplitude_Pa"] == pytest.approx(base["case 0"]["dp_amplitude_Pa"], rel=0.01)
    assert fine["case 1"]["residual_force_N"] == pytest.approx(base["case 1"]["residual_force_N"], rel=0.01)


def test_vehicle_mode_moves_the_car_body_on_its_suspension(cfg):
    vcfg = cfg.replace(rig={"mode": "vehicle"})
    b = SimBackend(vcfg)
    b.open()
    b.arm()
    _hold(b, 1500, True)
    # a steady push of the actuators displaces the car body by about F / k
    z0 = b.rig.x[S_Z]
    for k in range(4000):
        s = b.read()
        b.write(Command(k, 0.003, True, 0.0))
    assert abs(b.rig.x[S_Z] - z0) > 1e-4
    assert np.isfinite(b.rig.x[S_VZ])
    assert s.seq > 0
