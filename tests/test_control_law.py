"""Every block of the force law (Figure 6, equations (1)-(6)) on its own, then the law as a whole."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.control.blocks import (
    dead_band,
    first_order_step,
    load_adaptive_gain,
    metered_command,
    metering_direction,
    saturate,
    speed_compensation_gain,
    tustin_first_order,
)
from rig.control.law import AdaptiveForceLaw, LawParams
from rig.control.position import PositionController, PositionParams, flow_gain_correction


@given(st.floats(-1e6, 1e6), st.floats(0, 1e4))
def test_dead_band_is_zero_inside_and_shifted_outside(e, width):
    out = dead_band(e, width)
    if abs(e) <= width:
        assert out == 0.0
    else:
        assert out == pytest.approx(e - math.copysign(width, e))
        assert math.copysign(1, out) == math.copysign(1, e)


@given(st.floats(-1e3, 1e3), st.floats(0, 10))
def test_saturation_clamps(v, limit):
    out = saturate(v, limit)
    assert -limit <= out <= limit
    if abs(v) <= limit:
        assert out == v


def _run_filter(coeffs, u):
    y, u_prev, y_prev = [], u[0], None
    c0, c1, d1 = coeffs
    y_prev = u[0] * (c0 + c1) / (1 + d1)
    for uk in u:
        yk = first_order_step(uk, u_prev, y_prev, c0, c1, d1)
        y.append(yk)
        u_prev, y_prev = uk, yk
    return np.array(y)


def test_lag_network_has_gain_Hp_at_dc_and_Hp_over_3_at_high_frequency():
    hp, tz, T = 2e-5, 0.04, 1e-3
    coeffs = tustin_first_order(hp * tz, hp, 3 * tz, 1.0, T)
    u = np.r_[np.zeros(10), np.ones(3000)]
    y = _run_filter(coeffs, u)
    assert y[10] == pytest.approx(hp / 3, rel=0.02)  # the step's first sample: high-frequency gain
    assert y[-1] == pytest.approx(hp, rel=1e-3)  # settled: DC gain H_p
    # the lag time constant tau_p3 = 3 tau_z3: 63 % of the way from Hp/3 to Hp after 3 tz
    k = 10 + int(3 * tz / T)
    assert (y[k] - hp / 3) / (hp - hp / 3) == pytest.approx(1 - math.exp(-1), abs=0.02)


A, PS, DELTA = 2.8e-3, 28e6, 2e6


def test_load_adaptive_gain_is_equation_2_on_the_side_that_meters_into_the_loaded_line():
    for force in (0.0, 33000.0, -33000.0, 70000.0):
        meter = math.copysign(1.0, force)
        expected = math.sqrt(PS / (PS + DELTA - abs(force) / A))
        assert load_adaptive_gain(force, A, PS, DELTA, 1.0, meter) == pytest.approx(expected)
        # letting the loaded line out the edges see p_s + p_L: the load term changes sign
        relieve = math.sqrt(PS / (PS + DELTA + abs(force) / A))
        assert load_adaptive_gain(force, A, PS, DELTA, 1.0, -meter) == pytest.approx(relieve)
        # in between: linear in the direction, through the mean at null
        mid = load_adaptive_gain(force, A, PS, DELTA, 1.0, 0.25 * meter)
        assert mid == pytest.approx(0.5 * (expected + relieve) + 0.125 * (expected - relieve))
    assert load_adaptive_gain(70000.0, A, PS, DELTA, 1.0, 1.0) > load_adaptive_gain(0.0, A, PS, DELTA, 1.0, 1.0)
    # beyond the supply pressure the load term is clamped: X stays finite
    assert math.isfinite(load_adaptive_gain(1e9, A, PS, DELTA, 1.0, 1.0))


@pytest.mark.parametrize("force", [20000.0, 33000.0, 55000.0])
def test_x_makes_up_the_flow_gain_of_either_metering_side(force):
    """The edge passes sqrt(p_s - p_r -/+ p_L): with X of each side the loop gain is alike on both
    sides (within 15 % up to 55 kN: Delta keeps X finite), where a direction-blind X leaves them 1.3-2.4
    times apart."""
    pr = 0.2e6
    p_l = force / A
    meter_flow = math.sqrt((PS - pr - p_l) / (PS - pr))
    relieve_flow = math.sqrt((PS - pr + p_l) / (PS - pr))
    meter = load_adaptive_gain(force, A, PS, DELTA, 1.0, 1.0) * meter_flow
    relieve = load_adaptive_gain(force, A, PS, DELTA, 1.0, -1.0) * relieve_flow
    assert relieve / meter == pytest.approx(1.0, abs=0.15)
    blind = load_adaptive_gain(force, A, PS, DELTA, 1.0, 1.0) * relieve_flow
    assert blind / meter > 1.25


def test_speed_compensation_gain_is_the_same_correction_with_its_own_parameters():
    assert speed_compensation_gain(0.0, A, PS, DELTA, 1.0, 1.0) == pytest.approx(math.sqrt(PS / (PS + DELTA)))
    for direction in (-1.0, -0.3, 0.0, 0.6, 1.0):
        assert speed_compensation_gain(33000.0, A, PS, DELTA, 1.0, direction) == pytest.approx(
            load_adaptive_gain(33000.0, A, PS, DELTA, 1.0, direction)
        )
    assert speed_compensation_gain(33000.0, A, PS, 1e6, 0.5, 1.0) == pytest.approx(
        math.sqrt(PS / (PS + 1e6 - 0.5 * 33000.0 / A))
    )


@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_metering_direction_is_odd_bounded_and_tends_to_the_sign(u):
    w = 0.002
    s = metering_direction(u * w, w)
    assert -1.0 < s < 1.0 or abs(u) > 30
    assert metering_direction(-u * w, w) == pytest.approx(-s, abs=1e-15)
    if abs(u) > 20:
        assert s == pytest.approx(math.copysign(1.0 - math.log(2.0) / abs(u), u), abs=1e-9)
    if abs(u) < 1e-3:
        assert s == pytest.approx(u / 2, abs=1e-9)


@given(
    st.floats(-70000.0, 70000.0),
    st.floats(-0.05, 0.05),
    st.floats(1e-7, 1e-3),
)
def test_valve_command_is_continuous_through_null_with_the_slope_of_one_side_or_the_other(force, demand, step):
    """The command X(sigma) d: its slope stays between the two sides' X, so there is no jump (and no
    switch to chatter) where the demand changes sign under load."""
    w = 0.002
    x_pos = load_adaptive_gain(force, A, PS, DELTA, 1.0, 1.0)
    x_neg = load_adaptive_gain(force, A, PS, DELTA, 1.0, -1.0)

    def command(d):
        return metered_command(d, 0.0, force, A, PS, DELTA, 1.0, DELTA, 1.0, w)[0]

    slope = (command(demand + step) - command(demand)) / step
    assert min(x_pos, x_neg) * (1 - 1e-6) - 1e-9 <= slope <= max(x_pos, x_neg) * (1 + 1e-6) + 1e-9
    assert abs(command(0.0)) == 0.0


def test_control_and_compensation_share_the_direction_of_their_sum():
    w = 0.002
    v, x, y, sigma = metered_command(0.01, -0.03, 33000.0, A, PS, DELTA, 1.0, DELTA, 1.0, w)
    assert sigma == pytest.approx(metering_direction(-0.02, w))
    assert x == pytest.approx(load_adaptive_gain(33000.0, A, PS, DELTA, 1.0, sigma))
    assert y == pytest.approx(speed_compensation_gain(33000.0, A, PS, DELTA, 1.0, sigma))
    assert v == pytest.approx(0.01 * x - 0.03 * y)
    assert sigma < -0.8 and x < 1.0  # the sum opens the valve to relieve line 1: the lower gain


def _law(cfg, **changes):
    return AdaptiveForceLaw(dataclasses.replace(LawParams.from_config(cfg), **changes))


def test_integrator_accumulates_the_dead_banded_error_and_saturates(cfg):
    # the demonstrator has no dead band (docs/control-law.md); the block stays, as Figure 6 has it
    law = _law(cfg, proportional_gain_1_N=0.0, derivative_gain_s_N=0.0, integrator_limit=0.05, dead_band_N=150.0)
    gp, db, T = law.params.integrator_gain_1_N_s, law.params.dead_band_N, law.params.period_s
    out = law.step(1000.0, 0.0, 0.0, 0.0, False)
    assert out.V_I == pytest.approx(gp * T * (1000.0 - db))
    law.reset()
    out = law.step(db * 0.5, 0.0, 0.0, 0.0, False)  # inside the dead band: no integration
    assert out.V_I == 0.0
    for _ in range(100000):
        out = law.step(50000.0, 0.0, 0.0, 0.0, False)
    assert out.V_I == pytest.approx(0.05)


def test_speed_compensation_switches_without_touching_the_force_loop(cfg):
    law_on, law_off = AdaptiveForceLaw.from_config(cfg), AdaptiveForceLaw.from_config(cfg)
    for k in range(200):
        v = 0.05 * math.sin(2 * math.pi * 2 * k * 1e-3)
        on = law_on.step(0.0, 14e6, 14e6, v, True)
        off = law_off.step(0.0, 14e6, 14e6, v, False)
    assert off.V_S == 0.0
    assert on.V_S != 0.0
    assert on.V_C == off.V_C
    assert on.valve_command == pytest.approx(off.valve_command + on.V_S)
    # the compensation is a velocity feed-forward of gain Y H_s (low-passed)
    lp = law_on.params
    assert abs(on.V_S) <= 1.01 * lp.comp_gain_s_m * 0.05 * on.Y


def test_force_feedback_is_area_times_pressure_difference(cfg):
    law = AdaptiveForceLaw.from_config(cfg)
    out = law.step(0.0, 20e6, 8e6, 0.0, False)
    assert out.force_N == pytest.approx(cfg.actuator.area_m2 * 12e6)


def test_law_starts_bumpless_at_a_standing_force(cfg):
    law = AdaptiveForceLaw.from_config(cfg)
    a = cfg.actuator.area_m2
    out = law.step(0.0, 14e6 + 5e6, 14e6, 0.0, False)
    assert out.V_D == pytest.approx(0.0)
    assert out.V_P == pytest.approx(law.params.proportional_gain_1_N * 5e6 * a, rel=1e-9)


def test_valve_command_never_exceeds_full_scale(cfg):
    law = AdaptiveForceLaw.from_config(cfg)
    for k in range(100):
        out = law.step(78000.0, 0.0, 28e6 * (k % 2), 0.4 * (-1) ** k, True)
        assert abs(out.valve_command) <= cfg.control.valve_command_limit


def test_position_controller_tracks_with_feed_forward(cfg):
    pc = PositionController(PositionParams.from_config(cfg))
    assert pc.step(0.0, 0.0) == 0.0
    u = pc.step(0.0001, 0.0)
    p = pc.params
    assert u == pytest.approx(p.gain_1_m * 1e-4 + p.feedforward_s_m * 1e-4 / p.period_s)
    assert pc.step(10.0, -10.0) == 1.0


@pytest.mark.parametrize("load_Pa", [-11e6, -3e6, 0.0, 5e6, 15e6])
@pytest.mark.parametrize("command", [-0.4, -0.01, 0.02, 0.3])
def test_position_loop_gives_its_loaded_valve_the_no_load_flow_on_either_side(cfg, load_Pa, command):
    """With its load pressure the driving actuator's loop corrects its valve's flow gain per side
    (rig.plant's symmetric valve law), so a motion reversal under load has no kink in the flow."""
    from rig.plant.hydraulics import symmetric_valve_load_flow

    p = PositionParams.from_config(cfg)
    h = cfg.hydraulics
    ps, pr, pt = h.supply_pressure_Pa, h.return_pressure_Pa, h.orifice_transition_Pa
    corrected = command * flow_gain_correction(command, load_Pa, p.pressure_span_Pa)
    loaded = symmetric_valve_load_flow(corrected, 1.0, ps, pr, load_Pa, pt)
    no_load = symmetric_valve_load_flow(command, 1.0, ps, pr, 0.0, pt)
    assert loaded == pytest.approx(no_load, rel=0.01)
    # the loop applies it: against the load the command grows, with it the command shrinks
    pc = PositionController(p)
    pc.step(0.0, 0.0)
    plain = p.gain_1_m * 1e-4 + p.feedforward_s_m * 1e-4 / p.period_s
    u = pc.step(1e-4, 0.0, load_Pa)
    assert u == pytest.approx(plain * flow_gain_correction(plain, load_Pa, p.pressure_span_Pa))
    assert (u > plain) == (load_Pa > 0.0) and (u < plain) == (load_Pa < 0.0)


def test_compensation_gains_in_the_config_are_equations_4_and_5(cfg):
    from rig.control.design import compensation_from_equations

    eq = compensation_from_equations(cfg)
    assert cfg.speed_compensation.gain_s_m == pytest.approx(eq.gain_s_m, rel=0.005)
    assert cfg.speed_compensation.lead_time_constant_s == pytest.approx(eq.lead_time_constant_s, rel=0.05)
