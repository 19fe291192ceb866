"""The per-segment figures of one twin case, as the report reads them off a log (docs/reports.md).

Every figure comes from rig.analysis (one definition of each, docs/analysis.md): cycle-averaged
half peak-to-peak amplitudes (rig.analysis.cycles.oscillation_amplitude: the paper's "+/-", so
``residual_force_N`` of a disturbance is that of F - F_c), sine fits at the test frequency
(sine_fit), the scope's raw half peak-to-peak and the high-frequency rms of F - F_c with the
oscillation flag (rig.analysis.oscillation), mean |flow| (mean_abs_flow, of the twin's true
servovalve flow), ramp metrics (ramp_metrics) and the frequency response of a sweep
(stepped_sine_response / swept_sine_response, bandwidth_3dB, phase_at). A sine segment is read over
its steady window: whole cycles after the taper in and one more cycle, before the taper out, as
the report's steady window. Names carry units, as the report's do; a figure that cannot be read
(a segment cut short by a trip) is NaN.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rig.analysis import (
    AnalysisError,
    bandwidth_3dB,
    mean_abs_flow,
    oscillation,
    phase_at,
    ramp_metrics,
    sine_fit,
    stepped_sine_response,
    swept_sine_response,
)
from rig.analysis.cycles import oscillation_amplitude
from rig.procedure.segments import Ramp, SineDisturbance, SineForce, Sweep
from sim_backend.twin.program import SegmentSpan

# What a case records for its figures (sim_backend.twin.batch.Recording channel names).
RECORD_CHANNELS = (
    "time",
    "force_command",
    "force",
    "dp",
    "p1",
    "p2",
    "position",
    "velocity",
    "speed_compensation",
    "truth.actuator_flow",
)
# channel -> unit suffix of its figure names (as the report names them)
SINE_CHANNELS = {
    "force_command": "N",
    "force": "N",
    "force_error": "N",
    "dp": "Pa",
    "p1": "Pa",
    "p2": "Pa",
    "position": "m",
    "velocity": "m_s",
}
RAMP_BEFORE_S = 0.25  # rows before a ramp kept for its metrics (the report's)
RAMP_AFTER_DEFAULT_S = 1.0  # settling window after a ramp not followed by a hold
RAMP_AFTER_MAX_S = 30.0
PHASE_AT_HZ = 10.0
SWEPT_POINTS = 25


def steady_window(
    t_start_s: float, t_end_s: float, frequency_Hz: float, cycles: float | None, taper_cycles: float
) -> tuple[float, float, int] | None:
    """(t_a, t_b, k): the whole cycles at full amplitude after the taper in and one more cycle of
    settling, before the taper out (Figures 11-14 are read there); None when not one fits."""
    f = frequency_Hz
    t_end = t_end_s if cycles is None else min(t_end_s, t_start_s + (cycles - taper_cycles) / f)
    for settle_cycles in (taper_cycles + 1.0, taper_cycles):
        avail = (t_end - t_start_s) * f - settle_cycles
        if avail >= 1.0 - 1e-9:
            k = int(math.floor(avail + 1e-9))
            t_a = t_start_s + settle_cycles / f
            return t_a, t_a + k / f, k
    return None


def _rows(t: np.ndarray, t_a: float, t_b: float, dt: float) -> slice:
    """The rows of [t_a, t_b), boundaries half a period early (a row on a boundary is never split)."""
    i = int(np.searchsorted(t, t_a - 0.5 * dt, side="left"))
    j = int(np.searchsorted(t, t_b - 0.5 * dt, side="left"))
    return slice(i, j)


def _f(x: Any) -> float:
    return float(x) if x is not None and math.isfinite(float(x)) else math.nan


def _stats(c: Mapping[str, np.ndarray], sl: slice) -> dict[str, float]:
    e = c["force_error"][sl]
    n = e.size
    if n == 0:
        return {"rows": 0.0}
    return {
        "rows": float(n),
        "mean_force_command_N": float(np.mean(c["force_command"][sl])),
        "max_abs_force_command_N": float(np.max(np.abs(c["force_command"][sl]))),
        "mean_force_N": float(np.mean(c["force"][sl])),
        "max_abs_force_error_N": float(np.max(np.abs(e))),
        "rms_force_error_N": float(np.sqrt(np.mean(e * e))),
        "max_abs_dp_Pa": float(np.max(np.abs(c["dp"][sl]))),
        "position_min_m": float(np.min(c["position"][sl])),
        "position_max_m": float(np.max(c["position"][sl])),
        "max_abs_velocity_m_s": float(np.max(np.abs(c["velocity"][sl]))),
        "compensation_fraction": float(np.mean(c["speed_compensation"][sl])),
    }


def _sine(
    c: Mapping[str, np.ndarray],
    span: SegmentSpan,
    seg: SineDisturbance | SineForce,
    t0: float,
    t1: float,
    dt: float,
    stiffness_N_m: float,
) -> dict[str, float]:
    f = float(seg.frequency_Hz)
    win = steady_window(t0, t1, f, float(seg.cycles), float(getattr(seg, "taper_cycles", 1.0) or 0.0))
    out: dict[str, float] = {"frequency_Hz": f}
    if win is None:
        return out
    t_a, t_b, k = win
    sl = _rows(c["time"], t_a, t_b, dt)
    t = c["time"][sl]
    out.update({"window_start_s": t_a, "window_end_s": t_b, "window_cycles": float(k)})
    for name, unit in SINE_CHANNELS.items():
        x = c[name][sl]
        try:
            out[f"{name}_amplitude_{unit}"] = oscillation_amplitude(t, x, f)
            fit = sine_fit(t, x, f, settle_s=0.0, whole_cycles=True, harmonics=1)
            out[f"{name}_fit_amplitude_{unit}"] = fit.amplitude
            out[f"{name}_fit_phase_deg"] = math.degrees(fit.phase_rad)
            out[f"{name}_fit_offset_{unit}"] = fit.offset
        except AnalysisError:
            continue
    try:
        osc = oscillation(t, c["force_error"][sl], f)
        out["force_error_raw_half_peak_to_peak_N"] = osc.raw_half_peak_to_peak
        out["force_error_hf_rms_N"] = osc.hf_rms
        out["oscillation_band_low_Hz"] = osc.band_low_Hz
        out["oscillating"] = 1.0 if osc.flagged else 0.0
        out["oscillation_frequency_Hz"] = _f(osc.frequency_Hz)
    except AnalysisError:
        pass
    try:
        q = mean_abs_flow(t, c["truth.actuator_flow"][sl], f)
        out["mean_abs_flow_m3_s"] = q
        out["mean_abs_flow_l_min"] = q * 60000.0
    except AnalysisError:
        pass
    if span.kind == "sine_disturbance":
        residual = out.get("force_error_amplitude_N", math.nan)
        displacement = out.get("position_amplitude_m", math.nan)
        k_art = residual / displacement if displacement else math.nan
        out["residual_force_N"] = residual
        out["displacement_amplitude_m"] = displacement
        out["artificial_stiffness_N_m"] = k_art
        out["passive_stiffness_N_m"] = stiffness_N_m
        out["stiffness_ratio"] = k_art / stiffness_N_m if stiffness_N_m else math.nan
    else:
        a_c = out.get("force_command_fit_amplitude_N", math.nan)
        a_f = out.get("force_fit_amplitude_N", math.nan)
        out["gain"] = a_f / a_c if a_c else math.nan
        p_f, p_c = out.get("force_fit_phase_deg", math.nan), out.get("force_command_fit_phase_deg", math.nan)
        out["phase_deg"] = 180.0 - (180.0 - (p_f - p_c)) % 360.0
    return out


def _ramp(
    c: Mapping[str, np.ndarray], span: SegmentSpan, seg: Ramp, nxt: SegmentSpan | None, t0: float, dt: float
) -> dict[str, float]:
    after = RAMP_AFTER_DEFAULT_S
    if nxt is not None and nxt.kind == "hold":
        after = min(nxt.duration_s, RAMP_AFTER_MAX_S)
    t = c["time"]
    t1 = t0 + span.duration_s
    sl = _rows(t, max(t0 - RAMP_BEFORE_S, float(t[0])), min(t1 + after, float(t[-1]) + dt), dt)
    tw, cw, yw = t[sl], c["force_command"][sl], c["force"][sl]
    if tw.size < 4 or t1 >= tw[-1]:
        return {}
    final = float(seg.force_N)
    before = np.flatnonzero(tw < t0 - 0.5 * dt)
    initial = float(cw[before[-1]]) if before.size else None
    try:
        rm = ramp_metrics(tw, cw, yw, t0, t1, final, settle_window_s=float(tw[-1]) - t1, initial_value=initial)
    except AnalysisError:
        return {}
    return {
        "ramp_max_error_N": rm.max_error,
        "ramp_rms_error_N": rm.rms_error,
        "ramp_overshoot_pct": rm.overshoot_pct,
        "ramp_settling_time_s": _f(rm.settling_time_s),
        "ramp_lag_s": rm.lag_s,
        "ramp_step_height_N": rm.step_height,
    }


def _sweep(c: Mapping[str, np.ndarray], seg: Sweep, sl: slice, t0: float, dt: float) -> dict[str, float]:
    t, u, y = c["time"][sl], c["force_command"][sl], c["force"][sl]
    if t.size < 16:
        return {}
    try:
        if seg.mode == "swept":
            f0, f1 = sorted((seg.start_frequency_Hz, seg.stop_frequency_Hz))
            freqs = np.geomspace(f0, f1, SWEPT_POINTS) if seg.spacing == "log" else np.linspace(f0, f1, SWEPT_POINTS)
            fr = swept_sine_response(t, u, y, freqs)
        else:
            bounds = (t0 - dt) + seg.step_bounds_s()  # the segment's first row carries its time dt
            windows = [
                (a, b, f)
                for f, a, b in zip(seg.frequencies_Hz(), bounds[:-1], bounds[1:], strict=True)
                if b <= t[-1] + dt
            ]
            if not windows:
                return {}
            cycles = seg.step_cycles()
            parts = [
                stepped_sine_response(t, u, y, [w], settle_s=1.0 / w[2] if cycles[i] >= 3 else 0.0)
                for i, w in enumerate(windows)
            ]
            f = np.array([p.frequency_Hz[0] for p in parts])
            order = np.argsort(f)
            fr_f = f[order]
            gain = np.array([parts[i].gain[0] for i in order])
            phase = np.array([parts[i].phase_deg[0] for i in order])
            out = {"steps": float(f.size), "min_frequency_Hz": float(fr_f[0]), "max_frequency_Hz": float(fr_f[-1])}
            out.update(_bode(fr_f, gain, phase))
            return out
    except AnalysisError:
        return {}
    out = {"steps": float(fr.frequency_Hz.size)}
    out.update(_bode(fr.frequency_Hz, fr.gain, fr.phase_deg))
    return out


def _bode(f: np.ndarray, gain: np.ndarray, phase: np.ndarray) -> dict[str, float]:
    out: dict[str, float] = {}
    if f.size >= 2:
        try:
            out["bandwidth_3dB_Hz"] = _f(bandwidth_3dB(f, gain))
        except AnalysisError:
            pass
        if f[0] <= PHASE_AT_HZ <= f[-1]:
            out["phase_10Hz_deg"] = float(phase_at(f, phase, PHASE_AT_HZ))
    return out


def case_figures(
    rec: np.ndarray, spans: Sequence[SegmentSpan], rate_Hz: float, stiffness_N_m: float
) -> list[dict[str, float]]:
    """Figures of each segment of one case from its recording (cycles x RECORD_CHANNELS), whose row k
    is the program's row k. Rows after a trip are NaN: a segment they cut short is read up to them."""
    dt = 1.0 / rate_Hz
    c = {name: rec[:, i].astype(np.float64) for i, name in enumerate(RECORD_CHANNELS)}
    good = np.isfinite(c["time"])
    n_good = int(np.argmin(good)) if not good.all() else good.size  # rows before the first missing one
    c = {k: v[:n_good] for k, v in c.items()}
    c["force_error"] = c["force"] - c["force_command"]
    out = []
    for i, span in enumerate(spans):
        row: dict[str, float] = {"completed": 1.0 if span.start + span.cycles <= n_good else 0.0}
        if span.cycles == 0 or span.start >= n_good:
            out.append(row)
            continue
        t0 = float(c["time"][span.start])  # the segment's first row
        sl = slice(span.start, min(span.start + span.cycles, n_good))
        row["t_start_s"] = t0
        row.update(_stats(c, sl))
        if row["completed"]:
            seg = span.segment  # the figures of a kind need that kind's own members
            if isinstance(seg, (SineDisturbance, SineForce)):
                row.update(_sine(c, span, seg, t0, t0 + span.cycles * dt, dt, stiffness_N_m))
            elif isinstance(seg, Ramp):
                row.update(_ramp(c, span, seg, spans[i + 1] if i + 1 < len(spans) else None, t0, dt))
            elif isinstance(seg, Sweep):
                row.update(_sweep(c, seg, sl, t0, dt))
        out.append(row)
    return out
