"""Sine fits at a known frequency, peak-to-peak amplitude and force tracking error.

The rig drives sines at known frequencies (disturbance and force-command tests, paper section 6),
so amplitude and phase come from a linear least-squares fit of offset + a*sin + b*cos at that
frequency: unbiased by noise, and cheap. The fit accumulates its normal equations block by block,
so a 1-hour, 1 kHz log costs O(n) time and constant memory beyond the inputs (plus one cycle of
buffered samples when fitting from an iterator of chunks).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from rig.analysis.window import (
    AnalysisError,
    check_frequency,
    check_series,
    chunks,
    cycle_window_start,
    window_slice,
)


@dataclass(frozen=True, slots=True)
class SineFit:
    """x(t) ~= offset + sum_k A_k sin(2 pi k f t + phi_k); the fundamental (k = 1) is
    ``amplitude``/``phase_rad``. ``residual_rms`` is sqrt(mean squared residual) of that model."""

    amplitude: float
    phase_rad: float
    offset: float
    residual_rms: float
    cycles_used: float  # a whole number when whole_cycles=True
    frequency_Hz: float
    samples_used: int
    window_s: tuple[float, float]  # first and last sample time of the fitted window
    harmonic_amplitudes: tuple[float, ...]
    harmonic_phases_rad: tuple[float, ...]

    def evaluate(self, t_s: np.ndarray) -> np.ndarray:
        """The fitted model at times ``t_s``."""
        theta = 2.0 * math.pi * self.frequency_Hz * np.asarray(t_s, dtype=float)
        y = np.full(theta.shape, self.offset)
        for k, (a, p) in enumerate(zip(self.harmonic_amplitudes, self.harmonic_phases_rad, strict=True), 1):
            y += a * np.sin(k * theta + p)
        return y


class _NormalEquations:
    """Running A^T A, A^T x and x^T x for columns [1, sin(k w t), cos(k w t), k = 1..h].

    ``x`` is shifted by a reference value (its first sample) so a large offset (33 kN under a
    100 N ripple) does not cancel catastrophically in the residual x^T x - beta^T A^T x.
    """

    def __init__(self, frequency_Hz: float, harmonics: int, x_ref: float) -> None:
        p = 2 * harmonics + 1
        self.omega = 2.0 * math.pi * frequency_Hz
        self.harmonics = harmonics
        self.x_ref = x_ref
        self.ata = np.zeros((p, p))
        self.atx = np.zeros(p)
        self.xx = 0.0
        self.n = 0
        self.t_lo = math.inf
        self.t_hi = -math.inf

    def add(self, t: np.ndarray, x: np.ndarray) -> None:
        if t.size == 0:
            return
        theta = self.omega * t
        cols = [np.ones_like(t)]
        for k in range(1, self.harmonics + 1):
            cols += [np.sin(k * theta), np.cos(k * theta)]
        a = np.stack(cols, axis=1)
        xs = x - self.x_ref
        self.ata += a.T @ a
        self.atx += a.T @ xs
        self.xx += float(xs @ xs)
        self.n += t.size
        self.t_lo = min(self.t_lo, float(t[0]))
        self.t_hi = max(self.t_hi, float(t[-1]))

    def solve(self) -> tuple[np.ndarray, float]:
        """Coefficients [offset, a1, b1, a2, b2, ...] and residual rms."""
        try:
            beta = np.linalg.solve(self.ata, self.atx)
        except np.linalg.LinAlgError as exc:
            raise AnalysisError(
                f"sine fit is singular with {self.n} samples and {self.harmonics} "
                "harmonic(s): too few samples per cycle"
            ) from exc
        rss = max(self.xx - float(beta @ self.atx), 0.0)
        beta[0] += self.x_ref
        return beta, math.sqrt(rss / self.n)


def _fit_stream(
    parts: Iterable[tuple[np.ndarray, np.ndarray]],
    frequency_Hz: float,
    settle_s: float,
    whole_cycles: bool,
    harmonics: int,
    check: bool,
) -> SineFit:
    f = check_frequency(frequency_Hz)
    if not isinstance(harmonics, int | np.integer) or harmonics < 1:
        raise AnalysisError(f"harmonics = {harmonics!r}: must be an integer >= 1")
    if not math.isfinite(settle_s) or settle_s < 0.0:
        raise AnalysisError(f"settle_s = {settle_s!r}: must be >= 0 s")
    period_s = 1.0 / f
    acc: _NormalEquations | None = None
    t_first = t_prev = t_kept = None
    n_total = 0
    held: list[tuple[np.ndarray, np.ndarray]] = []  # samples of the first cycle after settling
    for t, x in parts:
        if check:
            t, x = check_series(t, x, names=("x",))
        if t.size == 0:
            continue
        if t_prev is not None and t[0] <= t_prev:
            raise AnalysisError(
                f"chunk starts at t = {t[0]!r} s, not after the previous chunk's "
                f"last sample at {t_prev!r} s: times must increase strictly"
            )
        if t_first is None:
            t_first = float(t[0])
            acc = _NormalEquations(f, int(harmonics), float(x[0]))
        n_total += t.size
        t_prev = float(t[-1])
        i = int(np.searchsorted(t, t_first + settle_s, side="left"))
        t, x = t[i:], x[i:]
        if t.size == 0:
            continue
        if t_kept is None:
            t_kept = float(t[0])
        j = int(np.searchsorted(t, t_kept + period_s, side="left")) if whole_cycles else 0
        if j:
            held.append((t[:j].copy(), x[:j].copy()))
        acc.add(t[j:], x[j:])
    if acc is None or t_kept is None:
        raise AnalysisError(
            f"settle_s = {settle_s!r} drops every sample (record is {t_prev - t_first:.6g} s long)"
            if acc is not None
            else "no samples given: nothing to fit"
        )
    t_lo, cycles = cycle_window_start(t_first, t_kept, t_prev, n_total, f, whole_cycles)
    for ht, hx in held:
        keep = ht >= t_lo
        acc.add(ht[keep], hx[keep])
    fs_Hz = (n_total - 1) / (t_prev - t_first)
    if 2.0 * harmonics * f >= fs_Hz:
        raise AnalysisError(
            f"harmonics = {harmonics} at {f:.6g} Hz reaches {harmonics * f:.6g} Hz, "
            f"above the Nyquist frequency {fs_Hz / 2:.6g} Hz of the samples"
        )
    beta, rms = acc.solve()
    amps = tuple(float(math.hypot(beta[2 * k - 1], beta[2 * k])) for k in range(1, harmonics + 1))
    phases = tuple(float(math.atan2(beta[2 * k], beta[2 * k - 1])) for k in range(1, harmonics + 1))
    return SineFit(
        amplitude=amps[0],
        phase_rad=phases[0],
        offset=float(beta[0]),
        residual_rms=rms,
        cycles_used=cycles,
        frequency_Hz=f,
        samples_used=acc.n,
        window_s=(acc.t_lo, acc.t_hi),
        harmonic_amplitudes=amps,
        harmonic_phases_rad=phases,
    )


def sine_fit(
    t_s: np.ndarray,
    x: np.ndarray,
    frequency_Hz: float,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
    harmonics: int = 1,
) -> SineFit:
    """Least-squares fit of x ~= offset + amplitude*sin(2 pi f t + phase) (+ harmonics) at the
    known frequency ``frequency_Hz``, over whole cycles after dropping the first ``settle_s``."""
    t, xv = check_series(t_s, x, names=("x",))
    fit = _fit_stream(chunks(t, xv), frequency_Hz, settle_s, whole_cycles, harmonics, check=False)
    return _with_exact_residual(fit, t, xv)


def _with_exact_residual(fit: SineFit, t: np.ndarray, x: np.ndarray) -> SineFit:
    """Second pass over the window: the one-pass residual has a floor of ~sqrt(eps) * rms(x)."""
    i0 = int(np.searchsorted(t, fit.window_s[0], side="left"))
    ss = sum(float(np.sum((xc - fit.evaluate(tc)) ** 2)) for tc, xc in chunks(t[i0:], x[i0:]))
    return replace(fit, residual_rms=math.sqrt(ss / fit.samples_used))


def sine_fit_chunks(
    parts: Iterable[tuple[np.ndarray, np.ndarray]],
    frequency_Hz: float,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
    harmonics: int = 1,
) -> SineFit:
    """:func:`sine_fit` over an iterator of ``(t_s, x)`` chunks (e.g. blocks read from an HDF5
    log), holding only one cycle of samples in memory. Gives the same result as ``sine_fit``
    on the concatenated arrays, to rounding, except that ``residual_rms`` comes from the normal
    equations in one pass (floor ~1e-8 of the signal's rms about its first sample)."""
    return _fit_stream(parts, frequency_Hz, settle_s, whole_cycles, harmonics, check=True)


def _windowed(
    x: np.ndarray, t_s: np.ndarray | None, frequency_Hz: float | None, settle_s: float, whole_cycles: bool
) -> np.ndarray:
    if t_s is None:
        xv = np.asarray(x, dtype=float)
        if xv.ndim != 1 or xv.size == 0 or not np.isfinite(xv).all():
            raise AnalysisError("x must be a non-empty 1-D array of finite samples")
        return xv
    t, xv = check_series(t_s, x, names=("x",))
    return xv[window_slice(t, frequency_Hz, settle_s, whole_cycles)[0]]


def peak_to_peak(
    x: np.ndarray,
    t_s: np.ndarray | None = None,
    frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
) -> float:
    """max(x) - min(x), over the whole-cycle window when ``t_s`` and ``frequency_Hz`` are given."""
    w = _windowed(x, t_s, frequency_Hz, settle_s, whole_cycles)
    return float(w.max() - w.min())


def half_peak_to_peak(
    x: np.ndarray,
    t_s: np.ndarray | None = None,
    frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
) -> float:
    """Amplitude as half the peak-to-peak value (what an oscilloscope reading gives)."""
    return 0.5 * peak_to_peak(x, t_s, frequency_Hz, settle_s, whole_cycles)


@dataclass(frozen=True, slots=True)
class TrackingError:
    """Force error e = F - F_c over the window: its sine amplitude at the test frequency, rms, max."""

    amplitude: float
    phase_rad: float
    rms: float
    max_abs: float
    fit: SineFit


def tracking_error(
    t_s: np.ndarray,
    force: np.ndarray,
    command: np.ndarray,
    frequency_Hz: float,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
    harmonics: int = 1,
) -> TrackingError:
    """Residual of the force about its command at the disturbance/command frequency (paper
    section 6 quotes the force amplitude on the car body with a zero command)."""
    t, fv, cv = check_series(t_s, force, command, names=("force", "command"))
    sl, _ = window_slice(t, frequency_Hz, settle_s, whole_cycles)
    fit = _fit_stream(
        ((tc, fc - cc) for tc, fc, cc in chunks(t, fv, cv)),
        frequency_Hz,
        settle_s,
        whole_cycles,
        harmonics,
        check=False,
    )
    ss, ss_fit, mx = 0.0, 0.0, 0.0
    for tc, fc, cc in chunks(t[sl], fv[sl], cv[sl]):
        e = fc - cc
        ss += float(e @ e)
        ss_fit += float(np.sum((e - fit.evaluate(tc)) ** 2))
        mx = max(mx, float(np.abs(e).max()))
    n = sl.stop - sl.start
    return TrackingError(
        amplitude=fit.amplitude,
        phase_rad=fit.phase_rad,
        rms=math.sqrt(ss / n),
        max_abs=mx,
        fit=replace(fit, residual_rms=math.sqrt(ss_fit / n)),
    )
