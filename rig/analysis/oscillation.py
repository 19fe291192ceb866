"""What a scope shows and a cycle average hides: high-frequency content and a flag for oscillation.

A residual read from the cycle-averaged wave keeps only what is locked to the test frequency: a
limit cycle of the force loop at 78 Hz averages away. So beside it, every sine segment is given
the raw half peak-to-peak of the force error (what a scope reading gives) and the rms of the force
error above a band floor, ``max(30 Hz, 5 x test frequency)``: above the test's own harmonics that
matter, below the 1 kHz loop's Nyquist frequency. When that rms passes a threshold (100 N by
default, well above the transducer noise of the demonstrator: 2 x 5 kPa x 2.8e-3 m^2 = 20 N rms
unfiltered) the segment is flagged as oscillating, with the strongest frequency in the band.

The filter is a 4th-order Butterworth high-pass run forwards and backwards (zero phase), the
response a measuring instrument's high-pass would give without its phase lag. docs/analysis.md
defines each figure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal

from rig.analysis.window import AnalysisError, check_series, window_slice

BAND_FLOOR_HZ = 30.0  # lowest edge of the high-frequency band (the loop's own resonances lie above)
BAND_FACTOR = 5.0  # the band starts at this multiple of the test frequency when that is higher
OSCILLATION_THRESHOLD_N = 100.0  # high-frequency rms of F - F_c that flags a segment as oscillating
FILTER_ORDER = 4
MAX_BAND_FRACTION = 0.9  # of the Nyquist frequency: above this edge nothing is left to measure


def band_floor_Hz(
    test_frequency_Hz: float | None, floor_Hz: float = BAND_FLOOR_HZ, factor: float = BAND_FACTOR
) -> float:
    """Lower edge of the high-frequency band for a test at ``test_frequency_Hz`` (None: no test frequency)."""
    f = 0.0 if test_frequency_Hz is None or not math.isfinite(test_frequency_Hz) else abs(test_frequency_Hz)
    return max(floor_Hz, factor * f)


@dataclass(frozen=True, slots=True)
class HighFrequency:
    """Content of a signal above ``band_low_Hz`` over the analysis window."""

    rms: float  # rms above the band edge (signal units); nan when the band lies above MAX_BAND_FRACTION of Nyquist
    band_low_Hz: float
    dominant_Hz: float | None  # strongest frequency above the band edge, None when there is nothing to measure
    samples: int


def high_frequency(
    t_s: np.ndarray,
    x: np.ndarray,
    band_low_Hz: float,
    frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
) -> HighFrequency:
    """The rms of ``x`` above ``band_low_Hz`` (zero-phase Butterworth high-pass) and its strongest
    frequency, over the whole-cycle window of ``frequency_Hz`` after ``settle_s`` (all samples after
    ``settle_s`` when no frequency is given)."""
    t, xv = check_series(t_s, x, names=("x",))
    if not math.isfinite(band_low_Hz) or band_low_Hz <= 0.0:
        raise AnalysisError(f"band_low_Hz = {band_low_Hz!r}: must be a finite frequency > 0 Hz")
    sl, _ = window_slice(t, frequency_Hz, settle_s, whole_cycles)
    tw, xw = t[sl], xv[sl]
    n = tw.size
    if n < 4:
        raise AnalysisError(f"{n} samples in the window: need at least 4 to filter")
    dt = (tw[-1] - tw[0]) / (n - 1)
    nyquist = 0.5 / dt
    if band_low_Hz >= MAX_BAND_FRACTION * nyquist:
        return HighFrequency(math.nan, band_low_Hz, None, n)
    sos = signal.butter(FILTER_ORDER, band_low_Hz, btype="highpass", fs=1.0 / dt, output="sos")
    pad = min(n - 1, math.ceil(3.0 / (band_low_Hz * dt)))  # three periods of the band edge: its transient
    hp = signal.sosfiltfilt(sos, xw - xw.mean(), padlen=pad)
    rms = float(np.sqrt(np.mean(hp * hp)))
    spec = np.abs(np.fft.rfft(hp * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, dt)
    band = freqs >= band_low_Hz
    dominant = float(freqs[band][int(np.argmax(spec[band]))]) if band.any() and rms > 0.0 else None
    return HighFrequency(rms, band_low_Hz, dominant, n)


@dataclass(frozen=True, slots=True)
class Oscillation:
    """A scope's view of a segment's force error e = F - F_c beside the cycle-averaged residual."""

    raw_half_peak_to_peak: float  # 0.5 (max e - min e) over the window, noise and all
    hf_rms: float  # rms of e above band_low_Hz
    band_low_Hz: float
    dominant_Hz: float | None
    threshold: float
    flagged: bool  # hf_rms > threshold: the loop oscillates

    @property
    def frequency_Hz(self) -> float | None:
        """The oscillation's frequency when flagged."""
        return self.dominant_Hz if self.flagged else None


def oscillation(
    t_s: np.ndarray,
    error: np.ndarray,
    test_frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
    threshold: float = OSCILLATION_THRESHOLD_N,
    band_low_Hz: float | None = None,
) -> Oscillation:
    """Raw half peak-to-peak, high-frequency rms and the oscillation flag of a force error ``error``
    (F - F_c, N) over the whole-cycle window of the test frequency after ``settle_s``."""
    if not math.isfinite(threshold) or threshold <= 0.0:
        raise AnalysisError(f"threshold = {threshold!r}: must be a finite rms > 0")
    band = band_floor_Hz(test_frequency_Hz) if band_low_Hz is None else band_low_Hz
    hf = high_frequency(t_s, error, band, test_frequency_Hz, settle_s, whole_cycles)
    t, e = check_series(t_s, error, names=("error",))
    sl, _ = window_slice(t, test_frequency_Hz, settle_s, whole_cycles)
    ew = e[sl]
    half = 0.5 * float(ew.max() - ew.min())
    flagged = bool(math.isfinite(hf.rms) and hf.rms > threshold)
    return Oscillation(half, hf.rms, hf.band_low_Hz, hf.dominant_Hz, threshold, flagged)
