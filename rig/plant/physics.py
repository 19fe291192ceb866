"""The demonstrator's physics: ``derivatives(state, inputs, params)`` and nothing else.

Pure compiled functions of named states (S_*), inputs (U_*) and parameters (rig.plant.params.P_*).
Clocks, noise, quantisation and injected faults wrap this model from outside (sim_backend.simulated_rig).
Sign convention: y = bogie position - car body position is the force actuator's extension; line 1
volume grows with y (V1 = V_dead + A (L/2 + y)), so p1 > p2 pushes the bogie towards +y. Sections
cited are the paper's.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from rig.plant.hydraulics import (
    orifice_conductance_max,
    orifice_flow,
    servovalve_line_flows,
    symmetric_valve_load_flow,
)
from rig.plant.params import (
    P_A,
    P_A_D,
    P_B_D,
    P_B_VISC,
    P_BETA,
    P_C_FIX,
    P_C_STOP,
    P_C_SUSP,
    P_FC,
    P_G_LEAK,
    P_K_BYPASS,
    P_K_EDGE,
    P_K_EDGE_D,
    P_K_FIX,
    P_K_ORIFICE,
    P_K_STOP,
    P_K_SUSP,
    P_L_HALF,
    P_M_BODY,
    P_M_FIX,
    P_M_MOVING,
    P_P_MIN,
    P_P_T_BYPASS,
    P_PILOT_CLOSE,
    P_PILOT_OPEN,
    P_PR,
    P_PS,
    P_SPOOL_STOP,
    P_T,
    P_TAU_BYPASS,
    P_TAU_HPU,
    P_TAU_SHUTOFF,
    P_TAU_VD,
    P_V_D_TOTAL,
    P_V_DEAD,
    P_V_FRIC,
    P_VEHICLE,
    P_WPOS,
    P_WR,
    P_WV,
    P_WVEL,
    P_XD_STOP,
    P_ZR,
    P_ZV,
)

# States
S_SPOOL = 0  # servovalve spool position, units of rated opening (section 4: 85 Hz)
S_SPOOL_V = 1  # spool velocity, 1/s
S_P1 = 2  # control line 1 pressure, Pa
S_P2 = 3  # control line 2 pressure, Pa
S_XD = 4  # driving actuator (bogie) position, m
S_VD = 5  # driving actuator velocity, m/s
S_PLD = 6  # driving actuator load pressure, Pa
S_SPOOL_D = 7  # driving servovalve spool, units of rated opening
S_Z = 8  # car body position, m (vehicle mode; 0 in rig mode)
S_VZ = 9  # car body velocity, m/s
S_PSV = 10  # servovalve supply port and bypass pilot pressure, downstream of the shutoff valve, Pa
S_BYPASS = 11  # bypass valve opening, 0 closed .. 1 open
S_SP1 = 12  # pressure transducer 1 output (second-order filter), Pa
S_SP1_D = 13  # its derivative, Pa/s
S_SP2 = 14  # pressure transducer 2 output, Pa
S_SP2_D = 15  # its derivative, Pa/s
S_SVEL = 16  # velocity transducer output, m/s
S_SPOS = 17  # position transducer output, m
S_PS = 18  # power unit supply pressure, Pa
N_STATES = 19


# Inputs
U_VALVE = 0  # servovalve command after the D/A, units of rated current
U_SOLENOID = 1  # 1 when the shutoff valve solenoid is energised (as the valve actually responds)
U_DRIVE_VALVE = 2  # driving servovalve command
U_SUPPLY_ON = 3  # 1 while the power unit delivers pressure
U_SPOOL_JAM = 4  # NaN, or the opening at which the spool is jammed
U_BYPASS_FORCE = 5  # -1 healthy, 0 stuck closed, 1 stuck open
N_INPUTS = 6


@njit(cache=True)
def line_volumes(x: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """Oil volume of each control line (m^3): chambers from the stroke plus dead volume (section 4)."""
    y = x[S_XD] - x[S_Z]
    lh = p[P_L_HALF]
    y = min(max(y, -lh), lh)
    a = p[P_A]
    return p[P_V_DEAD] + a * (lh + y), p[P_V_DEAD] + a * (lh - y)


@njit(cache=True)
def actuator_flows(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> tuple[float, float, float, float]:
    """Servovalve flows into lines 1 and 2, fixed orifice and bypass valve flows from 1 to 2 (m^3/s)."""
    q1, q2 = servovalve_line_flows(x[S_SPOOL], p[P_K_EDGE], p[P_G_LEAK], x[S_PSV], p[P_PR], x[S_P1], x[S_P2], p[P_T])
    dp = x[S_P1] - x[S_P2]
    q_orifice = orifice_flow(p[P_K_ORIFICE], dp, p[P_T])
    q_bypass = x[S_BYPASS] * orifice_flow(p[P_K_BYPASS], dp, p[P_P_T_BYPASS])
    return q1, q2, q_orifice, q_bypass


@njit(cache=True)
def friction_force(v: float, p: np.ndarray) -> float:
    """Seal friction of the force actuator pair opposing relative velocity v (N)."""
    return p[P_FC] * math.tanh(v / p[P_V_FRIC]) + p[P_B_VISC] * v


@njit(cache=True)
def end_stop_force(pos: float, vel: float, limit: float, k: float, c: float) -> float:
    """Restoring force of a stiff, damped end stop at +/- limit (N); zero inside the travel."""
    if pos > limit:
        f = -k * (pos - limit) - c * vel
        return f if f < 0.0 else 0.0
    if pos < -limit:
        f = -k * (pos + limit) - c * vel
        return f if f > 0.0 else 0.0
    return 0.0


@njit(cache=True)
def derivatives(x: np.ndarray, u: np.ndarray, p: np.ndarray, dx: np.ndarray) -> None:
    """Time derivatives of every state, written into dx."""
    plant_derivatives(x, u, p, dx)
    transducer_derivatives(x, p, dx)


# The transducer states: outputs only (nothing in the plant reads them), linear filters of plant states.
TRANSDUCER_STATES = (S_SP1, S_SP1_D, S_SP2, S_SP2_D, S_SVEL, S_SPOS)


@njit(cache=True)
def plant_derivatives(x: np.ndarray, u: np.ndarray, p: np.ndarray, dx: np.ndarray) -> None:
    """Time derivatives of every state but the transducers' (TRANSDUCER_STATES are left as they are)."""
    a = p[P_A]
    beta = p[P_BETA]
    y = x[S_XD] - x[S_Z]
    ydot = x[S_VD] - x[S_VZ]

    # Servovalve spool: second-order, driven by the command; jammed spool does not move.
    if math.isnan(u[U_SPOOL_JAM]):
        wv = p[P_WV]
        dx[S_SPOOL] = x[S_SPOOL_V]
        dx[S_SPOOL_V] = wv * wv * (u[U_VALVE] - x[S_SPOOL]) - 2.0 * p[P_ZV] * wv * x[S_SPOOL_V]
    else:
        dx[S_SPOOL] = 0.0
        dx[S_SPOOL_V] = 0.0

    # Control lines: continuity with compressibility (hydraulic capacitance V / beta per line).
    q1, q2, q_or, q_bp = actuator_flows(x, u, p)
    v1, v2 = line_volumes(x, p)
    dp1 = beta / v1 * (q1 - a * ydot - q_or - q_bp)
    dp2 = beta / v2 * (q2 + a * ydot + q_or + q_bp)
    if x[S_P1] <= p[P_P_MIN] and dp1 < 0.0:
        dp1 = 0.0
    if x[S_P2] <= p[P_P_MIN] and dp2 < 0.0:
        dp2 = 0.0
    dx[S_P1] = dp1
    dx[S_P2] = dp2

    # Forces between bogie side (moving assembly) and car body side.
    f_hyd = a * (x[S_P1] - x[S_P2])
    f_fric = friction_force(ydot, p)
    f_stop = end_stop_force(y, ydot, p[P_L_HALF], p[P_K_STOP], p[P_C_STOP])
    f_susp = 0.0
    if p[P_VEHICLE] > 0.5:
        f_susp = -p[P_K_SUSP] * y - p[P_C_SUSP] * ydot
    f_on_bogie = f_hyd - f_fric + f_stop + f_susp

    # Driving actuator: symmetric cylinder, first-order servovalve, load pressure continuity.
    ad = p[P_A_D]
    qd = symmetric_valve_load_flow(x[S_SPOOL_D], p[P_K_EDGE_D], x[S_PS], p[P_PR], x[S_PLD], p[P_T])
    dx[S_PLD] = 4.0 * beta / p[P_V_D_TOTAL] * (qd - ad * x[S_VD])
    dx[S_SPOOL_D] = (u[U_DRIVE_VALVE] - x[S_SPOOL_D]) / p[P_TAU_VD]
    f_drive_stop = end_stop_force(x[S_XD], x[S_VD], p[P_XD_STOP], p[P_K_STOP], p[P_C_STOP])
    dx[S_XD] = x[S_VD]
    dx[S_VD] = (ad * x[S_PLD] - p[P_B_D] * x[S_VD] + f_on_bogie + f_drive_stop) / p[P_M_MOVING]

    # Car body: fixed in rig mode (Figure 10), on the passive suspension in vehicle mode (section 4).
    # A compliant fixture (rig.fixture_stiffness_N_m > 0) moves its mass on its own spring and damper.
    if p[P_VEHICLE] > 0.5:
        dx[S_Z] = x[S_VZ]
        dx[S_VZ] = -f_on_bogie / p[P_M_BODY]
    elif p[P_K_FIX] > 0.0:
        dx[S_Z] = x[S_VZ]
        dx[S_VZ] = (-f_on_bogie - p[P_K_FIX] * x[S_Z] - p[P_C_FIX] * x[S_VZ]) / p[P_M_FIX]
    else:
        dx[S_Z] = 0.0
        dx[S_VZ] = 0.0

    # Shutoff valve: energised ports supply to the servovalve and the pilots; de-energised, return.
    target = x[S_PS] if u[U_SOLENOID] > 0.5 else p[P_PR]
    dx[S_PSV] = (target - x[S_PSV]) / p[P_TAU_SHUTOFF]

    # Pilot-operated bypass valves: closed above pilot_close, fully open below pilot_open.
    if u[U_BYPASS_FORCE] < 0.0:
        b_target = (p[P_PILOT_CLOSE] - x[S_PSV]) / (p[P_PILOT_CLOSE] - p[P_PILOT_OPEN])
        b_target = min(max(b_target, 0.0), 1.0)
        dx[S_BYPASS] = (b_target - x[S_BYPASS]) / p[P_TAU_BYPASS]
    else:
        dx[S_BYPASS] = 0.0

    # Power unit.
    ps_target = p[P_PS] if u[U_SUPPLY_ON] > 0.5 else p[P_PR]
    dx[S_PS] = (ps_target - x[S_PS]) / p[P_TAU_HPU]


@njit(cache=True)
def transducer_derivatives(x: np.ndarray, p: np.ndarray, dx: np.ndarray) -> None:
    """Time derivatives of the transducer states: second-order pressure filters, first-order velocity
    and position (their inputs are plant states; they feed nothing back)."""
    wr = p[P_WR]
    dx[S_SP1] = x[S_SP1_D]
    dx[S_SP1_D] = wr * wr * (x[S_P1] - x[S_SP1]) - 2.0 * p[P_ZR] * wr * x[S_SP1_D]
    dx[S_SP2] = x[S_SP2_D]
    dx[S_SP2_D] = wr * wr * (x[S_P2] - x[S_SP2]) - 2.0 * p[P_ZR] * wr * x[S_SP2_D]
    dx[S_SVEL] = p[P_WVEL] * ((x[S_VD] - x[S_VZ]) - x[S_SVEL])
    dx[S_SPOS] = p[P_WPOS] * (x[S_XD] - x[S_SPOS])


# A state this close to zero is zero: a decaying state (the closed bypass valve's opening, 7 s after
# arming) would otherwise reach the subnormal floats, where every operation on it costs about a
# hundred times more, and stay there (RK4's tiny decrement rounds away at the smallest subnormal).
ZERO_FLOOR = 1e-200


@njit(cache=True)
def project(x: np.ndarray, u: np.ndarray, p: np.ndarray) -> None:
    """Apply the hard constraints after a step: spool end stops, cavitation floor, forced states, and
    states within ZERO_FLOOR of zero set to zero."""
    for i in range(x.shape[0]):
        if abs(x[i]) < ZERO_FLOOR:
            x[i] = 0.0
    stop = p[P_SPOOL_STOP]
    if not math.isnan(u[U_SPOOL_JAM]):
        x[S_SPOOL] = u[U_SPOOL_JAM]
        x[S_SPOOL_V] = 0.0
    elif x[S_SPOOL] > stop:
        x[S_SPOOL] = stop
        if x[S_SPOOL_V] > 0.0:
            x[S_SPOOL_V] = 0.0
    elif x[S_SPOOL] < -stop:
        x[S_SPOOL] = -stop
        if x[S_SPOOL_V] < 0.0:
            x[S_SPOOL_V] = 0.0
    if x[S_P1] < p[P_P_MIN]:
        x[S_P1] = p[P_P_MIN]
    if x[S_P2] < p[P_P_MIN]:
        x[S_P2] = p[P_P_MIN]
    if u[U_BYPASS_FORCE] >= 0.0:
        x[S_BYPASS] = u[U_BYPASS_FORCE]
    x[S_SPOOL_D] = min(max(x[S_SPOOL_D], -1.0), 1.0)


@njit(cache=True)
def stiffness_bound(x: np.ndarray, p: np.ndarray) -> float:
    """An upper estimate of the fastest eigenvalue magnitude (1/s), to choose the substep."""
    lam_sensor = p[P_WR] * (p[P_ZR] + 1.0)
    return max(plant_stiffness_bound(x, p), lam_sensor, p[P_WPOS], p[P_WVEL])


@njit(cache=True)
def plant_stiffness_bound(x: np.ndarray, p: np.ndarray) -> float:
    """As stiffness_bound, for every state but the transducers' (rig.plant.split solves those exactly)."""
    v1, v2 = line_volumes(x, p)
    cmin = min(v1, v2) / p[P_BETA]
    g = (
        2.0 * orifice_conductance_max(p[P_K_ORIFICE], p[P_T])
        + 2.0 * x[S_BYPASS] * orifice_conductance_max(p[P_K_BYPASS], p[P_P_T_BYPASS])
        + 2.0 * abs(x[S_SPOOL]) * orifice_conductance_max(p[P_K_EDGE], p[P_T])
        + 4.0 * p[P_G_LEAK]
    )
    lam_lines = g / cmin
    lam_spool = p[P_WV] * (p[P_ZV] + 1.0)
    a = p[P_A]
    k_hyd = p[P_BETA] * a * a * (1.0 / v1 + 1.0 / v2) + 4.0 * p[P_BETA] * p[P_A_D] ** 2 / p[P_V_D_TOTAL]
    lam_mech = math.sqrt((k_hyd + p[P_K_STOP]) / p[P_M_MOVING])
    lam = max(lam_lines, lam_spool, lam_mech, 1.0 / p[P_TAU_VD])
    if p[P_VEHICLE] < 0.5 and p[P_K_FIX] > 0.0:  # a compliant fixture: its mass on the spring and the lines
        k_fix = p[P_K_FIX] + p[P_BETA] * a * a * (1.0 / v1 + 1.0 / v2) + p[P_K_STOP]
        lam = max(lam, math.sqrt(k_fix / p[P_M_FIX]) + p[P_C_FIX] / p[P_M_FIX])
    return lam


@njit(cache=True)
def _rk4_steps(x: np.ndarray, u: np.ndarray, p: np.ndarray, duration: float, n_sub: int, work: np.ndarray) -> None:
    n = x.shape[0]
    h = duration / n_sub
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    for _ in range(n_sub):
        derivatives(x, u, p, k1)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k1[i]
        derivatives(xt, u, p, k2)
        for i in range(n):
            xt[i] = x[i] + 0.5 * h * k2[i]
        derivatives(xt, u, p, k3)
        for i in range(n):
            xt[i] = x[i] + h * k3[i]
        derivatives(xt, u, p, k4)
        for i in range(n):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        project(x, u, p)


@njit(cache=True)
def advance_period(
    x: np.ndarray,
    u_old: np.ndarray,
    u_new: np.ndarray,
    p: np.ndarray,
    period: float,
    delay: float,
    n_min: int,
    margin: float,
    work: np.ndarray,
) -> int:
    """One control period: the previous inputs for ``delay`` (the I/O latency), the new ones for the
    rest; RK4 substeps chosen from the state's stiffness. Returns the substeps used."""
    n_sub = substeps_for(x, p, period, n_min, margin)
    if delay > 0.0:
        n_old = max(1, int(round(n_sub * delay / period)))
        _rk4_steps(x, u_old, p, delay, n_old, work)
        _rk4_steps(x, u_new, p, period - delay, max(1, n_sub - n_old), work)
    else:
        _rk4_steps(x, u_new, p, period, n_sub, work)
    return n_sub


@njit(cache=True)
def substeps_for(x: np.ndarray, p: np.ndarray, period: float, n_min: int, margin: float) -> int:
    """Substeps per period: at least n_min, more when the state is stiffer (bypass open, spool wide open)."""
    lam = stiffness_bound(x, p)
    n = int(math.ceil(lam * period / margin))
    return n if n > n_min else n_min


def healthy_inputs(valve: float = 0.0, solenoid: bool = False) -> np.ndarray:
    """Inputs of a rig without faults: supply on, spool free, bypass valves following their pilots."""
    u = np.zeros(N_INPUTS)
    u[U_VALVE] = valve
    u[U_SOLENOID] = 1.0 if solenoid else 0.0
    u[U_SUPPLY_ON] = 1.0
    u[U_SPOOL_JAM] = math.nan
    u[U_BYPASS_FORCE] = -1.0
    return u


def initial_state(p: np.ndarray) -> np.ndarray:
    """The rig at rest, depressurised: lines at return pressure, bypass open, supply up, actuators centred."""
    x = np.zeros(N_STATES)
    pr = p[P_PR]
    x[S_P1] = x[S_P2] = x[S_SP1] = x[S_SP2] = pr
    x[S_PSV] = pr
    x[S_BYPASS] = 1.0
    x[S_PS] = p[P_PS]
    return x
