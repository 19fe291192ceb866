"""Streaming accumulators fed block by block, so a report's memory does not grow with the log.

Each takes ``push(...)`` for successive blocks of rows and gives its result at the end. They
compute what the array functions of :mod:`rig.analysis` compute on the same rows (the tests
check that), for the quantities that module has no chunked form of.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rig.analysis import AnalysisError
from rig.analysis.cycles import waveform_amplitude

ENVELOPE_COLUMNS = 1200  # about one per pixel column of a time-history figure
CYCLE_BINS = 200  # as rig.analysis.cycles.cycle_average


@dataclass(frozen=True)
class Trace:
    """A decimated time history: per column the mean time and the min and max of the signal."""

    t_s: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    decimated: bool

    def polyline(self) -> tuple[np.ndarray, np.ndarray]:
        """x, y that draw the min/max envelope as one line (min to max within each column)."""
        if not self.decimated:
            return self.t_s, self.lo
        return np.repeat(self.t_s, 2), np.column_stack([self.lo, self.hi]).ravel()


class EnvelopeSet:
    """Min/max per column of several channels over ``total_rows`` rows (raw when they are few)."""

    def __init__(self, total_rows: int, names: Sequence[str], columns: int = ENVELOPE_COLUMNS) -> None:
        self.total = max(int(total_rows), 1)
        self.names = tuple(names)
        self.raw = self.total <= 2 * columns
        self.columns = self.total if self.raw else columns
        self._tsum = np.zeros(self.columns)
        self._count = np.zeros(self.columns, dtype=np.int64)
        self._lo = {n: np.full(self.columns, np.nan) for n in self.names}
        self._hi = {n: np.full(self.columns, np.nan) for n in self.names}

    def push(self, row0: int, t: np.ndarray, values: Mapping[str, np.ndarray]) -> None:
        n = t.size
        if n == 0:
            return
        rows = row0 + np.arange(n, dtype=np.int64)
        cols = np.minimum(rows * self.columns // self.total, self.columns - 1)
        starts = np.concatenate([[0], np.flatnonzero(np.diff(cols)) + 1])
        ucols = cols[starts]
        counts = np.diff(np.concatenate([starts, [n]]))
        self._tsum[ucols] += np.add.reduceat(np.nan_to_num(t), starts)
        self._count[ucols] += counts
        for name in self.names:
            x = values.get(name)
            if x is None:
                continue
            self._lo[name][ucols] = np.fmin(self._lo[name][ucols], np.fmin.reduceat(x, starts))
            self._hi[name][ucols] = np.fmax(self._hi[name][ucols], np.fmax.reduceat(x, starts))

    def trace(self, name: str) -> Trace:
        used = self._count > 0
        t = self._tsum[used] / self._count[used]
        return Trace(t, self._lo[name][used], self._hi[name][used], not self.raw)

    def has(self, name: str) -> bool:
        return name in self._lo and bool(np.isfinite(self._lo[name]).any())


class CycleAverage:
    """The mean waveform over whole cycles in phase bins, phase from the first sample pushed:
    rig.analysis.cycles.cycle_average of the same rows (when they hold whole cycles).

    Several channels sampled together share one phase computation: ``push(t, {name: x})``."""

    def __init__(self, frequency_Hz: float, names: Sequence[str], bins: int = CYCLE_BINS) -> None:
        self.f = float(frequency_Hz)
        self.bins = bins
        self.names = tuple(names)
        self._t0: float | None = None
        self._sums = {n: np.zeros(bins) for n in self.names}
        self._counts = {n: np.zeros(bins, dtype=np.int64) for n in self.names}
        self.bad = dict.fromkeys(self.names, 0)

    def push(self, t: np.ndarray, values: Mapping[str, np.ndarray]) -> None:
        if t.size == 0:
            return
        if self._t0 is None:
            self._t0 = float(t[0])
        phase = np.mod((t - self._t0) * self.f, 1.0)
        idx = np.minimum((phase * self.bins).astype(np.int64), self.bins - 1)
        counts = np.bincount(idx, minlength=self.bins)
        for name in self.names:
            x = values.get(name)
            if x is None:
                continue
            s = np.bincount(idx, weights=x, minlength=self.bins)
            if not np.isfinite(s).all():
                self.bad[name] += int(np.count_nonzero(~np.isfinite(x)))
            self._sums[name] += s
            self._counts[name] += counts

    def waveform(self, name: str) -> np.ndarray:
        if self.bad[name]:
            raise AnalysisError(f"{self.bad[name]} samples are not finite (NaN or inf): no cycle average")
        if (self._counts[name] == 0).any():
            raise AnalysisError(f"{self.bins} phase bins at {self.f:g} Hz leave some bins empty: too few samples")
        return self._sums[name] / self._counts[name]

    def amplitude(self, name: str) -> float:
        """Half the peak-to-peak of the cycle-averaged waveform (the paper's "+/-" reading), as
        rig.analysis.cycles.oscillation_amplitude reads it."""
        return waveform_amplitude(self.waveform(name))


class Moments:
    """Count, mean, rms, min, max and max |x| of a signal (non-finite samples counted apart)."""

    def __init__(self, track_abs: bool = False) -> None:
        self.track_abs = track_abs  # mean |x| costs a pass: only when asked for
        self.n = 0
        self.bad = 0
        self._sum = 0.0
        self._sumsq = 0.0
        self._abssum = 0.0
        self.min = math.inf
        self.max = -math.inf

    def push(self, x: np.ndarray) -> None:
        total = float(x.sum())
        if not math.isfinite(total):  # a NaN or inf somewhere (a finite sum means none)
            ok = np.isfinite(x)
            self.bad += int(x.size - np.count_nonzero(ok))
            x = x[ok]
            total = float(x.sum())
        if x.size == 0:
            return
        self.n += x.size
        self._sum += total
        self._sumsq += float(x @ x)
        if self.track_abs:
            self._abssum += float(np.abs(x).sum())
        self.min = min(self.min, float(x.min()))
        self.max = max(self.max, float(x.max()))

    @property
    def mean(self) -> float:
        return self._sum / self.n if self.n else math.nan

    @property
    def rms(self) -> float:
        return math.sqrt(self._sumsq / self.n) if self.n else math.nan

    @property
    def mean_abs(self) -> float:
        """Mean of |x|: rig.analysis.mean_abs_flow over the same rows (needs ``track_abs``)."""
        return self._abssum / self.n if self.n and self.track_abs else math.nan

    @property
    def max_abs(self) -> float:
        return max(abs(self.min), abs(self.max)) if self.n else math.nan


class Buffer:
    """Rows of a few channels kept in memory for the analyses that need whole arrays (ramp,
    sweep), up to ``max_rows``; beyond that the buffer is marked ``overflowed`` and stops growing."""

    def __init__(self, names: Sequence[str], max_rows: int) -> None:
        self.names = tuple(names)
        self.max_rows = max_rows
        self.rows = 0
        self.overflowed = False
        self._parts: dict[str, list[np.ndarray]] = {n: [] for n in self.names}

    def push(self, values: Mapping[str, np.ndarray]) -> None:
        n = next(iter(values.values())).size if values else 0
        if self.overflowed or n == 0:
            return
        if self.rows + n > self.max_rows:
            self.overflowed = True
            self._parts = {k: [] for k in self.names}
            return
        for k in self.names:
            self._parts[k].append(np.array(values[k], dtype=float, copy=True))
        self.rows += n

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.concatenate(v) if v else np.empty(0) for k, v in self._parts.items()}
