"""Synchronous (cycle) averaging: the waveform of one period, averaged over whole cycles.

The paper reads oscillation amplitudes off time histories as "+/- X" (half the peak-to-peak of
the wave). On measured signals a raw peak-to-peak also counts the noise; averaging whole cycles
of a signal at a known frequency first keeps everything locked to the disturbance (harmonics
included) and divides uncorrelated noise by the square root of the number of cycles.
"""

from __future__ import annotations

import numpy as np

from rig.analysis.window import AnalysisError, check_frequency, check_series, window_slice


def cycle_average(t_s: np.ndarray, x: np.ndarray, frequency_Hz: float, settle_s: float = 0.0,
                  bins: int = 200) -> np.ndarray:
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


def oscillation_amplitude(t_s: np.ndarray, x: np.ndarray, frequency_Hz: float, settle_s: float = 0.0,
                          bins: int = 200) -> float:
    """Half the peak-to-peak of the cycle-averaged waveform: the paper's "+/-" amplitude."""
    wave = cycle_average(t_s, x, frequency_Hz, settle_s, bins)
    return 0.5 * float(wave.max() - wave.min())
