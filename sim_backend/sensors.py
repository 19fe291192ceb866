"""Transducer read-out and converters: the A/D and D/A the I/O node puts around the plant.

The transducers' dynamics are states of the physics (rig.plant.physics); here their outputs are
sampled once per control period, given seeded Gaussian noise, and quantised by a 16-bit A/D over
each transducer's range; the valve command goes out through a 16-bit D/A (section 4: 16-bit A/D
and D/A). The converters are compiled scalar functions, called from the I/O node's compiled step
(sim_backend.io_node) and usable from Python.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from rig.channels import SENSOR_CHANNELS
from rig.plant.physics import S_PSV, S_SP1, S_SP2, S_SPOS, S_SVEL

# The measured channels, in rig.channels.SENSOR_CHANNELS order (that of their fields in a Sample).
N_MEASURED = len(SENSOR_CHANNELS)
# The transducer state each channel reads, as separate constants so compiled code needs no global array.
SOURCE_P1, SOURCE_P2, SOURCE_VELOCITY, SOURCE_POSITION, SOURCE_SUPPLY = S_SP1, S_SP2, S_SVEL, S_SPOS, S_PSV

# Columns of a noise row: one standard-normal draw per measured channel, then one for noise bursts.
NOISE_BURST = N_MEASURED
NOISE_WIDTH = N_MEASURED + 1
NOISE_BLOCK_ROWS = 4096


@njit(cache=True)
def source_state(channel: int) -> int:
    """The plant state (rig.plant.physics S_*) the transducer of measured ``channel`` outputs."""
    if channel == 0:
        return SOURCE_P1
    if channel == 1:
        return SOURCE_P2
    if channel == 2:
        return SOURCE_VELOCITY
    if channel == 3:
        return SOURCE_POSITION
    return SOURCE_SUPPLY


@njit(cache=True)
def quantise(value: float, lo: float, hi: float, levels: float) -> float:
    """The value an A/D with ``levels`` + 1 codes over [lo, hi] reports: nearest code (halves up),
    saturating at the ends."""
    code = np.floor((value - lo) / (hi - lo) * levels + 0.5)
    code = min(max(code, 0.0), levels)
    return lo + code * (hi - lo) / levels


@njit(cache=True)
def quantise_bipolar(value: float, full_scale: float, top: float) -> float:
    """A two's-complement converter over +/- full_scale with codes -top-1..top (top = 2^(bits-1) - 1):
    zero is a code, halves round to even (as Python's round), the ends saturate."""
    code = np.rint(value / full_scale * top)
    code = min(max(code, -top - 1.0), top) + 0.0  # + 0.0: a code of -0 is the code 0
    return code * full_scale / top


def adc_levels(bits: int) -> float:
    """Highest code of an unsigned ``bits`` A/D."""
    return float((1 << bits) - 1)


def dac_top(bits: int) -> float:
    """Highest code of a two's-complement ``bits`` D/A."""
    return float((1 << (bits - 1)) - 1)


class NoiseBlocks:
    """Seeded standard-normal draws, NOISE_BLOCK_ROWS rows at a time into one reused buffer.

    A seed gives the same numbers whatever the block size: consecutive blocks of a numpy Generator
    are the draws of one long call, so a batch may draw a whole segment at once and agree.
    """

    def __init__(self, seed: int, width: int = NOISE_WIDTH, rows: int = NOISE_BLOCK_ROWS) -> None:
        self._rng = np.random.default_rng(seed)
        self.rows = np.empty((rows, width))
        self.refill()

    def refill(self) -> None:
        """Overwrite the buffer with the next draws."""
        self._rng.standard_normal(out=self.rows)
