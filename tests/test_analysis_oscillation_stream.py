"""The streamed oscillation figures (rig.analysis.oscillation_stream) against the array form."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.analysis import AnalysisError
from rig.analysis.oscillation import oscillation
from rig.analysis.oscillation_stream import SPECTRUM_SEGMENT_S, OscillationStream, oscillation_chunks

FS = 1000.0


def signal_of(n: int, f: float, seed: int, t0: float = 0.0, tone_N: float = 0.0, mean_N: float = 0.0):
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(n) / FS
    e = mean_N + 3000.0 * np.sin(2 * np.pi * f * t + 0.3) + rng.normal(0.0, 40.0, n)
    e += tone_N * np.sin(2 * np.pi * 78.0 * t)
    return t, e


def streamed(t, e, cuts, block, **kw):
    s = OscillationStream(block_samples=block, **kw)
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        s.push(t[a:b], e[a:b])
    return s.result(), s


def random_cuts(n: int, rng: np.random.Generator) -> list[int]:
    inner = np.unique(rng.integers(1, n, size=int(rng.integers(0, 40)))) if n > 1 else np.array([], int)
    return [0, *inner.tolist(), n]


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(300, 12000),
    f=st.sampled_from([0.5, 1.0, 2.0, 8.0, 20.0]),
    tone=st.sampled_from([0.0, 600.0]),
    mean=st.floats(-40e3, 40e3),
    t0=st.floats(0.0, 500.0),
    block=st.integers(1, 3000),
    seed=st.integers(0, 2**16),
)
def test_the_stream_gives_the_array_figures(n, f, tone, mean, t0, block, seed):
    """Every chunking and block size: raw half peak-to-peak exact, high-frequency rms to 1e-9,
    the flag the same, the dominant frequency the same while the window fits one spectrum."""
    t, e = signal_of(n, f, seed, t0, tone, mean)
    if (t[-1] - t[0] + 1 / FS) * f < 1.0:
        return  # less than a cycle: the array form refuses it (tested below)
    ref = oscillation(t, e, f, 0.0, False)
    got, s = streamed(t, e, random_cuts(n, np.random.default_rng(seed)), block, test_frequency_Hz=f)
    assert got.raw_half_peak_to_peak == ref.raw_half_peak_to_peak
    assert got.hf_rms == pytest.approx(ref.hf_rms, rel=1e-9, abs=1e-12 * (abs(mean) + 3000.0))
    assert got.flagged == ref.flagged and got.band_low_Hz == ref.band_low_Hz
    if tone and n <= SPECTRUM_SEGMENT_S * FS:
        assert got.dominant_Hz == pytest.approx(ref.dominant_Hz, abs=1e-9)


def traced_peak(t, e, chunk: int = 65536):
    s = OscillationStream(0.5)
    tracemalloc.start()
    for a in range(0, t.size, chunk):
        s.push(t[a : a + chunk], e[a : a + chunk])
    got = s.result()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return got, peak


def test_a_long_window_keeps_its_memory_and_finds_the_tone():
    """Twenty minutes of chunks hold no more than two: the stream's memory does not grow with the
    window; the rms matches the array form and the dominant frequency is the tone, to 0.25 Hz bins."""
    t, e = signal_of(1_200_000, 0.5, 5, tone_N=400.0)
    got, peak = traced_peak(t, e)
    _, peak_short = traced_peak(t[:200_000], e[:200_000])
    assert peak < peak_short + 0.5e6 and peak < 8e6  # the window itself is 9.6 MB
    ref = oscillation(t, e, 0.5, 0.0, False)
    assert got.hf_rms == pytest.approx(ref.hf_rms, rel=1e-9)
    assert got.flagged and ref.flagged
    assert got.frequency_Hz == pytest.approx(78.0, abs=0.25)


def test_short_windows_are_the_array_form_itself():
    t, e = signal_of(120, 20.0, 2, tone_N=500.0)
    assert oscillation_chunks([(t[:50], e[:50]), (t[50:], e[50:])], 20.0) == oscillation(t, e, 20.0, 0.0, False)


def test_a_band_above_nyquist_measures_nothing():
    t, e = signal_of(5000, 100.0, 3)
    got = oscillation_chunks([(t, e)], 100.0)
    assert math.isnan(got.hf_rms) and not got.flagged and got.dominant_Hz is None
    assert got.raw_half_peak_to_peak == pytest.approx(0.5 * (e.max() - e.min()))


def test_bad_chunks_are_named_with_their_index_in_the_stream():
    t, e = signal_of(2000, 1.0, 4)
    s = OscillationStream(1.0)
    s.push(t[:1000], e[:1000])
    bad = e[1000:].copy()
    bad[7] = math.nan
    with pytest.raises(AnalysisError, match=r"x\[1007\] = nan"):
        s.push(t[1000:], bad)
    s = OscillationStream(1.0)
    s.push(t[:1000], e[:1000])
    with pytest.raises(AnalysisError, match=r"t_s\[1000\].*increase strictly"):
        s.push(t[999:], e[999:])
    with pytest.raises(AnalysisError, match="at least 4"):
        oscillation_chunks([(t[:3], e[:3])])
    with pytest.raises(AnalysisError, match="fewer than one whole cycle"):
        oscillation_chunks([(t, e)], 0.2)
    with pytest.raises(AnalysisError, match="threshold"):
        OscillationStream(threshold=-1.0)
