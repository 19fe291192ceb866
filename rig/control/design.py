"""Loop design from the linearised model: margins of the three nested loops, and default gains.

The plant is linearised numerically about an operating point of the digital twin itself (the same
``derivatives`` the simulator integrates, so Figure 3's blocks — servovalve dynamics, flow and
pressure gains, line capacitance, bypass leakage, piston mass, transducer filters — all appear with
the twin's values). The controller blocks enter as their exact discrete (Tustin) responses, and
the 1 kHz sampling as a zero-order hold plus the I/O delay from sampling to output.

Loops of Figure 6, each broken at its feedback signal with the loops inside it closed (section 5):
  derivative  L_D = X P D             D = H_D s / (tau_d s + 1)
  proportional L_P = X P H_p(s) / (1 + X P D)
  external    L_E = (G_p / s) X P / (1 + X P (D + H_p(s)))
Section 5's procedure: each loop's gain is set for a 60 degree phase margin; if its gain margin is
then below 8 dB the gain is lowered until it has 8 dB (accepting a larger phase margin).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import RigConfig
from rig.control.law import AdaptiveForceLaw, LawParams

TARGET_PM_DEG = 60.0
MIN_GM_DB = 8.0


@dataclass(frozen=True)
class Margins:
    """Margins of one loop: gain margin (dB) at the phase crossover, phase margin (deg) at the gain
    crossover; a loop that never crosses 0 dB has an infinite phase margin (crossover None)."""

    gain_margin_dB: float
    phase_crossover_Hz: float | None
    phase_margin_deg: float
    gain_crossover_Hz: float | None


@dataclass(frozen=True)
class LoopReport:
    derivative: Margins
    proportional: Margins
    external: Margins
    bandwidth_Hz: float | None  # -3 dB of the closed external loop F / F_c
    phase_10Hz_deg: float
    operating_force_N: float


def operating_point(cfg: RigConfig, force_N: float = 0.0, settle_s: float = 3.0) -> np.ndarray:
    """The plant's state after holding ``force_N`` armed for ``settle_s`` (rig mode, no disturbance).

    The plant (rig.plant) integrated as the twin integrates it, with the law closed on the transducer
    states and the driving actuator's position loop holding zero; no noise and no converters, which
    an operating point does not need."""
    from rig.control.position import PositionController, PositionParams
    from rig.plant.params import plant_params
    from rig.plant.physics import (
        S_SP1,
        S_SP2,
        S_SPOS,
        S_SVEL,
        U_DRIVE_VALVE,
        U_VALVE,
        advance_period,
        healthy_inputs,
        initial_state,
    )

    p = plant_params(cfg)
    x = initial_state(p)
    u = healthy_inputs(0.0, solenoid=True)
    u_old = u.copy()
    work = np.empty((5, x.shape[0]))
    period = 1.0 / cfg.control.rate_Hz
    delay = min(cfg.simulation.command_delay_s, 0.999 * period)
    law = AdaptiveForceLaw.from_config(cfg)
    position = PositionController(PositionParams.from_config(cfg))
    n = int(settle_s * cfg.control.rate_Hz)
    for k in range(n):
        fc = force_N * min(1.0, k / (0.5 * n))
        out = law.step_array(fc, x[S_SP1], x[S_SP2], x[S_SVEL], False)
        u_old[:] = u
        u[U_VALVE] = max(-1.0, min(1.0, float(out[0])))
        u[U_DRIVE_VALVE] = position.step(0.0, x[S_SPOS])
        advance_period(x, u_old, u, p, period, delay, cfg.simulation.substeps, cfg.simulation.stability_margin, work)
    return x.copy()


def linearise(
    cfg: RigConfig, x0: np.ndarray, valve0: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A, b, c_force, c_velocity): dx/dt = A dx + b d(valve), measured force = c_force dx and
    measured velocity = c_velocity dx, by central differences; the driving actuator's position
    loop (proportional, setpoint held) is closed inside A, as it is on the rig."""
    from rig.plant.params import P_A, plant_params
    from rig.plant.physics import (
        S_SP1,
        S_SP2,
        S_SPOS,
        S_SVEL,
        U_DRIVE_VALVE,
        U_VALVE,
        derivatives,
        healthy_inputs,
    )

    p = plant_params(cfg)
    u0 = healthy_inputs(valve0, solenoid=True)
    n = x0.shape[0]

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        dx = np.zeros(n)
        derivatives(x, u, p, dx)
        return dx

    a = np.zeros((n, n))
    for i in range(n):
        h = 1e-6 * max(abs(x0[i]), 1.0)
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        a[:, i] = (f(xp, u0) - f(xm, u0)) / (2 * h)
    up, um = u0.copy(), u0.copy()
    up[U_VALVE] += 1e-6
    um[U_VALVE] -= 1e-6
    b = (f(x0, up) - f(x0, um)) / 2e-6
    up, um = u0.copy(), u0.copy()
    up[U_DRIVE_VALVE] += 1e-6
    um[U_DRIVE_VALVE] -= 1e-6
    b_drive = (f(x0, up) - f(x0, um)) / 2e-6
    a[:, S_SPOS] -= b_drive * cfg.driving_actuator.position_gain_1_m
    c = np.zeros(n)
    c[S_SP1] = p[P_A]
    c[S_SP2] = -p[P_A]
    cv = np.zeros(n)
    cv[S_SVEL] = 1.0
    return a, b, c, cv


def plant_response(
    a: np.ndarray, b: np.ndarray, cs: list[np.ndarray], w: np.ndarray, period_s: float, delay_s: float
) -> list[np.ndarray]:
    """Responses of each output c in cs per valve command at angular frequencies w, with the hold
    and the I/O delay."""
    n = a.shape[0]
    eye = np.eye(n)
    sol = np.array([np.linalg.solve(1j * wi * eye - a, b) for wi in w])
    zoh = (1 - np.exp(-1j * w * period_s)) / (1j * w * period_s) * np.exp(-1j * w * delay_s)
    return [(sol @ c) * zoh for c in cs]


def _tustin(b1: float, b0: float, a1: float, a0: float, w: np.ndarray, period_s: float) -> np.ndarray:
    z = np.exp(1j * w * period_s)
    s = 2.0 / period_s * (z - 1) / (z + 1)
    return (b1 * s + b0) / (a1 * s + a0)


def controller_blocks(lp: LawParams, w: np.ndarray) -> dict[str, np.ndarray]:
    t = lp.period_s
    z = np.exp(1j * w * t)
    return {
        "D": _tustin(lp.derivative_gain_s_N, 0.0, lp.derivative_filter_s, 1.0, w, t),
        "Hp": _tustin(lp.proportional_gain_1_N * lp.lag_zero_s, lp.proportional_gain_1_N, lp.lag_pole_s, 1.0, w, t),
        "I": lp.integrator_gain_1_N_s * t * z / (z - 1),  # forward-Euler accumulator, as law_step
    }


def margins(w: np.ndarray, loop: np.ndarray) -> Margins:
    """Margins read off a loop's frequency response sampled densely on w (rad/s, increasing)."""
    mag = np.abs(loop)
    if not np.all(mag > 0.0):
        return Margins(math.inf, None, math.inf, None)
    phase = np.unwrap(np.angle(loop))
    # Gain crossover: first downward crossing of 0 dB.
    gc_hz, pm = None, math.inf
    idx = np.nonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))[0]
    if idx.size:
        i = idx[0]
        fr = (math.log(mag[i])) / (math.log(mag[i]) - math.log(mag[i + 1]))
        wc = w[i] * (w[i + 1] / w[i]) ** fr
        ph = phase[i] + fr * (phase[i + 1] - phase[i])
        gc_hz = wc / (2 * math.pi)
        pm = math.degrees(ph) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0
    # Phase crossover: first crossing of -180 deg (modulo 360) above the gain crossover region.
    pc_hz, gm = None, math.inf
    ph_deg = np.degrees(phase)
    k = np.floor((ph_deg + 180.0) / 360.0)
    jdx = np.nonzero(k[1:] < k[:-1])[0]
    if jdx.size:
        j = jdx[0]
        target = 360.0 * k[j] - 180.0
        fr = (ph_deg[j] - target) / (ph_deg[j] - ph_deg[j + 1])
        wp = w[j] * (w[j + 1] / w[j]) ** fr
        m = mag[j] * (mag[j + 1] / mag[j]) ** fr
        pc_hz = wp / (2 * math.pi)
        gm = -20.0 * math.log10(m)
    return Margins(gm, pc_hz, pm, gc_hz)


def frequency_grid(period_s: float, n: int = 1500) -> np.ndarray:
    nyquist = math.pi / period_s
    return np.logspace(math.log10(2 * math.pi * 0.05), math.log10(0.98 * nyquist), n)


def loop_responses(
    cfg: RigConfig,
    lp: LawParams,
    force_N: float = 0.0,
    x0: np.ndarray | None = None,
    w: np.ndarray | None = None,
    compensation: bool = False,
) -> tuple[np.ndarray, dict[str, np.ndarray], float]:
    """Frequency responses of the three loops. With ``compensation`` the speed compensation path
    (velocity transducer -> G_v(s) Y -> valve) is part of the plant: on the rig the force itself moves
    the driving actuator a little, so the compensation also closes a loop."""
    if x0 is None:
        x0 = operating_point(cfg, force_N)
    w = frequency_grid(lp.period_s) if w is None else w
    a, b, c, cv = linearise(cfg, x0)
    p, pv = plant_response(a, b, [c, cv], w, lp.period_s, cfg.simulation.command_delay_s)
    blk = controller_blocks(lp, w)
    from rig.control.blocks import load_adaptive_gain, speed_compensation_gain

    if compensation:
        y_gain = float(
            speed_compensation_gain(force_N, lp.area_m2, lp.supply_Pa, lp.y_delta_Pa, lp.y_coefficient, lp.y_exponent)
        )
        vel = _tustin(0.0, 1.0, lp.velocity_filter_s, 1.0, w, lp.period_s)
        acc = _tustin(1.0, 0.0, lp.acceleration_filter_s, 1.0, w, lp.period_s)
        g_v = y_gain * lp.comp_gain_s_m * vel * (1.0 + lp.comp_lead_s * acc)
        p = p / (1.0 - g_v * pv)
    x_gain = float(load_adaptive_gain(force_N, lp.area_m2, lp.supply_Pa, lp.x_delta_Pa, lp.x_load_coefficient))
    xp = x_gain * p
    loops = {
        "derivative": xp * blk["D"],
        "proportional": xp * blk["Hp"] / (1 + xp * blk["D"]),
        "external": blk["I"] * xp / (1 + xp * (blk["D"] + blk["Hp"])),
    }
    return w, loops, x_gain


def analyse(
    cfg: RigConfig,
    lp: LawParams | None = None,
    force_N: float = 0.0,
    x0: np.ndarray | None = None,
    compensation: bool = True,
) -> LoopReport:
    """Margins of the three loops and the closed-loop bandwidth for a parameter set."""
    lp = LawParams.from_config(cfg) if lp is None else lp
    w, loops, _ = loop_responses(cfg, lp, force_N, x0, compensation=compensation)
    ext = loops["external"]
    closed = ext / (1 + ext)
    mag_db = 20 * np.log10(np.abs(closed))
    ref = mag_db[0]
    below = np.nonzero(mag_db < ref - 3.0)[0]
    bw = None
    if below.size:
        i = below[0]
        fr = (ref - 3.0 - mag_db[i - 1]) / (mag_db[i] - mag_db[i - 1])
        bw = float(w[i - 1] * (w[i] / w[i - 1]) ** fr / (2 * math.pi))
    ph10 = float(np.degrees(np.interp(2 * math.pi * 10.0, w, np.unwrap(np.angle(closed)))))
    return LoopReport(
        margins(w, loops["derivative"]), margins(w, loops["proportional"]), margins(w, ext), bw, ph10, force_N
    )


@dataclass(frozen=True)
class DesignStep:
    loop: str
    parameter: str
    value: float
    margins: Margins
    limited_by: str  # "phase margin" or "gain margin"


# Operating points the gains must hold at (section 5 asks for the margins; X is meant to keep the
# loop gain alike across loads, but the bypass orifice's damping is not): zero force, Figure 9's
# +/-5 kN, Figures 13-14's 33 kN, Figure 8's 55 kN.
DESIGN_FORCES_N = (0.0, 5000.0, 33000.0, 55000.0)


def worst(ms: list[Margins]) -> Margins:
    """The smallest gain margin and the smallest phase margin of several operating points."""
    g = min(ms, key=lambda m: m.gain_margin_dB)
    p = min(ms, key=lambda m: m.phase_margin_deg)
    return Margins(g.gain_margin_dB, g.phase_crossover_Hz, p.phase_margin_deg, p.gain_crossover_Hz)


def _loop_of(
    cfg: RigConfig,
    lp: LawParams,
    name: str,
    points: list[tuple[float, np.ndarray]],
    w: np.ndarray,
    compensation: bool = True,
) -> Margins:
    ms = []
    for force, x0 in points:
        _, loops, _ = loop_responses(cfg, lp, force, x0, w, compensation=compensation)
        ms.append(margins(w, loops[name]))
    return worst(ms)


def _solve_gain(
    cfg: RigConfig,
    lp: LawParams,
    loop: str,
    param: str,
    points: list[tuple[float, np.ndarray]],
    w: np.ndarray,
    lo: float,
    hi: float,
) -> tuple[LawParams, DesignStep]:
    """Largest gain in [lo, hi] with phase margin >= 60 deg and gain margin >= 8 dB at every operating
    point (bisection, log scale)."""
    import dataclasses

    def ok(g: float) -> bool:
        m = _loop_of(cfg, dataclasses.replace(lp, **{param: g}), loop, points, w)
        return m.phase_margin_deg >= TARGET_PM_DEG and m.gain_margin_dB >= MIN_GM_DB

    if not ok(lo):
        lo_m = _loop_of(cfg, dataclasses.replace(lp, **{param: lo}), loop, points, w)
        return dataclasses.replace(lp, **{param: lo}), DesignStep(loop, param, lo, lo_m, "lower bound")
    a, b = math.log(lo), math.log(hi)
    for _ in range(30):
        mid = 0.5 * (a + b)
        if ok(math.exp(mid)):
            a = mid
        else:
            b = mid
    g = math.exp(a)
    m = _loop_of(cfg, dataclasses.replace(lp, **{param: g}), loop, points, w)
    limited = "phase margin" if abs(m.phase_margin_deg - TARGET_PM_DEG) < 1.0 else "gain margin"
    return dataclasses.replace(lp, **{param: g}), DesignStep(loop, param, g, m, limited)


def design_gains(
    cfg: RigConfig, include_derivative: bool = True, forces_N: tuple[float, ...] = DESIGN_FORCES_N
) -> tuple[LawParams, list[DesignStep]]:
    """Section 5's procedure: derivative loop first, then proportional, then external; with the speed
    compensation on, as the rig runs; the margins must hold at every force in ``forces_N``."""
    import dataclasses

    points = [(f, operating_point(cfg, f)) for f in forces_N]
    w = frequency_grid(1.0 / cfg.control.rate_Hz, 600)
    lp = LawParams.from_config(cfg)
    lp = dataclasses.replace(lp, derivative_gain_s_N=0.0, proportional_gain_1_N=0.0, integrator_gain_1_N_s=1e-12)
    steps = []
    if include_derivative:
        lp, st = _solve_gain(cfg, lp, "derivative", "derivative_gain_s_N", points, w, 1e-12, 1e-5)
        steps.append(st)
    lp, st = _solve_gain(cfg, lp, "proportional", "proportional_gain_1_N", points, w, 1e-9, 1e-3)
    steps.append(st)
    lp, st = _solve_gain(cfg, lp, "external", "integrator_gain_1_N_s", points, w, 1e-8, 1.0)
    steps.append(st)
    return lp, steps


def analyse_range(
    cfg: RigConfig,
    lp: LawParams | None = None,
    forces_N: tuple[float, ...] = DESIGN_FORCES_N,
    compensation: bool = True,
) -> list[LoopReport]:
    """analyse() at each operating force."""
    return [analyse(cfg, lp, force_N=f, compensation=compensation) for f in forces_N]


@dataclass(frozen=True)
class CompensationGains:
    """Equations (4) and (5) evaluated from the twin's parameters."""

    flow_gain_m3_s: float  # G_Q: load flow per unit command at zero load
    flow_pressure_coeff: float  # G_Q / G_P: load-flow drop per Pa of load pressure at null (m^3/(s Pa))
    leakage_coeff: float  # k_L: bypass orifice slope at zero differential (m^3/(s Pa))
    gain_s_m: float  # H_s = A / G_Q
    lead_time_constant_s: float  # tau_z5 = m (k_L + G_Q/G_P) / A^2


def compensation_from_equations(cfg: RigConfig) -> CompensationGains:
    from rig.plant.hydraulics import orifice_conductance_max
    from rig.plant.params import P_G_LEAK, P_K_ORIFICE, P_T, no_load_flow_gain, plant_params

    p = plant_params(cfg)
    a = cfg.actuator.area_m2
    g_q = no_load_flow_gain(cfg)
    k_c = float(p[P_G_LEAK])  # at null only the clearance leakage passes: dQ_L/d(p_L) = g_leak
    k_l = float(orifice_conductance_max(p[P_K_ORIFICE], p[P_T]))
    return CompensationGains(g_q, k_c, k_l, a / g_q, cfg.actuator.piston_mass_kg * (k_l + k_c) / a**2)
