"""Loop design from the linearised model: margins of the three nested loops, and default gains.

The plant comes linearised from rig.control.linearisation (the twin's own derivatives, each force
on both metering sides of the valve); the controller blocks enter as their exact discrete (Tustin)
responses, the law's X and Y as its incremental gains at each point (law_gains).

Loops of Figure 6, each broken at its feedback signal with the loops inside it closed (section 5):
  derivative  L_D = X P D             D = H_D s / (tau_d s + 1)
  proportional L_P = X P H_p(s) / (1 + X P D)
  external    L_E = (G_p / s) X P / (1 + X P (D + H_p(s)))
Section 5's procedure: each loop's gain is set for a 60 degree phase margin; if its gain margin is
then below 8 dB the gain is lowered until it has 8 dB (accepting a larger phase margin). Here that
holds at zero force, and every other operating force from -70 to +70 kN must keep at least 8 dB
and 50 degrees, on both metering sides of the valve (PlantPoint), with the speed compensation off
and on (range_report): at a loaded point the valve's flow gain is sqrt(p_s - p_L) metering into the
loaded line and sqrt(p_s + p_L) letting it out, so a linearisation about the holding opening alone
sees only the first.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.config import RigConfig
from rig.control.law import LawParams
from rig.control.linearisation import PlantPoint, frequency_grid, operating_point, plant_point, plant_points

TARGET_PM_DEG = 60.0  # section 5, at zero force
MIN_GM_DB = 8.0  # section 5, everywhere
MIN_PM_DEG = 50.0  # over the range away from zero force
LOOPS = ("derivative", "proportional", "external")

# The operating forces the margins must hold at: the whole range both ways (the 78 kN maximum is
# beyond the 76 kN trip), with Figure 9's 5 kN, 20 kN, Figures 13-14's 33 kN, 45 kN, Figure 8's 55 kN.
RANGE_FORCES_N = (0.0, 5e3, -5e3, 20e3, -20e3, 33e3, -33e3, 45e3, -45e3, 55e3, -55e3, 70e3, -70e3)
# The paper table's margins: external loop, worst over 0-55 kN (section 6's cases).
PAPER_FORCES_N = (0.0, 5e3, 20e3, 33e3, 45e3, 55e3)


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
    side: str = "metering"  # PlantPoint.metering: which edges the valve meters through
    law_state: str = "open"  # LawGains.state: holding the operating opening, or opened onto the side
    direction: float = 1.0  # the law's metering direction sigma there
    compensation: bool = True
    X: float = 1.0  # the law's incremental gain of the control demand (X where sigma is saturated)
    Y: float = 1.0  # and of the compensation demand (Y there)

    @property
    def where(self) -> str:
        return (
            f"{self.operating_force_N / 1000:g} kN {self.side} ({self.law_state}, sigma {self.direction:+.2f}), "
            f"compensation {'on' if self.compensation else 'off'}"
        )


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


@dataclass(frozen=True)
class LawGains:
    """The law's incremental gains from its two flow demands to the valve command at one point:
    control = dV_A / d(V_I - V_P - V_D) (X where sigma is saturated), compensation = dV_A / d(H_s G_v v)
    (Y there), sigma the metering direction."""

    state: str  # "holding": the demand that holds the operating point's opening; "open": far onto the side
    sigma: float
    control: float
    compensation: float


def _command(lp: LawParams, force_N: float, control: float, compensation: float) -> float:
    from rig.control.blocks import metered_command

    return float(
        metered_command(
            control,
            compensation,
            force_N,
            lp.area_m2,
            lp.supply_Pa,
            lp.x_delta_Pa,
            lp.x_load_coefficient,
            lp.y_delta_Pa,
            lp.y_load_coefficient,
            lp.metering_blend,
        )[0]
    )


def _gains_at(lp: LawParams, force_N: float, demand: float, state: str) -> LawGains:
    from rig.control.blocks import metering_direction

    h = 1e-3 * lp.metering_blend
    gc = (_command(lp, force_N, demand + h, 0.0) - _command(lp, force_N, demand - h, 0.0)) / (2 * h)
    gs = (_command(lp, force_N, demand, h) - _command(lp, force_N, demand, -h)) / (2 * h)
    return LawGains(state, float(metering_direction(demand, lp.metering_blend)), gc, gs)


def law_gains(lp: LawParams, pt: PlantPoint) -> tuple[LawGains, ...]:
    """The law at a plant point: holding the point's own opening (the valve near null under load,
    where X and Y are blended), and opened far onto that side (a disturbance or a ramp), where they
    are the side's own; one entry where the two agree (at zero force X and Y have no side)."""
    target = pt.side * pt.opening
    lo, hi = -1.0, 1.0  # the command is monotonic in the demand: bisect for the holding demand
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if _command(lp, pt.force_N, mid, 0.0) < target:
            lo = mid
        else:
            hi = mid
    holding = _gains_at(lp, pt.force_N, 0.5 * (lo + hi), "holding")
    opened = _gains_at(lp, pt.force_N, pt.side * 50.0 * lp.metering_blend, "open")
    same = abs(holding.control - opened.control) < 1e-6 and abs(holding.compensation - opened.compensation) < 1e-6
    return (opened,) if same else (holding, opened)


def loops_at(lp: LawParams, pt: PlantPoint, gains: LawGains, compensation: bool) -> dict[str, np.ndarray]:
    """The three loops of one plant point with the law's incremental gains ``gains``.

    With ``compensation`` the speed compensation path (velocity transducer -> G_v(s) Y -> valve) is
    part of the plant: on the rig the force itself moves the driving actuator a little, so the
    compensation also closes a loop."""
    w = pt.w
    blk = controller_blocks(lp, w)
    p = pt.force_response
    if compensation:
        vel = _tustin(0.0, 1.0, lp.velocity_filter_s, 1.0, w, lp.period_s)
        acc = _tustin(1.0, 0.0, lp.acceleration_filter_s, 1.0, w, lp.period_s)
        g_v = gains.compensation * lp.comp_gain_s_m * vel * (1.0 + lp.comp_lead_s * acc)
        p = p / (1.0 - g_v * pt.velocity_response)
    xp = gains.control * p
    return {
        "derivative": xp * blk["D"],
        "proportional": xp * blk["Hp"] / (1 + xp * blk["D"]),
        "external": blk["I"] * xp / (1 + xp * (blk["D"] + blk["Hp"])),
    }


def _closed_loop(w: np.ndarray, ext: np.ndarray) -> tuple[float | None, float]:
    """-3 dB bandwidth (Hz) and phase at 10 Hz (deg) of the closed external loop F / F_c."""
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
    return bw, ph10


UNSTABLE = Margins(-math.inf, None, -math.inf, None)


def unstable(m: Margins) -> bool:
    """A loop with a negative gain or phase margin is unstable once closed (the loops here are
    open-loop stable with one crossover each)."""
    return m.gain_margin_dB < 0.0 or m.phase_margin_deg < 0.0


def report_at(lp: LawParams, pt: PlantPoint, gains: LawGains, compensation: bool) -> LoopReport:
    """The three loops' margins at one point; a loop around an unstable inner loop has no margins
    (UNSTABLE: -inf), since its own frequency response no longer tells whether it is stable."""
    loops = loops_at(lp, pt, gains, compensation)
    bw, ph10 = _closed_loop(pt.w, loops["external"])
    md = margins(pt.w, loops["derivative"])
    mp = UNSTABLE if unstable(md) else margins(pt.w, loops["proportional"])
    me = UNSTABLE if unstable(mp) else margins(pt.w, loops["external"])
    return LoopReport(
        md,
        mp,
        me,
        bw,
        ph10,
        pt.force_N,
        pt.metering,
        gains.state,
        gains.sigma,
        compensation,
        gains.control,
        gains.compensation,
    )


def analyse(
    cfg: RigConfig,
    lp: LawParams | None = None,
    force_N: float = 0.0,
    x0: np.ndarray | None = None,
    compensation: bool = True,
    side: int | None = None,
) -> LoopReport:
    """Margins of the three loops and the closed-loop bandwidth at one operating force and valve side
    (default: the side the valve holds the load on), the law holding that point."""
    from rig.plant.physics import S_SPOOL

    lp = LawParams.from_config(cfg) if lp is None else lp
    x0 = operating_point(cfg, force_N) if x0 is None else x0
    if side is None:
        side = -1 if x0[S_SPOOL] < 0.0 else 1
    pt = plant_point(cfg, force_N, side, x0, frequency_grid(lp.period_s))
    return report_at(lp, pt, law_gains(lp, pt)[0], compensation)


@dataclass(frozen=True)
class Located:
    """A worst margin and where it occurs."""

    value: float
    report: LoopReport
    loop: str

    @property
    def where(self) -> str:
        return f"{self.loop} loop, {self.report.where}"


@dataclass(frozen=True)
class WorstCase:
    gain_margin: Located
    phase_margin: Located


@dataclass(frozen=True)
class RangeReport:
    """Every loop's margins at every operating force, both valve sides, compensation off and on."""

    reports: tuple[LoopReport, ...]

    def worst(self, loops: tuple[str, ...] = LOOPS) -> WorstCase:
        """The smallest gain margin and the smallest phase margin of ``loops`` over every point."""
        cands = [(getattr(r, name), r, name) for r in self.reports for name in loops]
        g = min(cands, key=lambda c: c[0].gain_margin_dB)
        p = min(cands, key=lambda c: c[0].phase_margin_deg)
        return WorstCase(Located(g[0].gain_margin_dB, g[1], g[2]), Located(p[0].phase_margin_deg, p[1], p[2]))

    def worst_overall(self) -> WorstCase:
        return self.worst(LOOPS)

    def select(self, forces_N: tuple[float, ...] | None = None, compensation: bool | None = None) -> RangeReport:
        return RangeReport(
            tuple(
                r
                for r in self.reports
                if (forces_N is None or r.operating_force_N in forces_N)
                and (compensation is None or r.compensation == compensation)
            )
        )


def range_report(
    cfg: RigConfig,
    lp: LawParams | None = None,
    forces_N: tuple[float, ...] = RANGE_FORCES_N,
    compensation: tuple[bool, ...] = (False, True),
    n_frequencies: int = 1500,
) -> RangeReport:
    """report_at() at every force, both valve sides, each metering direction the law takes there,
    with and without speed compensation."""
    lp = LawParams.from_config(cfg) if lp is None else lp
    w = frequency_grid(lp.period_s, n_frequencies)
    reps = [
        report_at(lp, pt, gains, comp)
        for pt in plant_points(cfg, forces_N, w)
        for gains in law_gains(lp, pt)
        for comp in compensation
    ]
    return RangeReport(tuple(reps))


def paper_margins(cfg: RigConfig, lp: LawParams | None = None) -> WorstCase:
    """The paper table's gain_margin_dB / phase_margin_deg: the external loop, worst over 0-55 kN,
    both valve sides, speed compensation on (as the rig runs)."""
    return range_report(cfg, lp, PAPER_FORCES_N, (True,)).worst(("external",))


# --- section 5's gain design --------------------------------------------------------------------------


@dataclass(frozen=True)
class DesignStep:
    loop: str
    parameter: str
    value: float
    margins: Margins  # the worst over the range at the chosen value
    limited_by: str  # which requirement set the gain


Case = tuple[PlantPoint, LawGains, bool]


def _requirements(lp: LawParams, loop: str, cases: list[Case]) -> list[tuple[str, bool]]:
    """(requirement, met) for one loop: section 5 at zero force (60 deg, at least 8 dB), and at least
    8 dB and 50 deg at every other point of the range."""
    at_zero: list[Margins] = []
    elsewhere: list[Margins] = []
    for pt, gains, comp in cases:
        loops = loops_at(lp, pt, gains, comp)
        m = margins(pt.w, loops[loop])
        (at_zero if pt.force_N == 0.0 else elsewhere).append(m)
    out: list[tuple[str, bool]] = []
    if at_zero:
        out.append(("phase margin at 0 N", min(m.phase_margin_deg for m in at_zero) >= TARGET_PM_DEG))
        out.append(("gain margin at 0 N", min(m.gain_margin_dB for m in at_zero) >= MIN_GM_DB))
    if elsewhere:
        out.append(("phase margin over the range", min(m.phase_margin_deg for m in elsewhere) >= MIN_PM_DEG))
        out.append(("gain margin over the range", min(m.gain_margin_dB for m in elsewhere) >= MIN_GM_DB))
    return out


def _worst_of(lp: LawParams, loop: str, cases: list[Case]) -> Margins:
    ms = []
    for pt, gains, comp in cases:
        loops = loops_at(lp, pt, gains, comp)
        ms.append(margins(pt.w, loops[loop]))
    return worst(ms)


def round_down(x: float, figures: int = 3) -> float:
    """x rounded towards zero to ``figures`` significant figures: a designed gain written to a
    configuration must not be larger than the one that met the margins."""
    if x == 0.0:
        return 0.0
    scale = 10.0 ** (figures - 1 - math.floor(math.log10(abs(x))))
    return math.floor(abs(x) * scale) / scale * math.copysign(1.0, x)


def _solve_gain(
    lp: LawParams, loop: str, param: str, cases: list[Case], lo: float, hi: float
) -> tuple[LawParams, DesignStep]:
    """Largest gain in [lo, hi] meeting every requirement (bisection, log scale), rounded down to the
    three figures a configuration holds, so the next loop is designed around the gain as written."""
    import dataclasses

    def with_gain(g: float) -> LawParams:
        return dataclasses.replace(lp, **{param: g})

    def ok(g: float) -> bool:
        return all(met for _, met in _requirements(with_gain(g), loop, cases))

    if not ok(lo):
        return with_gain(lo), DesignStep(loop, param, lo, _worst_of(with_gain(lo), loop, cases), "lower bound")
    a, b = math.log(lo), math.log(hi)
    for _ in range(30):
        mid = 0.5 * (a + b)
        if ok(math.exp(mid)):
            a = mid
        else:
            b = mid
    g = round_down(math.exp(a))
    failed = [name for name, met in _requirements(with_gain(math.exp(b)), loop, cases) if not met]
    return with_gain(g), DesignStep(loop, param, g, _worst_of(with_gain(g), loop, cases), ", ".join(failed))


def design_gains(
    cfg: RigConfig, include_derivative: bool = True, forces_N: tuple[float, ...] = RANGE_FORCES_N
) -> tuple[LawParams, list[DesignStep]]:
    """Section 5's procedure, derivative loop first, then proportional, then external, each gain the
    largest that meets every requirement (_requirements) at every force in ``forces_N``, on both valve
    sides, with the speed compensation off and on."""
    import dataclasses

    lp = LawParams.from_config(cfg)
    w = frequency_grid(lp.period_s)  # the grid range_report reads the margins on
    pts = plant_points(cfg, forces_N, w)
    cases = [(pt, gains, comp) for pt in pts for gains in law_gains(lp, pt) for comp in (False, True)]
    lp = dataclasses.replace(lp, derivative_gain_s_N=0.0, proportional_gain_1_N=0.0, integrator_gain_1_N_s=1e-12)
    steps = []
    if include_derivative:
        lp, st = _solve_gain(lp, "derivative", "derivative_gain_s_N", cases, 1e-12, 1e-5)
        steps.append(st)
    lp, st = _solve_gain(lp, "proportional", "proportional_gain_1_N", cases, 1e-9, 1e-3)
    steps.append(st)
    lp, st = _solve_gain(lp, "external", "integrator_gain_1_N_s", cases, 1e-8, 1.0)
    steps.append(st)
    return lp, steps


def worst(ms: list[Margins]) -> Margins:
    """The smallest gain margin and the smallest phase margin of several operating points."""
    g = min(ms, key=lambda m: m.gain_margin_dB)
    p = min(ms, key=lambda m: m.phase_margin_deg)
    return Margins(g.gain_margin_dB, g.phase_crossover_Hz, p.phase_margin_deg, p.gain_crossover_Hz)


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
