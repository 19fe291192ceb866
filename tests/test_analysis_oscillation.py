"""High-frequency rms, raw half peak-to-peak and the oscillation flag (rig.analysis.oscillation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis import AnalysisError
from rig.analysis.oscillation import band_floor_Hz, high_frequency, oscillation

FS = 1000.0


def _t(seconds: float) -> np.ndarray:
    return np.arange(int(seconds * FS)) / FS


def test_band_floor_is_30_Hz_or_five_times_the_test_frequency():
    assert band_floor_Hz(None) == 30.0
    assert band_floor_Hz(2.0) == 30.0
    assert band_floor_Hz(10.0) == 50.0
    assert band_floor_Hz(60.0) == 300.0


def test_a_78_Hz_limit_cycle_under_a_1_Hz_test_is_measured_and_flagged():
    t = _t(4.0)
    e = 900.0 * np.sin(2 * np.pi * 1.0 * t) + 300.0 * np.sin(2 * np.pi * 3.0 * t) + 500.0 * np.sin(2 * np.pi * 78.0 * t)
    osc = oscillation(t, e, test_frequency_Hz=1.0)
    assert osc.hf_rms == pytest.approx(500.0 / math.sqrt(2.0), rel=0.02)
    assert osc.flagged
    assert osc.frequency_Hz == pytest.approx(78.0, abs=0.5)
    assert osc.raw_half_peak_to_peak == pytest.approx(0.5 * (e.max() - e.min()))


def test_content_locked_to_the_test_stays_out_of_the_band():
    t = _t(4.0)
    e = sum(1000.0 / k * np.sin(2 * np.pi * k * 1.5 * t + k) for k in range(1, 6))  # up to 7.5 Hz
    osc = oscillation(t, e, test_frequency_Hz=1.5)
    assert osc.hf_rms < 1.0
    assert not osc.flagged
    assert osc.frequency_Hz is None


def test_the_band_moves_up_with_the_test_frequency():
    t = _t(2.0)
    below = 400.0 * np.sin(2 * np.pi * 25.0 * t)  # an octave below the 50 Hz edge: the filter passes 0.4 %
    above = 400.0 * np.sin(2 * np.pi * 100.0 * t)
    assert high_frequency(t, below, band_floor_Hz(10.0)).rms < 0.05 * 400.0
    assert high_frequency(t, above, band_floor_Hz(10.0)).rms == pytest.approx(400.0 / math.sqrt(2), rel=0.03)


def test_white_noise_rms_follows_the_band_share_of_its_power():
    rng = np.random.default_rng(3)
    t = _t(20.0)
    e = rng.normal(0.0, 50.0, t.size)
    hf = high_frequency(t, e, 100.0)
    assert hf.rms == pytest.approx(50.0 * math.sqrt(1.0 - 100.0 / 500.0), rel=0.03)


def test_threshold_decides_the_flag():
    t = _t(2.0)
    e = 150.0 * np.sin(2 * np.pi * 90.0 * t)  # rms 106 N
    assert oscillation(t, e, threshold=100.0).flagged
    assert not oscillation(t, e, threshold=120.0).flagged


def test_a_band_above_nyquist_measures_nothing():
    t = _t(1.0)
    hf = high_frequency(t, np.sin(2 * np.pi * 5 * t), 480.0)
    assert math.isnan(hf.rms)
    assert not oscillation(t, np.sin(2 * np.pi * 5 * t), test_frequency_Hz=100.0).flagged


def test_whole_cycle_window_after_settling():
    t = _t(3.0)
    e = np.where(t < 1.0, 2000.0 * np.sin(2 * np.pi * 120.0 * t), 0.0) + np.sin(2 * np.pi * 2 * t)
    assert oscillation(t, e, test_frequency_Hz=2.0, settle_s=0.0).flagged
    late = oscillation(t, e, test_frequency_Hz=2.0, settle_s=1.2)
    assert not late.flagged
    assert late.raw_half_peak_to_peak == pytest.approx(1.0, rel=0.01)


@pytest.mark.parametrize("kw", [{"threshold": 0.0}, {"threshold": math.nan}, {"band_low_Hz": -1.0}])
def test_bad_arguments_are_named(kw):
    t = _t(1.0)
    with pytest.raises(AnalysisError, match=next(iter(kw))):
        oscillation(t, np.zeros_like(t), **kw)
