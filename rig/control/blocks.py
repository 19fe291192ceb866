"""The control law's blocks as pure functions, one per block of Figure 6.

Compiled with numba so the law runs at 1 kHz with room to spare; each is testable on its own.
Discretisation of the continuous blocks at period T uses the bilinear (Tustin) map, which keeps
the DC gain exact and maps the stable half plane onto the unit disc.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def dead_band(e: float, width: float) -> float:
    """Zero inside +/- width, continuous outside (section 5: avoids friction limit cycles)."""
    if e > width:
        return e - width
    if e < -width:
        return e + width
    return 0.0


@njit(cache=True)
def saturate(v: float, limit: float) -> float:
    """Clamp to +/- limit."""
    if v > limit:
        return limit
    if v < -limit:
        return -limit
    return v


def tustin_first_order(b1: float, b0: float, a1: float, a0: float, period_s: float) -> tuple[float, float, float]:
    """Coefficients (c0, c1, d1) of y_k = c0 u_k + c1 u_{k-1} - d1 y_{k-1} for (b1 s + b0)/(a1 s + a0)."""
    k = 2.0 / period_s
    den = a1 * k + a0
    return (b1 * k + b0) / den, (b0 - b1 * k) / den, (a0 - a1 * k) / den


@njit(cache=True)
def first_order_step(u: float, u_prev: float, y_prev: float, c0: float, c1: float, d1: float) -> float:
    """One step of a discretised first-order transfer function."""
    return c0 * u + c1 * u_prev - d1 * y_prev


@njit(cache=True)
def load_adaptive_gain(force_N: float, area_m2: float, supply_Pa: float, delta_Pa: float, k_x: float) -> float:
    """X of equation (2): sqrt(p_s / (p_s + Delta - k_x |F/A|)); load pressure clamped to p_s."""
    p_load = abs(force_N) / area_m2
    if p_load > supply_Pa:
        p_load = supply_Pa
    return math.sqrt(supply_Pa / (supply_Pa + delta_Pa - k_x * p_load))


@njit(cache=True)
def speed_compensation_gain(
    force_N: float, area_m2: float, supply_Pa: float, delta_Pa: float, coefficient: float, exponent: float
) -> float:
    """Y of equation (6), read as 1 + c (|F| / (A (p_s + Delta)))^n (see docs/control-law.md)."""
    ratio = abs(force_N) / (area_m2 * (supply_Pa + delta_Pa))
    if ratio <= 0.0:
        return 1.0
    return 1.0 + coefficient * ratio**exponent
