"""The force law's tables: [control] (section 5, equations (1)-(3)) and [speed_compensation]
(equations (4)-(6)).

The control rate is bounded above at 5 kHz, five times the paper's 1 kHz: the servovalve's 85 Hz
bandwidth needs nothing near it, the CAN link is saturated well before it (docs/protocol.md), and
``rig check`` evaluates a procedure's setpoints at this rate (a day-long test at 5 kHz takes about
a minute to check; at 1e9 Hz it would never end). Gains are bounded a thousand times beyond the
designed values, where a loop is unstable by any margin.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.schema import POS, q

MAX_CONTROL_RATE_HZ = 5_000.0


@dataclass(frozen=True)
class Control:
    rate_Hz: float = q("Hz", "Controller recursion rate", **POS, hi=MAX_CONTROL_RATE_HZ)
    dead_band_N: float = q("N", "Dead band on the force error", 0.0, 1e6)
    integrator_gain_1_N_s: float = q("1/(N s)", "Integrator gain G_p", **POS, hi=1.0)
    integrator_limit: float = q("", "Saturation of the integrator output V_I (valve units)", **POS, hi=100.0)
    proportional_gain_1_N: float = q("1/N", "Proportional feedback gain H_p", 0.0, 0.01)
    lag_zero_time_constant_s: float = q("s", "Lag network zero tau_z3", **POS, hi=100.0)
    lag_pole_ratio: float = q("", "tau_p3 / tau_z3 (paper: 3)", 1.0, 1000.0)
    derivative_gain_s_N: float = q("s/N", "Derivative feedback gain H_D", 0.0, 1e-3)
    derivative_filter_s: float = q("s", "First-order filter on the derivative feedback", **POS, hi=10.0)
    x_delta_Pa: float = q("Pa", "Constant pressure term Delta in X, equation (2)", **POS, hi=1e8)
    x_load_coefficient: float = q("", "Load pressure coefficient k_x in X, equation (2)", 0.0, 1.0)
    metering_blend: float = q(
        "", "Command (valve units) over which X and Y blend from one metering side to the other", **POS, hi=1.0
    )
    valve_command_limit: float = q("", "Limit of the valve command V_A (D/A full scale)", **POS, hi=10.0)


@dataclass(frozen=True)
class SpeedCompensation:
    enabled: bool = q("", "Speed compensation on at start")
    gain_s_m: float = q("s/m", "H_s = A / G_Q, equation (4)", 0.0, 100.0)
    lead_time_constant_s: float = q("s", "tau_z5, equation (5)", 0.0, 10.0)
    velocity_filter_s: float = q(
        "s", "Low-pass on the velocity signal (keeps the structure's resonance out)", **POS, hi=10.0
    )
    acceleration_filter_s: float = q("s", "Filter on the derivative of the velocity signal", **POS, hi=10.0)
    y_delta_Pa: float = q("Pa", "Pressure term Delta in Y, equation (6) as read here", **POS, hi=1e8)
    y_load_coefficient: float = q("", "Load pressure coefficient k_y in Y, equation (6) as read here", 0.0, 1.0)
