"""The paper's results (section 6) and the same cases run on the digital twin.

``PAPER`` holds the figures the paper states, with where they come from; ``paper_table(cfg)``
runs every case on the twin and returns the measured figures under the same keys. Amplitudes are
read as the paper reads them off its time histories: half the peak-to-peak of the wave (here of
the cycle-averaged wave, so noise does not count), over whole cycles after settling.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rig.analysis import bandwidth_3dB, mean_abs_flow, phase_at, ramp_metrics, stepped_sine_response
from rig.analysis.cycles import oscillation_amplitude
from rig.config import RigConfig
from rig.experiments import RampCase, SineCase, SteppedSineCase, Trace, run_case


@dataclass(frozen=True)
class PaperFigure:
    value: float | None
    source: str


PAPER: dict[str, PaperFigure] = {
    "reduction_factor_0N_0.5Hz": PaperFigure(8.3, "section 6, Figure 11"),
    "reduction_factor_0N_2Hz": PaperFigure(7.0, "section 6, Figure 12"),
    "residual_N_0N_0.5Hz_comp": PaperFigure(1700.0, "section 6, Figure 11"),
    "residual_N_0N_0.5Hz_nocomp": PaperFigure(8.3 * 1700.0, "derived: 8.3 x 1,700 N (Figure 11)"),
    "residual_N_0N_2Hz_comp": PaperFigure(3500.0, "section 6, Figure 12"),
    "residual_N_0N_2Hz_nocomp": PaperFigure(7.0 * 3500.0, "derived: 7.0 x 3,500 N (Figure 12)"),
    "dp_MPa_33kN_0.5Hz_comp": PaperFigure(0.75, "section 6, Figure 13"),
    "residual_N_33kN_0.5Hz_comp": PaperFigure(2100.0, "section 6, Figure 13"),
    "dp_MPa_33kN_1Hz_comp": PaperFigure(1.2, "section 6, Figure 14"),
    "residual_N_33kN_1Hz_comp": PaperFigure(3400.0, "section 6, Figure 14"),
    "ramp_55kN_max_error_N": PaperFigure(None, "Figure 8 (plot only)"),
    "ramp_55kN_overshoot_pct": PaperFigure(None, "Figure 8 (plot only)"),
    "bandwidth_5kN_Hz": PaperFigure(None, "Figure 9 (plot only)"),
    "phase_10Hz_deg": PaperFigure(None, "Figure 9 (plot only)"),
    "flow_lpm_20mm_0.5Hz": PaperFigure(6.7, "section 4"),
    "gain_margin_dB": PaperFigure(8.0, "section 5: at least 8 dB (external loop, worst 0-55 kN, both valve sides)"),
    "phase_margin_deg": PaperFigure(
        60.0, "section 5: about 60 degrees (external loop, worst 0-55 kN, both valve sides)"
    ),
    "realtime_factor": PaperFigure(None, "not in the paper"),
}

DISTURBANCE_M = 0.0125  # +/- 12.5 mm, section 6


def _amplitude(trace: Trace, x: np.ndarray, case: SineCase) -> float:
    return oscillation_amplitude(trace.t_s, x, case.frequency_Hz, settle_s=case.analysis_start_s)


def sine_figures(
    cfg: RigConfig,
    force_N: float,
    frequency_Hz: float,
    compensation: bool,
    seed: int | None = None,
    substep_factor: int = 1,
) -> tuple[dict[str, float], Trace]:
    case = SineCase(force_N, DISTURBANCE_M, frequency_Hz, compensation)
    tr = run_case(cfg, case, seed=seed, substep_factor=substep_factor)
    return {"dp_Pa": _amplitude(tr, tr.dp_Pa, case), "residual_N": _amplitude(tr, tr.force_N, case)}, tr


def _key_f(f: float) -> str:
    return f"{f:g}Hz"


def paper_table(
    cfg: RigConfig, seed: int | None = None, substep_factor: int = 1, progress: Callable[[str], None] | None = None
) -> tuple[dict[str, float], dict[str, float]]:
    """Run every case; return (figures under the issue's keys, extra figures used for checks)."""
    say = progress or (lambda _msg: None)
    out: dict[str, float] = {}
    extra: dict[str, float] = {}
    sim_s = 0.0
    wall_s = 0.0

    def account(tr: Trace) -> None:
        nonlocal sim_s, wall_s
        sim_s += float(tr.t_s[-1])
        wall_s += tr.wall_s

    sine = {}
    for force, freq in ((0.0, 0.5), (0.0, 1.0), (0.0, 2.0), (33000.0, 0.5), (33000.0, 1.0)):
        for comp in (False, True):
            say(f"sine {force:g} N, +/-12.5 mm, {freq:g} Hz, compensation {'on' if comp else 'off'}")
            fig, tr = sine_figures(cfg, force, freq, comp, seed, substep_factor)
            account(tr)
            sine[(force, freq, comp)] = fig
    for freq in (0.5, 2.0):
        off, on = sine[(0.0, freq, False)], sine[(0.0, freq, True)]
        out[f"reduction_factor_0N_{_key_f(freq)}"] = off["dp_Pa"] / on["dp_Pa"]
        out[f"residual_N_0N_{_key_f(freq)}_comp"] = on["residual_N"]
        out[f"residual_N_0N_{_key_f(freq)}_nocomp"] = off["residual_N"]
    for freq in (0.5, 1.0):
        on = sine[(33000.0, freq, True)]
        out[f"dp_MPa_33kN_{_key_f(freq)}_comp"] = on["dp_Pa"] / 1e6
        out[f"residual_N_33kN_{_key_f(freq)}_comp"] = on["residual_N"]
        extra[f"residual_N_0N_{_key_f(freq)}_comp"] = sine[(0.0, freq, True)]["residual_N"]
        extra[f"residual_ratio_33kN_over_0N_{_key_f(freq)}"] = on["residual_N"] / sine[(0.0, freq, True)]["residual_N"]
        extra[f"reduction_factor_33kN_{_key_f(freq)}"] = sine[(33000.0, freq, False)]["dp_Pa"] / on["dp_Pa"]
    extra["reduction_factor_0N_1Hz"] = sine[(0.0, 1.0, False)]["dp_Pa"] / sine[(0.0, 1.0, True)]["dp_Pa"]

    say("ramp 0 -> 55,000 N in 1.63 s")
    ramp = RampCase()
    tr = run_case(cfg, ramp, seed=seed, substep_factor=substep_factor)
    account(tr)
    rm = ramp_metrics(
        tr.t_s,
        tr.force_command_N,
        tr.force_N,
        ramp.arm_s,
        ramp.arm_s + ramp.ramp_s,
        ramp.final_N,
        settle_window_s=ramp.hold_s - 0.05,
    )
    out["ramp_55kN_max_error_N"] = rm.max_error
    out["ramp_55kN_overshoot_pct"] = rm.overshoot_pct
    extra["ramp_55kN_lag_s"] = rm.lag_s

    say("frequency response +/-5,000 N")
    fr_case = SteppedSineCase()
    tr = run_case(cfg, fr_case, seed=seed, substep_factor=substep_factor)
    account(tr)
    windows = [(t0, t1, f) for t0, t1, f in fr_case.windows()]
    fr = stepped_sine_response(tr.t_s, tr.force_command_N, tr.force_N, windows, settle_s=0.0, whole_cycles=True)
    bw = bandwidth_3dB(fr.frequency_Hz, fr.gain)
    out["bandwidth_5kN_Hz"] = math.nan if bw is None else bw
    out["phase_10Hz_deg"] = float(phase_at(fr.frequency_Hz, fr.phase_deg, 10.0))
    say("frequency response +/-5,000 N, speed compensation off")
    fr_off = SteppedSineCase(compensation=False)
    tr = run_case(cfg, fr_off, seed=seed, substep_factor=substep_factor)
    account(tr)
    fr = stepped_sine_response(tr.t_s, tr.force_command_N, tr.force_N, fr_off.windows())
    bw = bandwidth_3dB(fr.frequency_Hz, fr.gain)
    extra["bandwidth_5kN_Hz_nocomp"] = math.nan if bw is None else bw
    extra["phase_10Hz_deg_nocomp"] = float(phase_at(fr.frequency_Hz, fr.phase_deg, 10.0))
    extra["peak_gain_dB_5kN"] = float(20 * np.log10(np.max(fr.gain)))

    say("flow consumption +/-20 mm at 0.5 Hz")
    flow_case = SineCase(0.0, 0.020, 0.5, True)
    tr = run_case(cfg, flow_case, seed=seed, substep_factor=substep_factor)
    account(tr)
    out["flow_lpm_20mm_0.5Hz"] = mean_abs_flow(tr.t_s, tr.flow_m3_s, 0.5, settle_s=flow_case.analysis_start_s) * 60000

    say("loop margins from the linearised twin")
    from rig.control.design import PAPER_FORCES_N, range_report

    t0 = time.perf_counter()
    rep = range_report(cfg, forces_N=PAPER_FORCES_N, compensation=(True,))
    extra["design_s"] = time.perf_counter() - t0
    # The design's margins: the external loop, worst over 0 to 55 kN on both metering sides of the valve.
    ext = rep.worst(("external",))
    out["gain_margin_dB"] = ext.gain_margin.value
    out["phase_margin_deg"] = ext.phase_margin.value
    for force in PAPER_FORCES_N:
        at = rep.select((force,))
        w = at.worst(("external",))
        tag = f"{force / 1000:g}kN"
        extra[f"phase_margin_deg_{tag}"] = w.phase_margin.value
        extra[f"gain_margin_dB_{tag}"] = w.gain_margin.value
        # the linear bandwidth holding the force: the metering side, the law's first state (holding)
        hold = next(r for r in at.reports if r.side in ("metering", "spool +"))
        extra[f"linear_bandwidth_Hz_{tag}"] = math.nan if hold.bandwidth_Hz is None else hold.bandwidth_Hz
    out["realtime_factor"] = sim_s / wall_s
    return out, extra


def format_table(figures: dict[str, float]) -> str:
    """The figures beside the paper's, as a text table."""
    lines = [f"{'figure':32s} {'twin':>12s} {'paper':>10s}  source"]
    for key, value in figures.items():
        ref = PAPER.get(key)
        pv = "" if ref is None or ref.value is None else f"{ref.value:10.4g}"
        src = "" if ref is None else ref.source
        lines.append(f"{key:32s} {value:12.4g} {pv:>10s}  {src}")
    return "\n".join(lines)
