"""`rig design` over the load range: both metering sides of the valve, compensation off and on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.control.design import (
    LOOPS,
    MIN_GM_DB,
    MIN_PM_DEG,
    PAPER_FORCES_N,
    RANGE_FORCES_N,
    LawGains,
    design_gains,
    law_gains,
    paper_margins,
    range_report,
    report_at,
)
from rig.control.law import LawParams
from rig.control.linearisation import frequency_grid, operating_point, plant_point


@pytest.fixture(scope="module")
def report(cfg):
    return range_report(cfg)


def test_the_range_covers_every_force_both_sides_and_compensation_off_and_on(report):
    seen = {(r.operating_force_N, r.side, r.compensation) for r in report.reports}
    for force in RANGE_FORCES_N:
        sides = ("spool +", "spool -") if force == 0.0 else ("metering", "relieving")
        for side in sides:
            for comp in (False, True):
                assert (force, side, comp) in seen
    assert {-70000.0, 70000.0, 55000.0, -55000.0, 33000.0, 0.0} <= set(RANGE_FORCES_N)


def test_both_sides_see_their_own_edge_flow_gain(cfg):
    """Letting the loaded line out the valve passes sqrt(p_s - p_r + p_L), metering into it
    sqrt(p_s - p_r - p_L): the linearised force per valve command differs by their ratio (2.4 at
    55 kN), which a linearisation at the holding opening alone never sees."""
    lp = LawParams.from_config(cfg)
    w = 2 * math.pi * np.array([5.0, 10.0, 20.0])
    x0 = operating_point(cfg, 55000.0)
    meter, relieve = (plant_point(cfg, 55000.0, side, x0, w) for side in (1, -1))
    assert (meter.metering, relieve.metering) == ("metering", "relieving")
    h = cfg.hydraulics
    p_l = 55000.0 / cfg.actuator.area_m2
    edge = math.sqrt(
        (h.supply_pressure_Pa - h.return_pressure_Pa + p_l) / (h.supply_pressure_Pa - h.return_pressure_Pa - p_l)
    )
    assert np.abs(relieve.force_response / meter.force_response) == pytest.approx(edge, rel=0.03)
    # the law opens the relieving side with the lower gain
    assert law_gains(lp, relieve)[-1].control < 0.8 < 1.5 < law_gains(lp, meter)[-1].control


def test_a_direction_blind_x_leaves_no_margin_on_the_relieving_side(cfg):
    """The issue's finding: equation (2) applied whichever way the valve meters (X of |F| alone) has
    a proportional loop gain margin below zero at 55 kN on the relieving side; the law's own X there
    keeps 8 dB."""
    lp = LawParams.from_config(cfg)
    w = frequency_grid(lp.period_s)
    x0 = operating_point(cfg, 55000.0)
    meter, relieve = (plant_point(cfg, 55000.0, side, x0, w) for side in (1, -1))
    blind = law_gains(lp, meter)[-1]  # the metering side's X and Y
    blind_rep = report_at(lp, relieve, LawGains("open", -1.0, blind.control, blind.compensation), True)
    own_rep = report_at(lp, relieve, law_gains(lp, relieve)[-1], True)
    assert blind_rep.proportional.gain_margin_dB < 0.0
    assert own_rep.proportional.gain_margin_dB >= MIN_GM_DB - 0.05


def test_default_gains_keep_8_dB_and_50_deg_everywhere_and_section_5_at_zero_force(report):
    worst = report.worst(LOOPS)
    assert worst.gain_margin.value >= MIN_GM_DB - 0.01, worst.gain_margin.where
    assert worst.phase_margin.value >= MIN_PM_DEG - 0.01, worst.phase_margin.where
    # at zero force, section 5: the inner loops near their 8 dB, the external loop near its 60 deg
    at_zero = report.select((0.0,))
    for loop in ("derivative", "proportional"):
        w = at_zero.worst((loop,))
        assert MIN_GM_DB - 0.01 <= w.gain_margin.value <= MIN_GM_DB + 2.5, (loop, w.gain_margin.value)
    ext = at_zero.worst(("external",))
    assert 55.0 <= ext.phase_margin.value <= 72.0 and ext.gain_margin.value >= MIN_GM_DB


def test_paper_table_margins_are_the_external_loop_worst_of_0_to_55_kN(cfg, report):
    pm = paper_margins(cfg)
    assert pm.gain_margin.report.operating_force_N in PAPER_FORCES_N
    assert pm.gain_margin.loop == pm.phase_margin.loop == "external"
    assert pm.gain_margin.value >= 8.0 and 50.0 <= pm.phase_margin.value <= 70.0
    # the same reports as the whole range gives for those points, compensation on
    sub = report.select(PAPER_FORCES_N, compensation=True).worst(("external",))
    assert sub.phase_margin.value == pytest.approx(pm.phase_margin.value, rel=1e-9)


def test_the_configured_gains_are_what_the_design_gives(cfg):
    """The configuration's comments say the gains come from `rig design --tune`: keep that true."""
    lp, steps = design_gains(cfg)
    c = cfg.control
    assert [s.loop for s in steps] == ["derivative", "proportional", "external"]
    assert lp.derivative_gain_s_N == pytest.approx(c.derivative_gain_s_N, rel=1e-9)
    assert lp.proportional_gain_1_N == pytest.approx(c.proportional_gain_1_N, rel=1e-9)
    assert lp.integrator_gain_1_N_s == pytest.approx(c.integrator_gain_1_N_s, rel=1e-9)
    assert all("range" in s.limited_by or "0 N" in s.limited_by for s in steps)
