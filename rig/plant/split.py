"""A cheaper control period for batches of twins: RK4 on the plant, the transducers solved exactly.

The transducers (rig.plant.physics.TRANSDUCER_STATES: the pressure transducers' 1 kHz second-order
filters, the velocity and position transducers' first-order ones) are the stiffest states of the
armed rig (|lambda| about 6,300 1/s against about 2,000 1/s for the rest), yet they only read the
plant: nothing feeds back from them. So the plant's own states are advanced by RK4 with substeps
chosen from their own stiffness (rig.plant.physics.plant_stiffness_bound: one substep on each side
of the I/O delay when armed), and after each substep every filter takes the exact solution of its
linear equation for an input that moves linearly from the substep's start value to its end value
(first-order hold). The filters' transition coefficients depend only on the substep and their own
parameters; they are kept in a small cache (``CACHE_SIZE`` floats) and recomputed when either changes.

Selected per I/O node by ``[simulation] integrator = "split"`` (sim_backend.io_node); the RK4 of
rig.plant.physics.advance_period stays the default. docs/twin.md gives the step-halving figures.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.plant.params import P_WPOS, P_WR, P_WVEL, P_ZR
from rig.plant.physics import (
    S_P1,
    S_P2,
    S_SP1,
    S_SP1_D,
    S_SP2,
    S_SP2_D,
    S_SPOS,
    S_SVEL,
    S_VD,
    S_VZ,
    S_XD,
    TRANSDUCER_STATES,
    plant_derivatives,
    plant_stiffness_bound,
    project,
)

# The transducer states are one contiguous run of indices: the RK4 loops step around them.
FIRST_TRANSDUCER = min(TRANSDUCER_STATES)
LAST_TRANSDUCER = max(TRANSDUCER_STATES)
assert sorted(TRANSDUCER_STATES) == list(range(FIRST_TRANSDUCER, LAST_TRANSDUCER + 1))

# One cache slot: the key (substep and filter parameters) and the coefficients computed from it.
C_H, C_WR, C_ZR, C_WVEL, C_WPOS = 0, 1, 2, 3, 4  # key
C_PHI00, C_PHI01, C_PHI10, C_PHI11 = 5, 6, 7, 8  # pressure filter: transition matrix over h
C_AVEL, C_APOS = 9, 10  # first-order filters: exp(-w h)
SLOT = 11
CACHE_SIZE = 2 * SLOT  # one slot for each side of the I/O delay
MAX_SUBSTEPS = 1000  # a state gone non-finite (a diverging twin) must not ask for endless substeps


def new_cache() -> np.ndarray:
    """An empty coefficient cache (NaN keys match nothing)."""
    return np.full(CACHE_SIZE, math.nan)


@njit(cache=True)
def second_order_transition(omega: float, zeta: float, h: float) -> tuple[float, float, float, float]:
    """exp(A h) for y'' = -omega^2 y - 2 zeta omega y' (state y, y'), any damping ratio >= 0."""
    s2 = 1.0 - zeta * zeta
    if s2 > 1e-12:  # under-damped
        wd = omega * math.sqrt(s2)
        c = math.cos(wd * h)
        s = math.sin(wd * h) / wd
    elif s2 < -1e-12:  # over-damped
        wd = omega * math.sqrt(-s2)
        c = math.cosh(wd * h)
        s = math.sinh(wd * h) / wd
    else:  # critically damped
        c = 1.0
        s = h
    e = math.exp(-zeta * omega * h)
    zw = zeta * omega
    return e * (c + zw * s), e * s, -e * omega * omega * s, e * (c - zw * s)


@njit(cache=True)
def _coefficients(p: np.ndarray, h: float, c: np.ndarray, o: int) -> None:
    """Fill cache slot ``o`` for substep ``h`` unless it already holds them."""
    wr, zr, wvel, wpos = p[P_WR], p[P_ZR], p[P_WVEL], p[P_WPOS]
    if c[o + C_H] == h and c[o + C_WR] == wr and c[o + C_ZR] == zr and c[o + C_WVEL] == wvel and c[o + C_WPOS] == wpos:
        return
    f00, f01, f10, f11 = second_order_transition(wr, zr, h)
    c[o + C_PHI00] = f00
    c[o + C_PHI01] = f01
    c[o + C_PHI10] = f10
    c[o + C_PHI11] = f11
    c[o + C_AVEL] = math.exp(-wvel * h)
    c[o + C_APOS] = math.exp(-wpos * h)
    c[o + C_H] = h
    c[o + C_WR] = wr
    c[o + C_ZR] = zr
    c[o + C_WVEL] = wvel
    c[o + C_WPOS] = wpos


@njit(cache=True)
def _second_order_hold(
    x: np.ndarray, iy: int, iyd: int, u0: float, u1: float, h: float, omega: float, zeta: float, c: np.ndarray, o: int
) -> None:
    """y'' = omega^2 (u - y) - 2 zeta omega y' over h for u linear from u0 to u1, exactly.

    With r = (u1 - u0) / h, e = y - u + 2 zeta r / omega is free of the input (e'' = -omega^2 e -
    2 zeta omega e'), so it moves by the transition matrix alone."""
    r = (u1 - u0) / h
    b = 2.0 * zeta * r / omega
    e0 = x[iy] - u0 + b
    ed0 = x[iyd] - r
    x[iy] = u1 - b + c[o + C_PHI00] * e0 + c[o + C_PHI01] * ed0
    x[iyd] = r + c[o + C_PHI10] * e0 + c[o + C_PHI11] * ed0


@njit(cache=True)
def _first_order_hold(x: np.ndarray, i: int, u0: float, u1: float, h: float, w: float, a: float) -> None:
    """y' = w (u - y) over h for u linear from u0 to u1, exactly (a = exp(-w h))."""
    lag = (u1 - u0) / (w * h)  # the steady lag of y behind a ramp of that slope
    x[i] = u1 - lag + a * (x[i] - u0 + lag)


@njit(cache=True)
def split_steps(
    x: np.ndarray, u: np.ndarray, p: np.ndarray, duration: float, n_sub: int, work: np.ndarray, c: np.ndarray, o: int
) -> None:
    """``n_sub`` substeps over ``duration`` with inputs held: RK4 on the plant, then the transducers."""
    n = x.shape[0]
    h = duration / n_sub
    _coefficients(p, h, c, o)
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    lo, hi = FIRST_TRANSDUCER, LAST_TRANSDUCER + 1
    wr, zr, wvel, wpos = p[P_WR], p[P_ZR], p[P_WVEL], p[P_WPOS]
    for _ in range(n_sub):
        p1_0, p2_0, v_0, xd_0 = x[S_P1], x[S_P2], x[S_VD] - x[S_VZ], x[S_XD]
        plant_derivatives(x, u, p, k1)
        for i in range(lo):
            xt[i] = x[i] + 0.5 * h * k1[i]
        for i in range(hi, n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        plant_derivatives(xt, u, p, k2)
        for i in range(lo):
            xt[i] = x[i] + 0.5 * h * k2[i]
        for i in range(hi, n):
            xt[i] = x[i] + 0.5 * h * k2[i]
        plant_derivatives(xt, u, p, k3)
        for i in range(lo):
            xt[i] = x[i] + h * k3[i]
        for i in range(hi, n):
            xt[i] = x[i] + h * k3[i]
        plant_derivatives(xt, u, p, k4)
        for i in range(lo):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        for i in range(hi, n):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        project(x, u, p)
        _second_order_hold(x, S_SP1, S_SP1_D, p1_0, x[S_P1], h, wr, zr, c, o)
        _second_order_hold(x, S_SP2, S_SP2_D, p2_0, x[S_P2], h, wr, zr, c, o)
        _first_order_hold(x, S_SVEL, v_0, x[S_VD] - x[S_VZ], h, wvel, c[o + C_AVEL])
        _first_order_hold(x, S_SPOS, xd_0, x[S_XD], h, wpos, c[o + C_APOS])


@njit(cache=True)
def advance_period_split(
    x: np.ndarray,
    u_old: np.ndarray,
    u_new: np.ndarray,
    p: np.ndarray,
    period: float,
    delay: float,
    n_min: int,
    margin: float,
    work: np.ndarray,
    cache: np.ndarray,
) -> int:
    """rig.plant.physics.advance_period with split_steps: the previous inputs for ``delay``, the new
    ones for the rest, substeps from the plant's stiffness without the transducers'. Returns them."""
    want = plant_stiffness_bound(x, p) * period / margin
    n_sub = int(math.ceil(want)) if want < MAX_SUBSTEPS else MAX_SUBSTEPS  # NaN compares False
    n_sub = n_sub if n_sub > n_min else n_min
    if delay > 0.0:
        n_old = max(1, int(round(n_sub * delay / period)))
        split_steps(x, u_old, p, delay, n_old, work, cache, 0)
        split_steps(x, u_new, p, period - delay, max(1, n_sub - n_old), work, cache, SLOT)
    else:
        split_steps(x, u_new, p, period, n_sub, work, cache, SLOT)
    return n_sub
