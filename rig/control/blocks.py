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
    """Zero inside +/- width, continuous outside (section 5: against friction limit cycles; 0 on the
    demonstrator, whose force feedback friction does not hold: docs/control-law.md)."""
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
def metering_direction(demand: float, blend: float) -> float:
    """Which way the command opens the servovalve, -1 .. 1, as a smooth blend across null.

    sigma = (w / d) ln cosh(d / w) for a demand d and blend width w: +1 far on the supply -> line 1
    side, -1 far on the other, d / (2 w) near null. Gains interpolated linearly in sigma then make the
    command d X(sigma) = X_m d + X_d w ln cosh(d / w), whose slope X_m + X_d tanh(d / w) moves smoothly
    from one side's gain to the other's and never leaves the range between them: no switch to chatter
    where the valve sits near null, and no jump in the command where the demand changes sign."""
    u = demand / blend
    a = abs(u)
    if a < 1e-6:
        return 0.5 * u
    return (a + math.log1p(math.exp(-2.0 * a)) - math.log(2.0)) / u


@njit(cache=True)
def flow_gain_correction(force_N: float, area_m2: float, supply_Pa: float, delta_Pa: float, k: float) -> float:
    """sqrt(p_s / (p_s + Delta - k F / A)), F / A clamped to +/- p_s: equation (2)'s form for the valve
    opened to the supply -> line 1 side (F > 0 loads line 1: that edge meters into the loaded line)."""
    p_m = force_N / area_m2
    if p_m > supply_Pa:
        p_m = supply_Pa
    elif p_m < -supply_Pa:
        p_m = -supply_Pa
    return math.sqrt(supply_Pa / (supply_Pa + delta_Pa - k * p_m))


@njit(cache=True)
def load_adaptive_gain(
    force_N: float, area_m2: float, supply_Pa: float, delta_Pa: float, k_x: float, direction: float
) -> float:
    """X of equation (2) with the metering direction: on each side of the valve equation (2) with the
    load pressure that side's edges work against (sqrt(p_s - p_L) metering into the loaded line,
    sqrt(p_s + p_L) out of it), linear in ``direction`` (metering_direction) between the two.
    direction = sign(F) gives equation (2) as printed."""
    pos = flow_gain_correction(force_N, area_m2, supply_Pa, delta_Pa, k_x)
    neg = flow_gain_correction(-force_N, area_m2, supply_Pa, delta_Pa, k_x)
    return 0.5 * (pos + neg) + 0.5 * direction * (pos - neg)


@njit(cache=True)
def speed_compensation_gain(
    force_N: float, area_m2: float, supply_Pa: float, delta_Pa: float, k_y: float, direction: float
) -> float:
    """Y of equation (6), read as the flow-gain correction of equation (2) with its own Delta and
    load coefficient, with the metering direction as X (see docs/control-law.md)."""
    pos = flow_gain_correction(force_N, area_m2, supply_Pa, delta_Pa, k_y)
    neg = flow_gain_correction(-force_N, area_m2, supply_Pa, delta_Pa, k_y)
    return 0.5 * (pos + neg) + 0.5 * direction * (pos - neg)


@njit(cache=True)
def metered_command(
    control: float,
    compensation: float,
    force_N: float,
    area_m2: float,
    supply_Pa: float,
    x_delta_Pa: float,
    k_x: float,
    y_delta_Pa: float,
    k_y: float,
    blend: float,
) -> tuple[float, float, float, float]:
    """(X control + Y compensation, X, Y, sigma): the two flow demands (valve units at zero load)
    turned into the valve command, X and Y taken at the direction sigma their sum opens the valve.

    sigma follows this period's demand, not the spool or a past command, so the command is continuous
    through null: where the demand changes sign the command passes zero whatever X and Y do."""
    sigma = metering_direction(control + compensation, blend)
    x = load_adaptive_gain(force_N, area_m2, supply_Pa, x_delta_Pa, k_x, sigma)
    y = speed_compensation_gain(force_N, area_m2, supply_Pa, y_delta_Pa, k_y, sigma)
    return x * control + y * compensation, x, y, sigma
