"""Synchronous (cycle) averaging: the waveform of one period, averaged over whole cycles.

The paper reads oscillation amplitudes off time histories as "+/- X" (half the peak-to-peak of
the wave). On measured signals a raw peak-to-peak also counts the noise; averaging whole cycles
of a signal at a known frequency first keeps everything locked to the disturbance (harmonics
included) and divides uncorrelated noise by the square root of the number of cycles. What noise
is left in the averaged wave would still bias its peak-to-peak upwards (the extremes of 200 noisy
bins), so the wave is kept to its first ``HARMONICS`` harmonics before it is read: the
disturbance's own distortion lives there, bin-to-bin noise does not.
"""

from __future__ import annotations

import numpy as np

from rig.analysis.window import AnalysisError, check_frequency, check_series, window_slice


def cycle_average(
    t_s: np.ndarray, x: np.ndarray, frequency_Hz: float, settle_s: float = 0.0, bins: int = 200
) -> np.ndarray:
    """Mean waveform over the whole cycles after ``settle_s``, sampled in ``bins`` phase bins."""
    f = check_frequency(frequency_Hz)
    t, xv = check_series(t_s, x, names=("x",))
    if bins < 4:
        raise AnalysisError(f"bins = {bins!r}: need at least 4 phase bins")
    sl, _cycles = window_slice(t, f, settle_s, whole_cycles=True)
    tw, xw = t[sl], xv[sl]
    phase = np.mod((tw - tw[0]) * f, 1.0)
    idx = np.minimum((phase * bins).astype(np.int64), bins - 1)
    sums = np.bincount(idx, weights=xw, minlength=bins)
    counts = np.bincount(idx, minlength=bins)
    if (counts == 0).any():
        raise AnalysisError(f"{bins} phase bins at {f:g} Hz leave some bins empty: sample faster or use fewer bins")
    return sums / counts


HARMONICS = 10  # harmonics of the disturbance kept in the averaged wave (20 Hz for a 2 Hz test)


def smooth_waveform(wave: np.ndarray, harmonics: int = HARMONICS) -> np.ndarray:
    """The averaged wave keeping only its mean and first ``harmonics`` harmonics."""
    spec = np.fft.rfft(np.asarray(wave, dtype=float))
    spec[harmonics + 1 :] = 0.0
    return np.fft.irfft(spec, n=len(wave))


def waveform_amplitude(wave: np.ndarray, harmonics: int = HARMONICS) -> float:
    """Half the peak-to-peak of a cycle-averaged wave after keeping its first harmonics."""
    smooth = smooth_waveform(wave, harmonics)
    return 0.5 * float(smooth.max() - smooth.min())


def oscillation_amplitude(
    t_s: np.ndarray,
    x: np.ndarray,
    frequency_Hz: float,
    settle_s: float = 0.0,
    bins: int = 200,
    harmonics: int = HARMONICS,
) -> float:
    """Half the peak-to-peak of the cycle-averaged waveform: the paper's "+/-" amplitude."""
    return waveform_amplitude(cycle_average(t_s, x, frequency_Hz, settle_s, bins), harmonics)
