"""The figures of :func:`rig.analysis.oscillation.oscillation` over streamed chunks, in bounded memory.

A report reads a log once, in blocks, and the live acceptance check sees rows as they arrive;
neither can hold an hour of samples. :class:`OscillationStream` takes ``(t, x)`` chunks of the
window (every sample it is given is analysed: the caller picks the window) and gives what
``oscillation(t, x, f, settle_s=0, whole_cycles=False, ...)`` gives on the concatenated samples:
the raw half peak-to-peak exactly, the high-frequency rms to about 1e-12 of the signal's scale,
the dominant frequency exactly up to ``SPECTRUM_SEGMENT_S`` of samples and from averaged spectra
of segments that long beyond. How, and what it costs: docs/analysis.md ("Streamed").
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
from scipy import signal

from rig.analysis.oscillation import (
    FILTER_ORDER,
    MAX_BAND_FRACTION,
    OSCILLATION_THRESHOLD_N,
    Oscillation,
    band_floor_Hz,
    oscillation,
)
from rig.analysis.window import AnalysisError, check_frequency

START_SAMPLES = 256  # the filter is designed once this many samples (and the edge padding) have arrived
SPECTRUM_SEGMENT_S = 4.0  # longest stretch whose spectrum is taken whole; longer windows average these
BLOCK_SAMPLES = 8192  # filtered samples per backward block
FORGET = 1e-16  # the backward pass of a block starts where the filter has forgotten its start to this


class OscillationStream:
    """Push ``(t, x)`` chunks in time order with :meth:`push`; :meth:`result` gives the
    :class:`~rig.analysis.oscillation.Oscillation` of all samples pushed."""

    def __init__(
        self,
        test_frequency_Hz: float | None = None,
        threshold: float = OSCILLATION_THRESHOLD_N,
        band_low_Hz: float | None = None,
        block_samples: int = BLOCK_SAMPLES,
    ) -> None:
        if not math.isfinite(threshold) or threshold <= 0.0:
            raise AnalysisError(f"threshold = {threshold!r}: must be a finite rms > 0")
        if test_frequency_Hz is not None:
            check_frequency(test_frequency_Hz, "test_frequency_Hz")
        band = band_floor_Hz(test_frequency_Hz) if band_low_Hz is None else float(band_low_Hz)
        if not math.isfinite(band) or band <= 0.0:
            raise AnalysisError(f"band_low_Hz = {band_low_Hz!r}: must be a finite frequency > 0 Hz")
        if block_samples < 1:
            raise AnalysisError(f"block_samples = {block_samples!r}: must be >= 1")
        self.test_frequency_Hz = test_frequency_Hz
        self.threshold = float(threshold)
        self.band_low_Hz = band
        self.block = int(block_samples)
        self.n = 0
        self._t_first = math.nan
        self._t_last = -math.inf
        self._min = math.inf
        self._max = -math.inf
        # the first samples, raw: all of them until the filter starts, then the head that the end
        # re-filters with the edge padding of the whole window
        self._held_t: list[np.ndarray] = []
        self._held_x: list[np.ndarray] = []
        self._held_n = 0
        self._head = -1  # samples to hold (known once the filter starts)
        self._started = False
        self._measure = True  # False: the band lies above MAX_BAND_FRACTION of Nyquist
        self._pending: list[np.ndarray] = []  # forward-filtered samples from index _p0 on, not yet back-filtered
        self._pending_n = 0
        self._p0 = 0
        self._state_at_skip: np.ndarray | None = None  # backward state arriving at index _skip
        self._ss = 0.0
        self._hp_n = 0

    # -- input ---------------------------------------------------------------------------------------
    def push(self, t_s: np.ndarray, x: np.ndarray) -> None:
        t = np.asarray(t_s, dtype=float)
        xv = np.asarray(x, dtype=float)
        if t.ndim != 1 or xv.shape != t.shape:
            raise AnalysisError(f"chunk shapes {t.shape} and {xv.shape}: need two 1-D arrays of one length")
        if t.size == 0:
            return
        for name, a in (("t_s", t), ("x", xv)):
            if not np.isfinite(a).all():
                bad = int(np.flatnonzero(~np.isfinite(a))[0])
                raise AnalysisError(
                    f"{name}[{self.n + bad}] = {float(a[bad])!r}: samples must be finite (no NaN or inf)"
                )
        if not t[0] > self._t_last or (t.size > 1 and not (t[1:] > t[:-1]).all()):
            prev = np.concatenate([[self._t_last], t])
            bad = int(np.flatnonzero(prev[1:] <= prev[:-1])[0])
            raise AnalysisError(f"t_s[{self.n + bad}] = {float(t[bad])!r}: times must increase strictly")
        if self.n == 0:
            self._t_first = float(t[0])
        self._t_last = float(t[-1])
        n0 = self.n
        self.n += t.size
        self._min = min(self._min, float(xv.min()))
        self._max = max(self._max, float(xv.max()))
        if not self._started:
            self._hold(t, xv)
            self._maybe_start()
            return
        if self._held_n < self._head:
            self._hold(t[: self._head - self._held_n], xv[: self._head - self._held_n])
        if self._measure:
            self._forward(xv - self._offset, n0)

    def _hold(self, t: np.ndarray, x: np.ndarray) -> None:
        self._held_t.append(t.copy())
        self._held_x.append(x.copy())
        self._held_n += t.size

    def _maybe_start(self) -> None:
        if self._held_n < START_SAMPLES:
            return
        t = np.concatenate(self._held_t)
        dt = (t[-1] - t[0]) / (t.size - 1)
        pad = math.ceil(3.0 / (self.band_low_Hz * dt))
        if t.size < pad + 1:
            return  # the edge padding needs more samples first
        x = np.concatenate(self._held_x)
        self._held_t, self._held_x = [t], [x]
        self._started = True
        self._measure = self.band_low_Hz < MAX_BAND_FRACTION * 0.5 / dt
        self._head = t.size
        if not self._measure:
            return
        self._sos = signal.butter(FILTER_ORDER, self.band_low_Hz, btype="highpass", fs=1.0 / dt, output="sos")
        self._zi = signal.sosfilt_zi(self._sos)
        slowest = float(np.abs(signal.sos2zpk(self._sos)[1]).max())
        lag = math.ceil(math.log(FORGET) / math.log(slowest)) if 0.0 < slowest < 1.0 else 0
        self._lag = lag
        self._skip = lag  # the first samples' filtered values depend on the edge padding: redone at the end
        self._head = max(t.size, lag + pad + 2)
        self._p0 = lag
        self._offset = float(x.mean())
        self._spectrum = _SpectrumSegments(max(4, round(SPECTRUM_SEGMENT_S / dt)))
        xc = x - self._offset
        self._tail = np.empty(0)
        self._zf = self._start_state(xc, pad)
        self._forward(xc, 0)

    def _start_state(self, xc: np.ndarray, pad: int) -> np.ndarray:
        """The forward filter's state after sosfiltfilt's odd extension at the start."""
        left = 2.0 * xc[0] - xc[pad:0:-1]
        return signal.sosfilt(self._sos, left, zi=self._zi * left[0])[1]

    def _forward(self, xc: np.ndarray, index: int) -> None:
        """Forward-filter centred samples from global ``index`` on; back-filter full blocks."""
        z, self._zf = signal.sosfilt(self._sos, xc, zi=self._zf)
        self._tail = np.concatenate([self._tail, xc])[-(self._head + 2) :]
        if index + z.size <= self._p0:
            return
        z = z[max(0, self._p0 - index) :]
        self._pending.append(z)
        self._pending_n += z.size
        if self._pending_n >= self.block + self._lag:
            p = np.concatenate(self._pending)
            k = p.size - self._lag
            y, state = signal.sosfilt(self._sos, p[::-1], zi=np.zeros_like(self._zi))  # forgotten after lag
            if self._p0 == self._skip:
                self._state_at_skip = state
            self._take(self._p0, y[::-1][:k])
            self._pending = [p[k:]]
            self._pending_n = p.size - k
            self._p0 += k

    def _take(self, index: int, hp: np.ndarray) -> None:
        self._ss += float(hp @ hp)
        self._hp_n += hp.size
        self._spectrum.put(index, hp)

    # -- result --------------------------------------------------------------------------------------
    def result(self) -> Oscillation:
        """The figures of every sample pushed (AnalysisError if they cannot be given)."""
        if self.n < 4:
            raise AnalysisError(f"{self.n} samples in the window: need at least 4 to filter")
        f = self.test_frequency_Hz
        if not self._started or self.n <= self._head:  # short: every sample is held, take it whole
            t, x = np.concatenate(self._held_t), np.concatenate(self._held_x)
            return oscillation(t, x, f, 0.0, False, self.threshold, self.band_low_Hz)
        dt = (self._t_last - self._t_first) / (self.n - 1)
        if f is not None and (self._t_last - self._t_first + dt) * f < 1.0 - 1e-9:
            raise AnalysisError(
                f"{self.n} samples spanning {self._t_last - self._t_first:.6g} s hold fewer than one whole "
                f"cycle of {f:.6g} Hz"
            )
        half = 0.5 * (self._max - self._min)
        if not self._measure:
            return Oscillation(half, math.nan, self.band_low_Hz, None, self.threshold, False)
        held = np.concatenate(self._held_x) - self._offset
        pad = min(self.n - 1, held.size - 1, math.ceil(3.0 / (self.band_low_Hz * dt)))  # as the window gives it
        xt = self._tail
        right = 2.0 * xt[-1] - xt[-2 : -(pad + 2) : -1]  # the odd extension at the end
        zr, _ = signal.sosfilt(self._sos, right, zi=self._zf)
        p = np.concatenate([*self._pending, zr])
        y, state = signal.sosfilt(self._sos, p[::-1], zi=self._zi * p[-1])
        if self._p0 == self._skip:
            self._state_at_skip = state
        self._take(self._p0, y[::-1][: p.size - zr.size])
        self._pending, self._pending_n = [], 0
        # the head again, from sosfiltfilt's start with the padding of the whole window
        zh, _ = signal.sosfilt(self._sos, held[: self._skip], zi=self._start_state(held, pad))
        assert self._state_at_skip is not None
        yh, _ = signal.sosfilt(self._sos, zh[::-1], zi=self._state_at_skip)
        self._take(0, yh[::-1])
        rms = math.sqrt(self._ss / self._hp_n)
        dominant = self._spectrum.dominant(self.n, dt, self.band_low_Hz) if rms > 0.0 else None
        flagged = bool(math.isfinite(rms) and rms > self.threshold)
        return Oscillation(half, rms, self.band_low_Hz, dominant, self.threshold, flagged)


class _SpectrumSegments:
    """Hann spectra of consecutive ``size``-sample segments (by sample index), their power averaged;
    samples may arrive out of order. A stream shorter than one segment is taken whole, as the array
    form takes it."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._open: dict[int, list] = {}  # segment -> [buffer, samples in it]
        self._power: np.ndarray | None = None
        self._window = np.hanning(size)

    def put(self, index: int, hp: np.ndarray) -> None:
        i = 0
        while i < hp.size:
            seg, off = divmod(index + i, self.size)
            take = min(self.size - off, hp.size - i)
            slot = self._open.setdefault(seg, [np.zeros(self.size), 0])
            slot[0][off : off + take] = hp[i : i + take]
            slot[1] += take
            i += take
            if slot[1] == self.size:
                power = np.abs(np.fft.rfft(slot[0] * self._window)) ** 2
                self._power = power if self._power is None else self._power + power
                del self._open[seg]

    def dominant(self, n: int, dt: float, band_low_Hz: float) -> float | None:
        if self._power is None:
            spec = np.abs(np.fft.rfft(self._open[0][0][:n] * np.hanning(n)))
            freqs = np.fft.rfftfreq(n, dt)
        else:
            spec = self._power
            freqs = np.fft.rfftfreq(self.size, dt)
        band = freqs >= band_low_Hz
        return float(freqs[band][int(np.argmax(spec[band]))]) if band.any() else None


def oscillation_chunks(
    parts: Iterable[tuple[np.ndarray, np.ndarray]],
    test_frequency_Hz: float | None = None,
    threshold: float = OSCILLATION_THRESHOLD_N,
    band_low_Hz: float | None = None,
) -> Oscillation:
    """:class:`OscillationStream` over an iterator of ``(t_s, x)`` chunks (every sample analysed)."""
    s = OscillationStream(test_frequency_Hz, threshold, band_low_Hz)
    for t, x in parts:
        s.push(t, x)
    return s.result()
