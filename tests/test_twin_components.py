"""Each physical figure the paper gives for a component, checked on the twin's own equations."""

from __future__ import annotations

import pytest

from rig.plant.derivation import PAPER_AREAS_M2, area_spread, derived_area_m2, supply_pressure_for
from rig.plant.params import plant_params
from rig.plant.physics import (
    S_BYPASS,
    S_P1,
    S_P2,
    S_PSV,
    S_SPOOL,
    actuator_flows,
    healthy_inputs,
    initial_state,
)

LPM = 60000.0


def _state(cfg):
    p = plant_params(cfg)
    x = initial_state(p)
    return x, healthy_inputs(solenoid=True), p


def test_actuator_area_agrees_three_ways_and_with_config(cfg):
    assert area_spread() < 0.02, PAPER_AREAS_M2
    assert cfg.actuator.area_m2 == pytest.approx(derived_area_m2(), rel=0.01)


def test_max_force_follows_from_area_and_supply(cfg):
    h = cfg.hydraulics
    force = cfg.actuator.area_m2 * (h.supply_pressure_Pa - h.return_pressure_Pa)
    assert force == pytest.approx(cfg.actuator.max_force_N, rel=0.005)
    assert h.supply_pressure_Pa == pytest.approx(
        supply_pressure_for(cfg.actuator.max_force_N, cfg.actuator.area_m2, h.return_pressure_Pa), rel=0.005
    )


def test_bypass_orifice_passes_0_6_lpm_at_21_MPa(cfg):
    pr = cfg.hydraulics.return_pressure_Pa
    x, u, p = _state(cfg)
    x[S_P1], x[S_P2], x[S_BYPASS], x[S_SPOOL] = pr + 21e6, pr, 0.0, 0.0
    _, _, q_orifice, q_bypass = actuator_flows(x, u, p)
    assert q_orifice * LPM == pytest.approx(0.6, rel=1e-9)
    assert q_bypass == 0.0


def test_bypass_valves_drop_0_27_MPa_at_45_lpm(cfg):
    pr = cfg.hydraulics.return_pressure_Pa
    x, u, p = _state(cfg)
    x[S_P1], x[S_P2], x[S_BYPASS] = pr + 0.27e6, pr, 1.0
    _, _, q_orifice, q_bypass = actuator_flows(x, u, p)
    assert q_bypass * LPM == pytest.approx(45.0, rel=1e-9)
    # and the open bypass dwarfs the fixed orifice, so the car body is decoupled
    assert q_bypass > 100 * q_orifice


def test_servovalve_rated_flow_58_lpm_at_3_MPa_valve_drop(cfg):
    """Rated flow read as the flow at full opening with 3 MPa across the valve (1.5 MPa per edge)."""
    pr = cfg.hydraulics.return_pressure_Pa
    x, u, p = _state(cfg)
    supply = pr + 10e6
    x[S_PSV], x[S_SPOOL], x[S_BYPASS] = supply, 1.0, 0.0
    x[S_P1] = supply - 1.5e6
    x[S_P2] = pr + 1.5e6
    q1, q2, _, _ = actuator_flows(x, u, p)
    assert q1 * LPM == pytest.approx(58.0, rel=0.01)
    assert -q2 * LPM == pytest.approx(58.0, rel=0.01)


def test_flow_consumption_6_7_lpm_for_20_mm_at_0_5_Hz(cfg, tmp_path):
    """Section 4's case through the run engine; the mean |flow| read from the log by the report."""
    from engine_runs import disturbance_procedure, run_text, segment_figures

    text = disturbance_procedure("flow", [(0.0, 0.020, 0.5, True, 4)])
    q = segment_figures(run_text(tmp_path, text, cfg).log)["case 0"]["mean_abs_flow_l_min"]
    assert q == pytest.approx(6.7, abs=0.2)
