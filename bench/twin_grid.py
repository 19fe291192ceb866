"""The force loop over the load range on the digital twin: disturbance residuals, oscillation and margins.

    python bench/twin_grid.py [--json] [--quick] [--workers 2] [--config FILE]

Every point of force {0, 20, 40, 55 kN} x amplitude {2, 5, 12.5 mm} x frequency {0.5, 1, 1.5, 2, 3 Hz}
runs on the twin through the real procedure path: a procedure file's text (ramp to the force, hold,
the sine disturbance with compensation on, hold, the same with compensation off) parsed by
rig.procedure, checked against the envelope, run by rig.supervisor.Supervisor on the simulated rig
and read back from the supervisor's stream. Each sine segment is read over its steady whole cycles
(after the taper in and one more cycle, before the taper out: rig.report.analyses.steady_window):

  residual_*_N        cycle-averaged half peak-to-peak of the force (the paper's "+/-")
  reduction_factor    residual_off_N / residual_on_N (the paper's pressure-differential ratio: F = A dp)
  hf_rms_*_N          rms of F - F_c above max(30 Hz, 5 f) (rig.analysis.oscillation)
  raw_p2p_half_on_N   raw half peak-to-peak of F - F_c with compensation on (a scope's reading)
  hf_unlocked_rms_*_N the same rms of F - F_c less its cycle-averaged wave: what is not locked to the
                      disturbance (a limit cycle of the loop), apart from its harmonics (the fixture's
                      and the valve's distortion)

plus the worst gain and phase margins of `rig design` (every loop, -70..70 kN, both metering sides,
compensation off and on). The last line is one JSON object: ``points`` and the summary, with
``checks``: every hf rms below 100 N, the three amplitudes' factors within +/-30 % of their mean at
each force and frequency, worst margins >= 8 dB and 50 deg. Exit status 1 when a check fails.
Cases run in parallel processes (spawn, ``--workers``, default 2).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.config import RigConfig, load_config  # noqa: E402

FORCES_N = (0.0, 20000.0, 40000.0, 55000.0)
AMPLITUDES_M = (0.002, 0.005, 0.0125)
FREQUENCIES_HZ = (0.5, 1.0, 1.5, 2.0, 3.0)
QUICK = ((0.0, 0.0125, 1.0), (55000.0, 0.002, 1.0), (55000.0, 0.0125, 1.0))
TAPER_CYCLES = 1.0
STEADY_S = 2.0  # at least this long of steady whole cycles, and at least 3 cycles
HF_LIMIT_N = 100.0
FACTOR_SPREAD = 0.30
MIN_GM_DB, MIN_PM_DEG = 8.0, 50.0
ON, OFF = "compensation on", "compensation off"


def steady_cycles(frequency_Hz: float) -> int:
    return max(3, math.ceil(STEADY_S * frequency_Hz))


def case_text(force_N: float, amplitude_m: float, frequency_Hz: float) -> str:
    """One grid point as a procedure file: ramp, hold, disturbance with, then without, compensation."""
    cycles = steady_cycles(frequency_Hz) + 1 + 2 * TAPER_CYCLES  # + the settling cycle and both tapers

    def sine(name: str, comp: bool) -> str:
        return (
            f'[[segment]]\nkind = "sine_disturbance"\nname = "{name}"\namplitude_m = {amplitude_m!r}\n'
            f"frequency_Hz = {frequency_Hz!r}\ncycles = {cycles!r}\ntaper_cycles = {TAPER_CYCLES!r}\n"
            f"speed_compensation = {'true' if comp else 'false'}\n"
        )

    return (
        f'[procedure]\nname = "grid-{force_N:.0f}N-{amplitude_m * 1e3:g}mm-{frequency_Hz:g}Hz"\n'
        f'[[segment]]\nkind = "ramp"\nforce_N = {force_N!r}\nduration_s = 2.0\n'
        f'[[segment]]\nkind = "hold"\nname = "settle"\nduration_s = 1.0\n'
        + sine(ON, True)
        + '[[segment]]\nkind = "hold"\nname = "between"\nduration_s = 1.0\n'
        + sine(OFF, False)
    )


@dataclass(frozen=True)
class TestRows:
    """What one test left on the supervisor's stream: its rows (CONTROL_CHANNELS) and segment starts."""

    status: str
    rows: np.ndarray
    segments: tuple[tuple[str, float, dict], ...]  # (name, start time s, event data)


def run_test_rows(config: RigConfig, text: str, source: str = "<grid>") -> TestRows:
    """Run one procedure text on the simulated rig through the supervisor; return its rows."""
    from rig.procedure import check, loads
    from rig.procedure.envelope import Envelope, guarded
    from rig.stream import Event, SampleBlock
    from rig.supervisor import Supervisor
    from sim_backend.backend import SimBackend

    proc = loads(text, source, config)
    env = Envelope.from_config(config)
    plan = check(proc, config, env)  # refused: ProcedureError, nothing moved
    sup = Supervisor(config, SimBackend(config))
    sub = sup.stream.subscribe("twin-grid", maxsize=1_000_000)
    try:
        result = sup.run(guarded(proc, config, plan, env))
        sup.flush()
        items = sub.get_all()
    finally:
        sup.close()
    rows = np.concatenate([i.rows for i in items if isinstance(i, SampleBlock)])
    segs = tuple(
        (str(e.data["name"]), e.time_s, dict(e.data)) for e in items if isinstance(e, Event) and e.kind == "segment"
    )
    return TestRows(result.status, rows, segs)


def sine_figures(rows: TestRows, name: str, frequency_Hz: float) -> dict[str, float]:
    """Residual, high-frequency rms and raw half peak-to-peak of one sine segment's steady cycles."""
    from rig.analysis.cycles import cycle_average, oscillation_amplitude
    from rig.analysis.oscillation import band_floor_Hz, high_frequency, oscillation
    from rig.analysis.window import window_slice
    from rig.channels import CONTROL_INDEX
    from rig.report.analyses import steady_window
    from rig.report.spans import Span

    names = [s[0] for s in rows.segments]
    i = names.index(name)
    t0 = rows.segments[i][1]
    t1 = rows.segments[i + 1][1] if i + 1 < len(rows.segments) else math.inf
    params = rows.segments[i][2].get("parameters", {})
    span = Span(i, name, "sine_disturbance", t0, t1, params, None, None, "events")
    t = rows.rows[:, CONTROL_INDEX["time"]]
    win = steady_window(span, frequency_Hz, params.get("cycles"), params.get("taper_cycles", 1.0), float(t[-1]))
    if win is None:
        raise ValueError(f"{name}: no steady cycle to read")
    t_a, t_b, _k = win
    dt = float(np.median(np.diff(t)))
    sel = (t >= t_a - dt / 2) & (t < t_b - dt / 2)
    tw, f, fc = (rows.rows[sel, CONTROL_INDEX[c]] for c in ("time", "force", "force_command"))
    sl, _ = window_slice(tw, frequency_Hz)  # the whole cycles every figure below is read over
    tw, e = tw[sl], (f - fc)[sl]
    osc = oscillation(tw, e, frequency_Hz)
    # What is locked to the disturbance (its harmonics) against what is not (an oscillation of the loop):
    # the error less its cycle-averaged wave (a phase bin per two samples of a cycle, interpolated
    # between bin centres, so the wave's slope within a bin is not taken for high-frequency content).
    bins = int(0.5 / (frequency_Hz * dt))
    wave = cycle_average(tw, e, frequency_Hz, bins=bins)
    phase = np.mod((tw - tw[0]) * frequency_Hz, 1.0)
    locked = np.interp(phase, (np.arange(bins) + 0.5) / bins, wave, period=1.0)
    unlocked = high_frequency(tw, e - locked, band_floor_Hz(frequency_Hz), frequency_Hz)
    return {
        "residual_N": oscillation_amplitude(tw, f[sl], frequency_Hz),
        "hf_rms_N": osc.hf_rms,
        "hf_unlocked_rms_N": unlocked.rms,
        "raw_p2p_half_N": osc.raw_half_peak_to_peak,
        "dominant_Hz": osc.dominant_Hz if osc.flagged else None,
    }


def grid_point(config_path: str | None, force_N: float, amplitude_m: float, frequency_Hz: float) -> dict:
    """One point of the grid (run in a worker process). A run that does not complete (a limit
    tripped or stopped it) keeps its status and has no figures (NaN): the checks fail on it."""
    cfg = load_config(config_path)
    wall0 = time.perf_counter()
    rows = run_test_rows(cfg, case_text(force_N, amplitude_m, frequency_Hz))
    nan = {"residual_N": math.nan, "hf_rms_N": math.nan, "hf_unlocked_rms_N": math.nan, "raw_p2p_half_N": math.nan}
    on = off = {**nan, "dominant_Hz": None}
    if rows.status == "completed":
        on = sine_figures(rows, ON, frequency_Hz)
        off = sine_figures(rows, OFF, frequency_Hz)
    return {
        "force_N": force_N,
        "amplitude_m": amplitude_m,
        "frequency_Hz": frequency_Hz,
        "residual_off_N": off["residual_N"],
        "residual_on_N": on["residual_N"],
        "reduction_factor": off["residual_N"] / on["residual_N"],
        "hf_rms_off_N": off["hf_rms_N"],
        "hf_rms_on_N": on["hf_rms_N"],
        "raw_p2p_half_on_N": on["raw_p2p_half_N"],
        "hf_unlocked_rms_off_N": off["hf_unlocked_rms_N"],
        "hf_unlocked_rms_on_N": on["hf_unlocked_rms_N"],
        "oscillation_off_Hz": off["dominant_Hz"],
        "oscillation_on_Hz": on["dominant_Hz"],
        "status": rows.status,
        "wall_s": time.perf_counter() - wall0,
    }


def design_margins(config_path: str | None) -> dict:
    """The worst margins of `rig design` over its whole range (every loop, both sides, comp off and on)."""
    from rig.control.design import range_report

    rep = range_report(load_config(config_path))
    w = rep.worst_overall()
    return {
        "worst_gain_margin_dB": w.gain_margin.value,
        "worst_gain_margin_at": w.gain_margin.where,
        "worst_phase_margin_deg": w.phase_margin.value,
        "worst_phase_margin_at": w.phase_margin.where,
    }


def factor_spreads(points: list[dict]) -> list[dict]:
    """At each force and frequency: the amplitudes' reduction factors against their mean."""
    out = []
    keys = sorted({(p["force_N"], p["frequency_Hz"]) for p in points})
    for force, freq in keys:
        fs = [p["reduction_factor"] for p in points if (p["force_N"], p["frequency_Hz"]) == (force, freq)]
        if len(fs) < 2:
            continue
        mean = sum(fs) / len(fs)
        spread = max(abs(x / mean - 1.0) for x in fs) if all(math.isfinite(x) for x in fs) else math.inf
        out.append({"force_N": force, "frequency_Hz": freq, "factors": fs, "mean": mean, "spread": spread})
    return out


def _finite(x):
    """The JSON-safe copy: NaN and infinities (a run that did not complete) as null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    ap.add_argument("--quick", action="store_true", help=f"{len(QUICK)} points only")
    ap.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--config", default=None, help="rig configuration file (default: the demonstrator)")
    args = ap.parse_args(argv)
    cases = (
        list(QUICK)
        if args.quick
        else [(f, a, fr) for f in FORCES_N for a in AMPLITUDES_M for fr in sorted(FREQUENCIES_HZ, reverse=True)]
    )
    t0 = time.perf_counter()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, args.workers), mp_context=ctx) as pool:
        margins_job = pool.submit(design_margins, args.config)
        jobs = [pool.submit(grid_point, args.config, *c) for c in cases]
        points = []
        for job in jobs:
            p = job.result()
            points.append(p)
            if not args.json and p["status"] != "completed":
                print(
                    f"  {p['force_N'] / 1e3:4.0f} kN {p['amplitude_m'] * 1e3:5.1f} mm {p['frequency_Hz']:3g} Hz: "
                    f"{p['status']}",
                    flush=True,
                )
            elif not args.json:
                print(
                    f"  {p['force_N'] / 1e3:4.0f} kN {p['amplitude_m'] * 1e3:5.1f} mm {p['frequency_Hz']:3g} Hz: "
                    f"residual {p['residual_off_N']:7.0f} / {p['residual_on_N']:6.0f} N (x{p['reduction_factor']:5.1f})"
                    f"  hf rms {p['hf_rms_off_N']:5.0f} / {p['hf_rms_on_N']:4.0f} N"
                    f" (unlocked {p['hf_unlocked_rms_off_N']:3.0f} / {p['hf_unlocked_rms_on_N']:3.0f})"
                    f"  raw {p['raw_p2p_half_on_N']:5.0f} N",
                    flush=True,
                )
        margins = margins_job.result()
    wall = time.perf_counter() - t0
    spreads = factor_spreads(points)

    def worst_of(*keys: str) -> float:  # NaN (a run that did not complete) counts as the worst
        vals = [p[k] for p in points for k in keys]
        return math.inf if any(math.isnan(v) for v in vals) else max(vals)

    worst_hf = worst_of("hf_rms_off_N", "hf_rms_on_N")
    worst_unlocked = worst_of("hf_unlocked_rms_off_N", "hf_unlocked_rms_on_N")
    worst_spread = max((s["spread"] for s in spreads), default=0.0)
    checks = {
        "all_completed": all(p["status"] == "completed" for p in points),
        "hf_rms_below_100N": worst_hf < HF_LIMIT_N,
        "hf_unlocked_rms_below_100N": worst_unlocked < HF_LIMIT_N,
        "factor_spread_within_30pct": worst_spread <= FACTOR_SPREAD,
        "margins": margins["worst_gain_margin_dB"] >= MIN_GM_DB and margins["worst_phase_margin_deg"] >= MIN_PM_DEG,
    }
    out = {
        "points": points,
        **margins,
        "worst_hf_rms_N": worst_hf,
        "worst_hf_unlocked_rms_N": worst_unlocked,
        "worst_factor_spread": worst_spread,
        "factor_spreads": spreads,
        "checks": checks,
        "cases": len(points),
        "workers": args.workers,
        "wall_s": wall,
    }
    if not args.json:
        print(
            f"worst hf rms {worst_hf:.0f} N ({worst_unlocked:.0f} N not locked to the disturbance), "
            f"worst factor spread {worst_spread * 100:.0f} %, worst margins "
            f"{margins['worst_gain_margin_dB']:.1f} dB ({margins['worst_gain_margin_at']}) / "
            f"{margins['worst_phase_margin_deg']:.1f} deg ({margins['worst_phase_margin_at']}), {wall:.0f} s"
        )
    print(json.dumps(_finite(out)))
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
