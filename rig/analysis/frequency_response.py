"""Frequency response from stepped-sine or swept-sine (chirp) tests, its -3 dB bandwidth and the
phase at a frequency (paper figure 9: force response to a +/-5 kN sine command).

Stepped sine: each dwell is sine-fitted at its known frequency (input and output), so the
estimate is exact for a linear plant in steady state and robust to noise; its coherence is the
share of the output's AC power that the fitted sine holds. Swept sine: a Welch cross-spectral
estimate H = P_uy / P_uu with coherence (:func:`swept_sine_response`), or, for one chirp over a
known band, the whole record's spectra averaged over bands inside that band
(:func:`chirp_response`), which never reads H where the chirp put no input. docs/analysis.md
defines each figure.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import signal

from rig.analysis.sine import SineFit, sine_fit
from rig.analysis.window import AnalysisError, check_frequency, check_series, window_slice


@dataclass(frozen=True, slots=True)
class StepWindow:
    """One dwell of a stepped-sine test: the sine at ``frequency_Hz`` runs from start to end."""

    t_start_s: float
    t_end_s: float
    frequency_Hz: float


@dataclass(frozen=True, slots=True, eq=False)
class FrequencyResponse:
    """Gain |Y/U|, phase angle(Y/U) in degrees (wrapped to (-180, 180]), and the coherence in
    [0, 1] (swept: |P_uy|^2 / (P_uu P_yy); stepped: the fitted sine's share of the output's AC
    power in the dwell; ``None`` when not estimated)."""

    frequency_Hz: np.ndarray
    gain: np.ndarray
    phase_deg: np.ndarray
    coherence: np.ndarray | None = None

    @property
    def gain_dB(self) -> np.ndarray:
        return 20.0 * np.log10(self.gain)


def _wrap_deg(phase_deg: np.ndarray) -> np.ndarray:
    return 180.0 - np.mod(180.0 - phase_deg, 360.0)


def _as_window(w: object) -> StepWindow:
    """Accept a StepWindow, a (t_start, t_end, f) tuple, a mapping or an object (a segment-table
    row) with ``t_start_s``, ``t_end_s`` and ``frequency_Hz``."""
    if isinstance(w, StepWindow):
        return w
    try:
        if isinstance(w, Mapping):
            return StepWindow(float(w["t_start_s"]), float(w["t_end_s"]), float(w["frequency_Hz"]))
        if hasattr(w, "frequency_Hz"):
            return StepWindow(float(w.t_start_s), float(w.t_end_s), float(w.frequency_Hz))
        t0, t1, f = w  # type: ignore[misc]
        return StepWindow(float(t0), float(t1), float(f))
    except (KeyError, AttributeError, TypeError, ValueError) as exc:
        raise AnalysisError(
            f"stepped-sine window {w!r}: expected (t_start_s, t_end_s, frequency_Hz) or a row with those fields"
        ) from exc


def stepped_sine_response(
    t_s: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    windows: Iterable[object],
    settle_s: float = 0.0,
    whole_cycles: bool = True,
    harmonics: int = 1,
) -> FrequencyResponse:
    """Gain and phase of y relative to u at each dwell: sine fits of both over whole cycles of
    the dwell after its first ``settle_s`` (the transient after a frequency step)."""
    t, uv, yv = check_series(t_s, u, y, names=("u", "y"))
    rows = [_as_window(w) for w in windows]
    if not rows:
        raise AnalysisError("windows is empty: give at least one (t_start_s, t_end_s, frequency_Hz)")
    freq, gain, phase, coherence = [], [], [], []
    for w in rows:
        check_frequency(w.frequency_Hz, "window frequency_Hz")
        i0 = int(np.searchsorted(t, w.t_start_s, side="left"))
        i1 = int(np.searchsorted(t, w.t_end_s, side="right"))
        if i1 - i0 < 2:
            raise AnalysisError(
                f"window {w}: holds {max(i1 - i0, 0)} samples of a log spanning {t[0]:.6g}..{t[-1]:.6g} s"
            )
        fu = sine_fit(t[i0:i1], uv[i0:i1], w.frequency_Hz, settle_s, whole_cycles, harmonics)
        fy = sine_fit(t[i0:i1], yv[i0:i1], w.frequency_Hz, settle_s, whole_cycles, harmonics)
        if fu.amplitude <= 0.0:
            raise AnalysisError(f"window {w}: input u has zero amplitude at {w.frequency_Hz:.6g} Hz")
        freq.append(w.frequency_Hz)
        gain.append(fy.amplitude / fu.amplitude)
        phase.append(math.degrees(fy.phase_rad - fu.phase_rad))
        coherence.append(_fit_share(fy))
    return FrequencyResponse(np.array(freq), np.array(gain), _wrap_deg(np.array(phase)), np.array(coherence))


def _fit_share(fit: SineFit) -> float:
    """The fundamental's share of a dwell's AC power: (A^2 / 2) / (A^2 / 2 + residual rms^2), in [0, 1]
    (1: the output is the sine at the test frequency; lower with noise, distortion or oscillation)."""
    p_sine = 0.5 * fit.amplitude**2
    total = p_sine + fit.residual_rms**2
    return float(p_sine / total) if total > 0.0 else 0.0


def swept_sine_response(
    t_s: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    frequencies_Hz: Sequence[float] | np.ndarray,
    segment_s: float | None = None,
    settle_s: float = 0.0,
    window: str = "hann",
) -> FrequencyResponse:
    """H = P_uy / P_uu (Welch, 50 % overlapping ``window`` segments of ``segment_s``, default
    8 periods of the lowest asked frequency, capped at the record) read off at
    ``frequencies_Hz`` by linear interpolation of Re/Im H; coherence |P_uy|^2/(P_uu P_yy).
    Samples must be evenly spaced. With a single segment the coherence is 1 by construction."""
    t, uv, yv = check_series(t_s, u, y, names=("u", "y"))
    sl, _ = window_slice(t, None, settle_s)
    t, uv, yv = t[sl], uv[sl], yv[sl]
    f_req = np.atleast_1d(np.asarray(frequencies_Hz, dtype=float))
    if f_req.size == 0 or not np.isfinite(f_req).all() or (f_req <= 0).any():
        raise AnalysisError(f"frequencies_Hz = {frequencies_Hz!r}: must be finite frequencies > 0 Hz")
    if t.size < 16:
        raise AnalysisError(f"{t.size} samples after settling: too few for a spectral estimate")
    dt_s = (t[-1] - t[0]) / (t.size - 1)
    steps = np.diff(t)
    if steps.max() > 1.5 * dt_s or steps.min() < 0.5 * dt_s:
        raise AnalysisError(
            f"sample interval varies from {steps.min():.6g} to {steps.max():.6g} s: "
            "the swept-sine estimate needs evenly spaced samples (gaps in the log?)"
        )
    fs_Hz = 1.0 / dt_s
    seg = 8.0 / float(f_req.min()) if segment_s is None else float(segment_s)
    nperseg = min(t.size, max(16, round(seg * fs_Hz)))
    kw = dict(fs=fs_Hz, window=window, nperseg=nperseg, noverlap=nperseg // 2)
    f_grid, p_uu = signal.welch(uv, **kw)
    _, p_yy = signal.welch(yv, **kw)
    _, p_uy = signal.csd(uv, yv, **kw)  # scipy: conj(U) * Y, so P_uy / P_uu is Y/U
    lo, hi = f_grid[1], f_grid[-1]
    if f_req.min() < lo or f_req.max() > hi:
        raise AnalysisError(
            f"frequencies_Hz span {f_req.min():.6g}..{f_req.max():.6g} Hz but the "
            f"estimate covers {lo:.6g}..{hi:.6g} Hz (segment {nperseg / fs_Hz:.6g} s): "
            "lengthen segment_s or the record"
        )
    with np.errstate(divide="ignore", invalid="ignore"):
        h = p_uy / p_uu
        coh = np.abs(p_uy) ** 2 / (p_uu * p_yy)
    h_req = np.interp(f_req, f_grid, h.real) + 1j * np.interp(f_req, f_grid, h.imag)
    coh_req = np.interp(f_req, f_grid, np.nan_to_num(coh, nan=0.0))
    return FrequencyResponse(f_req, np.abs(h_req), _wrap_deg(np.degrees(np.angle(h_req))), coh_req)


CHIRP_BANDS_PER_DECADE = 10.0  # bands of the chirp estimate: 10 per decade (each about +/-12 % wide)
MIN_BAND_LINES = 8  # spectral lines summed in the narrowest band at least (zero padding for short records)


def chirp_points(f_start_Hz: float, f_stop_Hz: float, points: int, spacing: str = "log") -> np.ndarray:
    """Band centres for :func:`chirp_response`: ``points`` frequencies whose bands (half a band
    width either side) lie wholly inside the chirp's band, so that no band reaches past the
    sweep's ends, where the input holds only leakage."""
    f0, f1 = sorted((float(f_start_Hz), float(f_stop_Hz)))
    if not (math.isfinite(f0) and math.isfinite(f1)) or f0 <= 0.0 or f1 <= f0:
        raise AnalysisError(f"chirp band {f_start_Hz!r}..{f_stop_Hz!r} Hz: must be finite, > 0 and not empty")
    half = 10.0 ** (0.5 / CHIRP_BANDS_PER_DECADE)
    lo, hi = f0 * half, f1 / half
    if hi <= lo:
        raise AnalysisError(f"chirp band {f0:g}..{f1:g} Hz is narrower than one estimation band (x{half**2:.3g})")
    return np.geomspace(lo, hi, points) if spacing == "log" else np.linspace(lo, hi, points)


def chirp_response(
    t_s: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    frequencies_Hz: Sequence[float] | np.ndarray,
    bands_per_decade: float = CHIRP_BANDS_PER_DECADE,
) -> FrequencyResponse:
    """H of one chirp: the whole record's spectra U, Y (one FFT, no window: the chirp is a transient
    that starts and ends in the record) summed over a band of 1 / ``bands_per_decade`` decade about
    each asked frequency: H = sum(conj(U) Y) / sum(|U|^2), coherence = |sum(conj(U) Y)|^2 /
    (sum(|U|^2) sum(|Y|^2)) (in [0, 1] by Cauchy-Schwarz; biased towards 1 where the record holds
    fewer than a few independent lines per band, record length x band width < 8). Ask only frequencies whose bands lie
    inside the chirp's band (:func:`chirp_points`): past the sweep's ends U holds only leakage and
    H there is noise over noise (the +26 dB end artefact of a Welch estimate with long segments)."""
    t, uv, yv = check_series(t_s, u, y, names=("u", "y"))
    f_req = np.atleast_1d(np.asarray(frequencies_Hz, dtype=float))
    if f_req.size == 0 or not np.isfinite(f_req).all() or (f_req <= 0).any():
        raise AnalysisError(f"frequencies_Hz = {frequencies_Hz!r}: must be finite frequencies > 0 Hz")
    if t.size < 16:
        raise AnalysisError(f"{t.size} samples: too few for a spectral estimate")
    dt_s = (t[-1] - t[0]) / (t.size - 1)
    steps = np.diff(t)
    if steps.max() > 1.5 * dt_s or steps.min() < 0.5 * dt_s:
        raise AnalysisError(
            f"sample interval varies from {steps.min():.6g} to {steps.max():.6g} s: "
            "the chirp estimate needs evenly spaced samples (gaps in the log?)"
        )
    half = 10.0 ** (0.5 / bands_per_decade)
    # zero-padded so that the narrowest band holds >= MIN_BAND_LINES lines (a short record's bands
    # then sum interpolated lines: H stays the ratio of the sums, the coherence leans towards 1)
    width_Hz = float(f_req.min()) * (half - 1.0 / half)
    nfft = max(t.size, int(2 ** math.ceil(math.log2(MIN_BAND_LINES / (width_Hz * dt_s)))))
    uu = np.fft.rfft(uv - uv.mean(), n=nfft)
    yy = np.fft.rfft(yv - yv.mean(), n=nfft)
    f_grid = np.fft.rfftfreq(nfft, dt_s)
    if f_req.max() * half > f_grid[-1]:
        raise AnalysisError(f"frequencies_Hz reach {f_req.max():.6g} Hz: above Nyquist ({f_grid[-1]:.6g} Hz)")
    gain, phase, coherence = [], [], []
    for f in f_req:
        sel = (f_grid >= f / half) & (f_grid <= f * half)
        if sel.sum() < 2:
            raise AnalysisError(
                f"{f:.6g} Hz: the band holds {int(sel.sum())} spectral lines; the record "
                f"({t[-1] - t[0]:.6g} s) is too short for {bands_per_decade:g} bands per decade"
            )
        p_uy = np.sum(np.conj(uu[sel]) * yy[sel])
        p_uu = float(np.sum(np.abs(uu[sel]) ** 2))
        p_yy = float(np.sum(np.abs(yy[sel]) ** 2))
        if p_uu <= 0.0:
            raise AnalysisError(f"{f:.6g} Hz: the input holds no power in this band")
        h = p_uy / p_uu
        gain.append(abs(h))
        phase.append(math.degrees(float(np.angle(h))))
        coherence.append(min(1.0, abs(p_uy) ** 2 / (p_uu * p_yy)) if p_yy > 0.0 else 0.0)
    return FrequencyResponse(f_req, np.array(gain), _wrap_deg(np.array(phase)), np.array(coherence))


def frequency_response(
    t_s: np.ndarray,
    u: np.ndarray,
    y: np.ndarray,
    frequencies_Hz: Sequence[float] | None = None,
    *,
    windows: Iterable[object] | None = None,
    **options: object,
) -> FrequencyResponse:
    """Stepped sine when ``windows`` (dwells or a segment table) is given, else swept sine
    evaluated at ``frequencies_Hz``. ``options`` go to the chosen estimator."""
    if windows is not None:
        if frequencies_Hz is not None:
            raise AnalysisError("give windows (stepped sine) or frequencies_Hz (swept sine), not both")
        return stepped_sine_response(t_s, u, y, windows, **options)  # type: ignore[arg-type]
    if frequencies_Hz is None:
        raise AnalysisError("give windows (stepped sine) or frequencies_Hz (swept sine)")
    return swept_sine_response(t_s, u, y, frequencies_Hz, **options)  # type: ignore[arg-type]


def _log_frequency(frequency_Hz: np.ndarray) -> np.ndarray:
    f = np.asarray(frequency_Hz, dtype=float)
    if f.ndim != 1 or f.size < 2 or not np.isfinite(f).all() or (f <= 0).any() or (np.diff(f) <= 0).any():
        raise AnalysisError("frequency_Hz must hold >= 2 finite, positive, strictly increasing frequencies")
    return np.log(f)


def bandwidth_3dB(
    frequency_Hz: np.ndarray, gain: np.ndarray, drop_dB: float = 3.0, reference_gain: float | None = None
) -> float | None:
    """Lowest frequency where the gain falls ``drop_dB`` below its low-frequency value (the gain
    at the lowest frequency, unless ``reference_gain`` is given), interpolated linearly in
    (log f, dB). ``None`` if the gain never falls that far within the data."""
    logf = _log_frequency(frequency_Hz)
    g = np.asarray(gain, dtype=float)
    if g.shape != logf.shape or not np.isfinite(g).all() or (g <= 0).any():
        raise AnalysisError("gain must be finite, > 0 and as long as frequency_Hz")
    g_dB = 20.0 * np.log10(g)
    ref_dB = g_dB[0] if reference_gain is None else 20.0 * math.log10(reference_gain)
    below = np.flatnonzero(g_dB < ref_dB - drop_dB)
    if below.size == 0:
        return None
    i = int(below[0])
    if i == 0:
        raise AnalysisError(
            f"gain at the lowest frequency {frequency_Hz[0]:.6g} Hz is already "
            f"{drop_dB} dB below reference_gain: bandwidth lies below the data"
        )
    frac = (g_dB[i - 1] - (ref_dB - drop_dB)) / (g_dB[i - 1] - g_dB[i])
    return float(math.exp(logf[i - 1] + frac * (logf[i] - logf[i - 1])))


def phase_at(frequency_Hz: np.ndarray, phase_deg: np.ndarray, f: float | np.ndarray) -> float | np.ndarray:
    """Phase (deg) at ``f``: the measured phase unwrapped (no 360-degree jumps), then linearly
    interpolated in log-frequency; may lie below -180 for a lag past half a turn."""
    logf = _log_frequency(frequency_Hz)
    p = np.asarray(phase_deg, dtype=float)
    if p.shape != logf.shape or not np.isfinite(p).all():
        raise AnalysisError("phase_deg must be finite and as long as frequency_Hz")
    fq = np.asarray(f, dtype=float)
    if not np.isfinite(fq).all() or (fq < frequency_Hz[0]).any() or (fq > frequency_Hz[-1]).any():
        raise AnalysisError(
            f"f = {f!r} Hz: must lie within the measured {frequency_Hz[0]:.6g}..{frequency_Hz[-1]:.6g} Hz"
        )
    out = np.interp(np.log(fq), logf, np.unwrap(p, period=360.0))
    return float(out) if out.ndim == 0 else out
