"""Transducer read-out: the A/D converter and noise applied to the transducer states.

The transducers' dynamics are states of the physics (rig.plant.physics); here their outputs are
sampled once per control period, given seeded Gaussian noise, and quantised by a 16-bit A/D over
each transducer's range (section 4: 16-bit A/D and D/A).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rig.plant.physics import S_PSV, S_SP1, S_SP2, S_SPOS, S_SVEL

# Order of the measured channels in the arrays below.
MEASURED = ("p1", "p2", "velocity", "position", "supply_pressure")
_SOURCES = np.array([S_SP1, S_SP2, S_SVEL, S_SPOS, S_PSV])


def quantise(value: float, lo: float, hi: float, bits: int) -> float:
    """The value an A/D of ``bits`` over [lo, hi] reports: nearest code, saturating at the ends."""
    levels = (1 << bits) - 1
    code = round((value - lo) / (hi - lo) * levels)
    code = min(max(code, 0), levels)
    return lo + code * (hi - lo) / levels


def quantise_bipolar(value: float, full_scale: float, bits: int) -> float:
    """A two's-complement converter over +/- full_scale: zero is a code, the ends saturate."""
    top = (1 << (bits - 1)) - 1
    code = min(max(round(value / full_scale * top), -top - 1), top)
    return code * full_scale / top


class NoiseSource:
    """Seeded standard-normal draws in blocks, so a run is the same for the same seed."""

    def __init__(self, seed: int, width: int, block: int = 4096) -> None:
        self._rng = np.random.default_rng(seed)
        self._width = width
        self._block = block
        self._buf = self._rng.standard_normal((block, width))
        self._i = 0

    def next(self) -> np.ndarray:
        if self._i >= self._block:
            self._buf = self._rng.standard_normal((self._block, self._width))
            self._i = 0
        row = self._buf[self._i]
        self._i += 1
        return row


@njit(cache=True)
def _read_out(
    x: np.ndarray,
    sources: np.ndarray,
    noise: np.ndarray,
    std: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    extra: np.ndarray,
    levels: float,
    out: np.ndarray,
) -> None:
    for i in range(sources.shape[0]):
        v = x[sources[i]] + noise[i] * std[i] + extra[i]
        code = np.floor((v - lo[i]) / (hi[i] - lo[i]) * levels + 0.5)
        code = min(max(code, 0.0), levels)
        out[i] = lo[i] + code * (hi[i] - lo[i]) / levels


class ReadOut:
    """Transducer outputs -> noisy, quantised readings, in MEASURED order."""

    def __init__(self, std: np.ndarray, lo: np.ndarray, hi: np.ndarray, bits: int) -> None:
        self.std = np.asarray(std, dtype=float)
        self.lo = np.asarray(lo, dtype=float)
        self.hi = np.asarray(hi, dtype=float)
        self.levels = float((1 << bits) - 1)
        self.out = np.zeros(len(MEASURED))
        self.extra = np.zeros(len(MEASURED))

    def read(self, x: np.ndarray, noise: np.ndarray) -> np.ndarray:
        _read_out(x, _SOURCES, noise, self.std, self.lo, self.hi, self.extra, self.levels, self.out)
        return self.out
