"""Per-segment analyses, fed rows by time window during the report's single pass over a log.

Every analysis declares the windows it needs (run-time intervals) and gets the rows that fall
in them; at the end it returns flat figures (names carry units) and the series its figures plot.
A window [t_a, t_b) holds the rows with t_a - dt/2 <= t < t_b - dt/2 (dt = 1 / control rate),
so a boundary on a sample time is never split by rounding. docs/reports.md defines each figure.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import signal

from rig.analysis import (
    AnalysisError,
    FrequencyResponse,
    bandwidth_3dB,
    chirp_points,
    chirp_response,
    phase_at,
    ramp_metrics,
    sine_fit_chunks,
    stepped_sine_response,
)
from rig.analysis.oscillation import OSCILLATION_THRESHOLD_N, band_floor_Hz
from rig.analysis.oscillation_stream import OscillationStream
from rig.procedure.acceptance import SegmentErrors
from rig.report.accumulators import Buffer, CycleAverage, Moments
from rig.report.pull_feed import PullFeed
from rig.report.spans import Span

Chunk = Mapping[str, np.ndarray]
Sink = Callable[[Chunk], None]

# channel -> unit suffix of its figure names
UNITS = {
    "force_command": "N",
    "force": "N",
    "force_error": "N",
    "dp": "Pa",
    "p1": "Pa",
    "p2": "Pa",
    "position": "m",
    "velocity": "m_s",
    "flow": "m3_s",
}
SINE_CHANNELS = ("force_command", "force", "force_error", "dp", "p1", "p2", "position", "velocity")
STAT_CHANNELS = (
    "force_command",
    "force",
    "force_error",
    "dp",
    "p1",
    "p2",
    "position",
    "velocity",
    "speed_compensation",
)
MAX_BUFFER_S = 900.0  # ramps and sweeps are analysed on arrays: at most this long
RAMP_BEFORE_S = 0.25  # rows before the ramp start kept for Figure 8
RAMP_AFTER_DEFAULT_S = 1.0  # settling window when the ramp is not followed by a hold
RAMP_AFTER_MAX_S = 30.0
WAVEFORM_CHANNELS = ("force_command", "force", "force_error", "dp", "position")
OVERLAY_CYCLES = 2.0  # raw cycles of a sine segment kept for the off/on time-domain overlay
OVERLAY_MAX_S = 10.0
OVERLAY_CHANNELS = ("force_error", "dp", "position")
SPECTRUM_SEGMENT_S = 4.0  # Welch segments of the force-error spectrum: 0.25 Hz resolution


@dataclass(frozen=True)
class Window:
    t_a: float
    t_b: float
    sink: Sink


@dataclass
class Outcome:
    """What an analysis found: figures (floats or None), words, notes, and series for plots."""

    figures: dict[str, float | None] = field(default_factory=dict)
    info: dict[str, str] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    series: dict[str, Any] = field(default_factory=dict)


class Analysis:
    """Base: windows() before the pass, outcome() after it."""

    def windows(self) -> list[Window]:
        return []

    def outcome(self) -> Outcome:
        return Outcome()

    def abort(self) -> None:
        """Release what the analysis holds (worker threads) when the pass stops early."""


def _f(x: float | None) -> float | None:
    """A figure as stored: finite float, or None for 'not available'."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class SpanStats(Analysis):
    """Plain statistics of every segment: means, extremes, force error, compensation share."""

    def __init__(self, span: Span, area_m2: float) -> None:
        self.span = span
        self.area_m2 = area_m2
        self.m = {c: Moments() for c in STAT_CHANNELS}
        self.rows = 0

    def windows(self) -> list[Window]:
        return [Window(self.span.t_start_s, self.span.t_end_s, self.push)]

    def push(self, c: Chunk) -> None:
        self.rows += c["time"].size
        for name, m in self.m.items():
            if name in c:
                m.push(c[name])

    def outcome(self) -> Outcome:
        m = self.m
        o = Outcome()
        o.figures.update(
            {
                "rows": float(self.rows),
                "mean_force_command_N": _f(m["force_command"].mean),
                "max_abs_force_command_N": _f(m["force_command"].max_abs),
                "mean_force_N": _f(m["force"].mean),
                "max_abs_force_error_N": _f(m["force_error"].max_abs),
                "rms_force_error_N": _f(m["force_error"].rms),
                "max_abs_dp_Pa": _f(m["dp"].max_abs),
                "position_min_m": _f(m["position"].min if m["position"].n else None),
                "position_max_m": _f(m["position"].max if m["position"].n else None),
                "max_abs_velocity_m_s": _f(m["velocity"].max_abs),
                "compensation_fraction": _f(m["speed_compensation"].mean),
            }
        )
        bad = {k: v.bad for k, v in m.items() if v.bad}
        if bad:
            o.notes.append("non-finite samples: " + ", ".join(f"{k} {v}" for k, v in sorted(bad.items())))
        if self.rows == 0:
            o.notes.append("no rows in this segment")
        return o


def steady_window(
    span: Span, frequency_Hz: float, cycles: float | None, taper_cycles: float, log_end_s: float
) -> tuple[float, float, int] | None:
    """(t_a, t_b, k): whole cycles of a sine segment at full amplitude, after the taper in and one
    more cycle of settling, before the taper out (Figures 11-14 are read there)."""
    f = frequency_Hz
    t0 = span.t_start_s
    t_end = min(span.t_end_s, log_end_s)
    if cycles is not None:
        t_end = min(t_end, t0 + (cycles - taper_cycles) / f)
    for settle_cycles in (taper_cycles + 1.0, taper_cycles):
        avail = (t_end - t0) * f - settle_cycles
        if avail >= 1.0 - 1e-9:
            k = int(math.floor(avail + 1e-9))
            t_a = t0 + settle_cycles / f
            return t_a, t_a + k / f, k
    return None


class SineAnalysis(Analysis):
    """Steady-state amplitudes at a known frequency: cycle-averaged half peak-to-peak (the paper's
    "+/-") and the sine fit (rig.analysis.sine_fit_chunks) of each channel; mean |flow|."""

    def __init__(
        self,
        span: Span,
        frequency_Hz: float,
        window: tuple[float, float, int],
        area_m2: float,
        truth_flow: bool,
        rate_Hz: float = 1000.0,
    ) -> None:
        self.span = span
        self.f = frequency_Hz
        self.t_a, self.t_b, self.k = window
        self.area_m2 = area_m2
        self.truth_flow = truth_flow
        self.avg = CycleAverage(frequency_Hz, SINE_CHANNELS)
        self.fits: dict[str, PullFeed] | None = None
        self.flow_truth = Moments(track_abs=True)
        self.flow_velocity = Moments(track_abs=True)
        self.rows = 0
        self.rate_Hz = max(float(rate_Hz), 1.0)
        self.error = Buffer(("time", "force_error"), int(MAX_BUFFER_S * self.rate_Hz))
        self.t_overlay = self.t_a + min(OVERLAY_CYCLES / frequency_Hz, OVERLAY_MAX_S)
        self.overlay = Buffer(("time", *OVERLAY_CHANNELS), int((OVERLAY_MAX_S + 1.0) * self.rate_Hz))

    def windows(self) -> list[Window]:
        return [Window(self.t_a, self.t_b, self.push)]

    def _start(self) -> dict[str, PullFeed]:
        f = self.f

        def fit(parts):
            return sine_fit_chunks(parts, f, settle_s=0.0, whole_cycles=True, harmonics=1)

        return {c: PullFeed(fit, name=f"report fit {c}") for c in SINE_CHANNELS}

    def push(self, c: Chunk) -> None:
        t = c["time"]
        if t.size == 0:
            return
        if self.fits is None:
            self.fits = self._start()
        self.rows += t.size
        self.avg.push(t, c)
        if "force_error" in c:
            self.error.push({"time": t, "force_error": c["force_error"]})
            early = t < self.t_overlay
            if early.any():
                self.overlay.push({k: c[k][early] for k in ("time", *OVERLAY_CHANNELS) if k in c})
        for name in SINE_CHANNELS:
            x = c.get(name)
            if x is not None:
                self.fits[name].push((t, x))
        if "velocity" in c:
            self.flow_velocity.push(c["velocity"] * self.area_m2)
        if self.truth_flow and "actuator_flow" in c:
            self.flow_truth.push(c["actuator_flow"])

    def abort(self) -> None:
        for feed in (self.fits or {}).values():
            try:
                feed.result()
            except Exception:  # noqa: BLE001 - stopping: the result is not wanted
                pass

    def outcome(self) -> Outcome:
        o = Outcome()
        o.figures.update(
            {
                "frequency_Hz": self.f,
                "window_start_s": self.t_a,
                "window_end_s": self.t_b,
                "window_cycles": float(self.k),
            }
        )
        fits = self.fits or {}
        errors: dict[str, str] = {}
        for name in SINE_CHANNELS:
            u = UNITS[name]
            try:
                o.figures[f"{name}_amplitude_{u}"] = _f(self.avg.amplitude(name))
                if name in WAVEFORM_CHANNELS:
                    o.series.setdefault("waveforms", {})[name] = self.avg.waveform(name)
            except AnalysisError as exc:
                o.figures[f"{name}_amplitude_{u}"] = None
                errors[name] = str(exc)
            feed = fits.get(name)
            try:
                if feed is None:
                    raise AnalysisError("no rows in the steady window")
                fit = feed.result()
                o.figures[f"{name}_fit_amplitude_{u}"] = _f(fit.amplitude)
                o.figures[f"{name}_fit_phase_deg"] = _f(math.degrees(fit.phase_rad))
                o.figures[f"{name}_fit_offset_{u}"] = _f(fit.offset)
            except AnalysisError as exc:
                for key in (f"{name}_fit_amplitude_{u}", f"{name}_fit_phase_deg", f"{name}_fit_offset_{u}"):
                    o.figures[key] = None
                errors.setdefault(name, str(exc))
        for name, msg in sorted(errors.items()):
            o.notes.append(f"{name}: {msg}")
        if self.truth_flow and self.flow_truth.n and not self.flow_truth.bad:
            q, src = self.flow_truth.mean_abs, "simulator truth actuator_flow"
        elif self.flow_velocity.n and not self.flow_velocity.bad:
            q, src = self.flow_velocity.mean_abs, "actuator area x measured velocity"
        else:
            q, src = None, "none"
        o.figures["mean_abs_flow_m3_s"] = _f(q)
        o.figures["mean_abs_flow_l_min"] = _f(None if q is None else q * 60000.0)
        o.info["flow_source"] = src
        self._spectrum(o)
        if not self.overlay.overflowed and self.overlay.rows:
            a = self.overlay.arrays()
            o.series["overlay"] = {"t_s": a["time"] - self.t_a, **{k: a[k] for k in OVERLAY_CHANNELS if k in a}}
        return o

    def _spectrum(self, o: Outcome) -> None:
        """Welch spectrum of F - F_c over the steady window (docs/analysis.md: force error spectrum)."""
        o.figures["force_error_psd_peak_Hz"] = None
        if self.error.overflowed or self.error.rows < 64:
            return
        a = self.error.arrays()
        t, e = a["time"], a["force_error"]
        if not np.isfinite(e).all():
            o.notes.append("force error spectrum: non-finite samples")
            return
        fs = (t.size - 1) / (t[-1] - t[0]) if t[-1] > t[0] else self.rate_Hz
        nper = min(t.size, max(64, int(round(SPECTRUM_SEGMENT_S * fs))))
        f, p = signal.welch(e - e.mean(), fs=fs, window="hann", nperseg=nper, noverlap=nper // 2)
        o.series["spectrum"] = {"frequency_Hz": f, "psd_N2_Hz": p}
        if f.size > 1:
            o.figures["force_error_psd_peak_Hz"] = _f(float(f[1:][np.argmax(p[1:])]))


def _phase_diff_deg(a: float | None, b: float | None) -> float | None:
    if a is None or b is None:
        return None
    return 180.0 - (180.0 - (a - b)) % 360.0


def disturbance_figures(o: Outcome, stiffness_N_m: float) -> None:
    """Residual force, displacement and artificial stiffness of a sine disturbance (section 6)."""
    fig = o.figures
    residual = fig.get("force_error_amplitude_N")
    displacement = fig.get("position_amplitude_m")
    fig["residual_force_N"] = residual
    fig["displacement_amplitude_m"] = displacement
    k = residual / displacement if residual is not None and displacement else None
    fig["artificial_stiffness_N_m"] = _f(k)
    fig["passive_stiffness_N_m"] = stiffness_N_m
    fig["stiffness_ratio"] = _f(k / stiffness_N_m if k is not None and stiffness_N_m else None)


def sine_force_figures(o: Outcome) -> None:
    """Gain and phase of the force about its command at the test frequency (from the sine fits)."""
    fig = o.figures
    a_c, a_f = fig.get("force_command_fit_amplitude_N"), fig.get("force_fit_amplitude_N")
    fig["gain"] = _f(a_f / a_c if a_c and a_f is not None else None)
    fig["phase_deg"] = _f(_phase_diff_deg(fig.get("force_fit_phase_deg"), fig.get("force_command_fit_phase_deg")))


OSCILLATION_FIGURES = (
    "raw_half_peak_to_peak_N",
    "hf_rms_N",
    "hf_band_low_Hz",
    "hf_dominant_Hz",
    "oscillation_threshold_N",
    "oscillation_frequency_Hz",
)


class OscillationAnalysis(Analysis):
    """What a scope shows (rig.analysis.oscillation, streamed): raw half peak-to-peak of F - F_c,
    its rms above the band floor and the oscillation flag, over ``[t_a, t_b)``: a sine segment's
    steady window (the residual's), or the whole segment for the other kinds."""

    def __init__(
        self,
        span: Span,
        t_a: float,
        t_b: float,
        test_frequency_Hz: float | None,
        whole_cycles_of_Hz: float | None = None,
        threshold_N: float = OSCILLATION_THRESHOLD_N,
    ) -> None:
        self.span = span
        self.t_a, self.t_b = t_a, t_b
        self.band_low_Hz = band_floor_Hz(test_frequency_Hz)
        self.threshold_N = threshold_N
        self.where = "steady window" if whole_cycles_of_Hz is not None else "whole segment"
        # a steady window holds whole cycles: checked as rig.analysis.oscillation checks them
        self.stream = OscillationStream(whole_cycles_of_Hz, threshold_N, self.band_low_Hz)
        self.problem = ""

    def windows(self) -> list[Window]:
        return [Window(self.t_a, self.t_b, self.push)]

    def push(self, c: Chunk) -> None:
        if self.problem or "force_error" not in c:
            return
        try:
            self.stream.push(c["time"], c["force_error"])
        except AnalysisError as exc:
            self.problem = str(exc)

    def outcome(self) -> Outcome:
        o = Outcome()
        o.figures.update({k: None for k in OSCILLATION_FIGURES})
        o.figures["hf_band_low_Hz"] = self.band_low_Hz
        o.figures["oscillation_threshold_N"] = self.threshold_N
        o.info["oscillation_window"] = self.where
        if not self.problem:
            try:
                osc = self.stream.result()
            except AnalysisError as exc:
                self.problem = str(exc)
            else:
                o.figures["raw_half_peak_to_peak_N"] = _f(osc.raw_half_peak_to_peak)
                o.figures["hf_rms_N"] = _f(osc.hf_rms)
                o.figures["hf_dominant_Hz"] = _f(osc.dominant_Hz)
                o.figures["oscillation_frequency_Hz"] = _f(osc.frequency_Hz)
                if not math.isfinite(osc.hf_rms):
                    o.notes.append(f"oscillation: nothing to measure above {self.band_low_Hz:g} Hz (0.9 x Nyquist)")
        if self.problem:
            o.notes.append(f"oscillation: {self.problem}")
        return o


def oscillating(figures: Mapping[str, float | None]) -> bool | None:
    """Whether a segment's figures say it oscillates (None: not measured)."""
    rms, thr = figures.get("hf_rms_N"), figures.get("oscillation_threshold_N")
    if rms is None or thr is None:
        return None
    return rms > thr


class RampAnalysis(Analysis):
    """Figure 8: rig.analysis.ramp_metrics of the force following its ramped command."""

    def __init__(self, span: Span, final_N: float | None, t_after_s: float, rate_Hz: float, log_start_s: float) -> None:
        self.span = span
        self.final_N = final_N
        self.dt = 1.0 / rate_Hz
        self.t_lo = max(span.t_start_s - RAMP_BEFORE_S, log_start_s)
        self.t_hi = t_after_s
        self.buf = Buffer(("time", "force_command", "force"), int(MAX_BUFFER_S * rate_Hz))

    def windows(self) -> list[Window]:
        return [Window(self.t_lo, self.t_hi, self.push)]

    def push(self, c: Chunk) -> None:
        self.buf.push({k: c[k] for k in self.buf.names if k in c})

    def outcome(self) -> Outcome:
        o = Outcome()
        names = (
            "ramp_max_error_N",
            "ramp_rms_error_N",
            "ramp_overshoot_pct",
            "ramp_settling_time_s",
            "ramp_lag_s",
            "ramp_step_height_N",
            "ramp_initial_N",
            "ramp_final_N",
            "ramp_start_s",
            "ramp_end_s",
            "ramp_settle_window_s",
        )
        o.figures.update({k: None for k in names})
        if self.buf.overflowed:
            o.notes.append(f"ramp window longer than {MAX_BUFFER_S:g} s: not analysed")
            return o
        a = self.buf.arrays()
        t, c, y = a["time"], a["force_command"], a["force"]
        sp = self.span
        planned = sp.planned_duration_s if sp.planned_duration_s else sp.duration_s
        t0, t1 = sp.t_start_s, sp.t_start_s + planned
        if t.size < 4 or t1 >= t[-1]:
            o.notes.append("log ends before the ramp does: not analysed")
            return o
        final = self.final_N if self.final_N is not None else float(c[-1])
        settle = float(t[-1]) - t1
        before = np.flatnonzero(t < t0 - 0.5 * self.dt)
        initial = float(c[before[-1]]) if before.size else None  # the command in force before the ramp
        try:
            rm = ramp_metrics(t, c, y, t0, t1, final, settle_window_s=settle, initial_value=initial)
        except AnalysisError as exc:
            o.notes.append(f"ramp metrics: {exc}")
            return o
        o.figures.update(
            {
                "ramp_max_error_N": rm.max_error,
                "ramp_rms_error_N": rm.rms_error,
                "ramp_overshoot_pct": rm.overshoot_pct,
                "ramp_settling_time_s": None if rm.settling_time_s is None else round(rm.settling_time_s, 9),
                "ramp_lag_s": rm.lag_s,
                "ramp_step_height_N": rm.step_height,
                "ramp_final_N": final,
                "ramp_initial_N": final - rm.step_height,
                "ramp_start_s": t0,
                "ramp_end_s": t1,
                "ramp_settle_window_s": settle,
            }
        )
        o.series["ramp"] = {"t_s": t, "command_N": c, "force_N": y}
        return o


class SweepAnalysis(Analysis):
    """Figure 9: the force's frequency response to its command, -3 dB bandwidth, phase at 10 Hz."""

    PHASE_AT_HZ = 10.0
    SWEPT_POINTS = 25

    def __init__(self, span: Span, rate_Hz: float) -> None:
        self.span = span
        self.dt = 1.0 / rate_Hz
        self.buf = Buffer(("time", "force_command", "force"), int(MAX_BUFFER_S * rate_Hz))

    def windows(self) -> list[Window]:
        return [Window(self.span.t_start_s, self.span.t_end_s, self.push)]

    def push(self, c: Chunk) -> None:
        self.buf.push({k: c[k] for k in self.buf.names if k in c})

    def _response(self, t: np.ndarray, u: np.ndarray, y: np.ndarray):
        seg = self.span.segment
        if seg is None:
            raise AnalysisError("sweep parameters unknown (no procedure in the log): no frequency response")
        if seg.mode == "swept":
            # band centres whose bands lie inside the chirp's: no point past the sweep's ends
            freqs = chirp_points(seg.start_frequency_Hz, seg.stop_frequency_Hz, self.SWEPT_POINTS, seg.spacing)
            return chirp_response(t, u, y, freqs)
        origin = self.span.t_start_s - self.dt  # the segment's first row carries its time dt
        bounds = origin + seg.step_bounds_s()
        parts = []
        for f, a, b, cyc in zip(seg.frequencies_Hz(), bounds[:-1], bounds[1:], seg.step_cycles(), strict=True):
            if b > t[-1] + self.dt:
                break  # a step the run did not finish
            settle = 1.0 / f if cyc >= 3 else 0.0
            parts.append(stepped_sine_response(t, u, y, [(a, b, f)], settle_s=settle))
        if not parts:
            raise AnalysisError("no complete step in the log")
        order = np.argsort([p.frequency_Hz[0] for p in parts])
        return FrequencyResponse(
            np.array([parts[i].frequency_Hz[0] for i in order]),
            np.array([parts[i].gain[0] for i in order]),
            np.array([parts[i].phase_deg[0] for i in order]),
            np.array([parts[i].coherence[0] for i in order]),  # type: ignore[index]
        )

    def outcome(self) -> Outcome:
        o = Outcome()
        o.figures.update(
            {
                "bandwidth_3dB_Hz": None,
                "phase_10Hz_deg": None,
                "steps": None,
                "min_frequency_Hz": None,
                "max_frequency_Hz": None,
                "min_coherence": None,
            }
        )
        if self.buf.overflowed:
            o.notes.append(f"sweep longer than {MAX_BUFFER_S:g} s: not analysed")
            return o
        a = self.buf.arrays()
        if a["time"].size < 16:
            o.notes.append("too few rows for a frequency response")
            return o
        try:
            fr = self._response(a["time"], a["force_command"], a["force"])
        except AnalysisError as exc:
            o.notes.append(f"frequency response: {exc}")
            return o
        seg = self.span.segment
        estimator = "chirp, band-averaged spectra" if seg is not None and seg.mode == "swept" else "stepped sine fits"
        coherence = fr.coherence if fr.coherence is not None else np.full(fr.frequency_Hz.shape, np.nan)
        o.series["bode"] = {
            "frequency_Hz": fr.frequency_Hz,
            "gain": fr.gain,
            "phase_deg": fr.phase_deg,
            "coherence": coherence,
            "estimator": estimator,
        }
        o.info["frequency_response_estimator"] = estimator
        o.figures.update(
            {
                "min_coherence": _f(float(np.nanmin(coherence)) if np.isfinite(coherence).any() else None),
                "steps": float(fr.frequency_Hz.size),
                "min_frequency_Hz": float(fr.frequency_Hz[0]),
                "max_frequency_Hz": float(fr.frequency_Hz[-1]),
            }
        )
        if fr.frequency_Hz.size >= 2:
            try:
                bw = bandwidth_3dB(fr.frequency_Hz, fr.gain)
                o.figures["bandwidth_3dB_Hz"] = _f(bw)
                if bw is None:
                    o.notes.append("gain never falls 3 dB within the measured frequencies")
            except AnalysisError as exc:
                o.notes.append(f"bandwidth: {exc}")
            if fr.frequency_Hz[0] <= self.PHASE_AT_HZ <= fr.frequency_Hz[-1]:
                o.figures["phase_10Hz_deg"] = _f(float(phase_at(fr.frequency_Hz, fr.phase_deg, self.PHASE_AT_HZ)))
        o.series["bode"]["bandwidth_3dB_Hz"] = o.figures["bandwidth_3dB_Hz"]
        return o


class CriterionCheck(Analysis):
    """One acceptance criterion on one segment, after ``settle_s``, judged block by block as
    rig.procedure.acceptance judges it (its SegmentErrors and verdict)."""

    def __init__(self, criterion: Any, span: Span) -> None:
        self.criterion = criterion
        self.span = span
        self.first_t: float | None = None
        self.errors = SegmentErrors(criterion, span.test_frequency_Hz)

    def windows(self) -> list[Window]:
        return [Window(self.span.t_start_s, self.span.t_end_s, self.push)]

    def push(self, c: Chunk) -> None:
        t = c["time"]
        if t.size == 0:
            return
        if self.first_t is None:
            self.first_t = float(t[0])
        keep = t >= self.first_t + self.criterion.settle_s
        if keep.any():
            self.errors.add(t[keep], c["force_error"][keep])

    def verdict(self) -> dict[str, Any]:
        return verdict_dict(self.errors.verdict(self.span.name), self.span.index)


def verdict_dict(v: Any, segment_index: int | None) -> dict[str, Any]:
    """A rig.procedure.acceptance Verdict as the report's summary holds it."""
    crit = v.criterion
    return {
        "criterion": crit.describe(),
        "segment": v.segment,
        "segment_index": segment_index,
        "max_residual_force_N": crit.max_residual_force_N,
        "max_rms_force_error_N": crit.max_rms_force_error_N,
        "max_raw_half_peak_to_peak_N": crit.max_raw_half_peak_to_peak_N,
        "max_hf_rms_N": crit.max_hf_rms_N,
        "no_oscillation": crit.no_oscillation,
        "oscillation_threshold_N": crit.oscillation_threshold_N,
        "settle_s": crit.settle_s,
        "residual_force_N": _f(v.residual_force_N),
        "rms_force_error_N": _f(v.rms_force_error_N),
        "raw_half_peak_to_peak_N": _f(v.raw_half_peak_to_peak_N),
        "hf_rms_N": _f(v.hf_rms_N),
        "hf_band_low_Hz": _f(v.band_low_Hz),
        "oscillating": v.oscillating,
        "oscillation_frequency_Hz": _f(v.oscillation_Hz),
        "passed": v.passed,
        "message": v.message,
    }
