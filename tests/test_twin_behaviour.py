"""The twin as a whole: arming hydraulics, speed compensation, determinism, step-size independence."""

from __future__ import annotations

import numpy as np
import pytest

from rig.backend import Command
from rig.experiments import SineCase, run_case
from rig.paper import sine_figures
from rig.plant.physics import S_BYPASS, S_VZ, S_Z
from sim_backend.backend import SimBackend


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


def test_speed_compensation_reduces_the_pressure_oscillation(cfg):
    off, _ = sine_figures(cfg, 0.0, 2.0, False)
    on, _ = sine_figures(cfg, 0.0, 2.0, True)
    assert off["dp_Pa"] / on["dp_Pa"] > 3.0
    assert on["residual_N"] < off["residual_N"] / 3.0


def test_same_seed_same_run_other_seed_other_noise(cfg):
    case = SineCase(0.0, 0.0125, 2.0, True, cycles=1, arm_s=0.5, settle_s=0.2)
    a = run_case(cfg, case, seed=7)
    b = run_case(cfg, case, seed=7)
    c = run_case(cfg, case, seed=8)
    assert np.array_equal(a.force_N, b.force_N) and np.array_equal(a.dp_Pa, b.dp_Pa)
    assert not np.array_equal(a.force_N, c.force_N)


def test_results_change_less_than_1_percent_when_the_step_is_halved(cfg):
    base, _ = sine_figures(cfg, 0.0, 2.0, False)
    fine, _ = sine_figures(cfg, 0.0, 2.0, False, substep_factor=2)
    assert fine["dp_Pa"] == pytest.approx(base["dp_Pa"], rel=0.01)
    base, _ = sine_figures(cfg, 33000.0, 1.0, True)
    fine, _ = sine_figures(cfg, 33000.0, 1.0, True, substep_factor=2)
    assert fine["residual_N"] == pytest.approx(base["residual_N"], rel=0.01)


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
