"""Flow through orifices and servovalve metering edges (pure, compiled functions).

Turbulent orifice flow q = K * sign(dp) * sqrt(|dp|) has infinite slope at dp = 0, which no fixed-step
integrator survives; below a transition pressure p_t the flow turns laminar. We use the smooth law
q = K * dp / sqrt(|dp| + p_t), which is laminar (slope K / sqrt(p_t)) near zero and turbulent far from
it. Every coefficient K is calibrated at the component's rated point through this same function, so
each rated figure the paper gives (section 4) is met exactly.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, fastmath=False)
def orifice_shape(dp: float, p_t: float) -> float:
    """dp / sqrt(|dp| + p_t): the regularised signed square root, in sqrt(Pa)."""
    return dp / math.sqrt(abs(dp) + p_t)


@njit(cache=True)
def orifice_flow(k: float, dp: float, p_t: float) -> float:
    """Flow (m^3/s) through an orifice of coefficient k (m^3/s/sqrt(Pa)) under drop dp (Pa)."""
    return k * orifice_shape(dp, p_t)


@njit(cache=True)
def orifice_conductance_max(k: float, p_t: float) -> float:
    """Largest slope d q / d dp of the orifice law (at dp = 0), m^3/(s Pa): bounds the stiffness."""
    return k / math.sqrt(p_t)


def orifice_coefficient(rated_flow_m3_s: float, rated_drop_Pa: float, p_t: float) -> float:
    """K such that orifice_flow(K, rated_drop, p_t) == rated_flow."""
    return rated_flow_m3_s / float(orifice_shape(rated_drop_Pa, p_t))


@njit(cache=True)
def servovalve_line_flows(
    x: float, k_edge: float, g_leak: float, p_supply: float, p_return: float, p1: float, p2: float, p_t: float
) -> tuple[float, float]:
    """Flows into control lines 1 and 2 (m^3/s) of a critical-centre four-way valve at spool x.

    x > 0 opens supply -> line 1 and line 2 -> return; x < 0 the other pair. Each metering edge passes
    k_edge * |x| * sqrt(drop); a laminar leakage g_leak per edge models the clearance flow at null.
    """
    q1 = g_leak * ((p_supply - p1) - (p1 - p_return))
    q2 = g_leak * ((p_supply - p2) - (p2 - p_return))
    if x > 0.0:  # only the open pair of edges passes flow (the closed pair's terms are exactly zero)
        q1 += k_edge * x * orifice_shape(p_supply - p1, p_t)
        q2 -= k_edge * x * orifice_shape(p2 - p_return, p_t)
    elif x < 0.0:
        q1 -= k_edge * -x * orifice_shape(p1 - p_return, p_t)
        q2 += k_edge * -x * orifice_shape(p_supply - p2, p_t)
    return q1, q2


@njit(cache=True)
def symmetric_valve_load_flow(
    x: float, k_edge: float, p_supply: float, p_return: float, p_load: float, p_t: float
) -> float:
    """Load flow (m^3/s) of a symmetric four-way valve feeding a symmetric actuator (driving actuator)."""
    sgn = 1.0 if x >= 0.0 else -1.0
    return k_edge * x * orifice_shape(0.5 * (p_supply - p_return - sgn * p_load), p_t)
