"""Acceptance criteria on what a scope shows: raw half peak-to-peak, high-frequency rms, no oscillation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis.oscillation import oscillation
from rig.config import load_config
from rig.errors import ProcedureError
from rig.procedure.acceptance import AcceptanceTracker, Criterion, evaluate
from rig.procedure.loader import loads

FS = 1000.0
CFG = load_config()


def rows(seconds: float, f: float, tone_N: float, seed: int = 1, mean_N: float = 20000.0):
    """Force command and force of a segment: a sine command, the force a little off it, and a
    78 Hz limit cycle of ``tone_N`` on top."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * FS)) / FS
    fc = mean_N + 5000.0 * np.sin(2 * np.pi * f * t)
    force = fc + 400.0 * np.sin(2 * np.pi * f * t + 0.5) + rng.normal(0.0, 30.0, t.size)
    force += tone_N * np.sin(2 * np.pi * 78.0 * t)
    return t, fc, force


def judge(crit: Criterion, t, fc, force, f: float | None = None, block: int = 50):
    """A tracker fed the way rig run feeds it: one segment, blocks of ``block`` rows."""
    tr = AcceptanceTracker((crit,))
    i = tr.start_segment("seg", float(t[0]), f)
    for a in range(0, t.size, block):
        tr.add(i, t[a : a + block], fc[a : a + block], force[a : a + block])
    (v,) = tr.verdicts()
    return v


def test_no_oscillation_fails_a_limit_cycle_and_names_its_frequency():
    t, fc, force = rows(3.0, 1.0, tone_N=800.0)
    v = judge(Criterion(no_oscillation=True), t, fc, force, 1.0)
    assert not v.passed and v.oscillating is True
    assert v.oscillation_Hz == pytest.approx(78.0, abs=0.5)
    assert "oscillates at 78" in v.message and "> 100 N" in v.message
    clean = judge(Criterion(no_oscillation=True), *rows(3.0, 1.0, tone_N=0.0), 1.0)
    assert clean.passed and clean.oscillating is False and clean.oscillation_Hz is None


def test_the_figures_are_those_of_rig_analysis_on_the_rows_after_settling():
    t, fc, force = rows(4.0, 2.0, tone_N=300.0)
    crit = Criterion(max_hf_rms_N=1000.0, max_raw_half_peak_to_peak_N=5000.0, settle_s=0.5)
    v = judge(crit, t, fc, force, 2.0, block=37)
    keep = t >= 0.5 - 1e-9
    e = force[keep] - fc[keep]
    ref = oscillation(t[keep], e, None, band_low_Hz=30.0)
    assert v.hf_rms_N == pytest.approx(ref.hf_rms, rel=1e-9)
    assert v.raw_half_peak_to_peak_N == pytest.approx(ref.raw_half_peak_to_peak)
    assert v.residual_force_N == pytest.approx(np.abs(e).max())
    assert v.passed


@pytest.mark.parametrize(
    ("crit", "passes", "words"),
    [
        (Criterion(max_hf_rms_N=500.0), True, "rms above 30 Hz"),
        (Criterion(max_hf_rms_N=300.0), False, "rms above 30 Hz = 354 N > 300 N"),
        (Criterion(max_raw_half_peak_to_peak_N=2000.0), True, "raw half peak-to-peak"),
        (Criterion(max_raw_half_peak_to_peak_N=500.0), False, "raw half peak-to-peak = 9"),
    ],
)
def test_each_limit_decides(crit, passes, words):
    v = judge(crit, *rows(3.0, 1.0, tone_N=500.0), 1.0)  # 354 N rms above 30 Hz
    assert v.passed is passes and words in v.message


def test_the_band_follows_the_segment_frequency():
    """A 20 Hz test: its own 60 Hz harmonic lies below the 100 Hz band floor, and is not an oscillation."""
    t = np.arange(3000) / FS
    fc = 5000.0 * np.sin(2 * np.pi * 20.0 * t)
    force = fc + 600.0 * np.sin(2 * np.pi * 60.0 * t)
    crit = Criterion(no_oscillation=True)
    assert judge(crit, t, fc, force, 20.0).passed
    assert not judge(crit, t, fc, force, None).passed  # read as a hold: 60 Hz is above 30 Hz


def test_a_band_above_nyquist_cannot_be_checked_and_fails():
    t, fc, force = rows(2.0, 1.0, tone_N=0.0)
    v = judge(Criterion(no_oscillation=True), t, fc, force, 100.0)  # a sweep to 100 Hz: band from 500 Hz
    assert not v.passed and "no band left" in v.message and v.oscillating is None


def test_non_finite_samples_make_the_high_frequency_limit_fail_not_pass():
    t, fc, force = rows(2.0, 1.0, tone_N=0.0)
    force[700] = math.nan
    v = judge(Criterion(max_hf_rms_N=1e6, max_residual_force_N=1e6), t, fc, force, 1.0)
    assert not v.passed and "1 non-finite samples" in v.message
    assert math.isfinite(v.residual_force_N)  # the peak leaves the bad sample out, as before


def test_evaluate_all_at_once_agrees_with_the_tracker():
    t, fc, force = rows(4.0, 1.0, tone_N=250.0)
    idx = np.where(t < 2.0, 0, 1)
    crit = (Criterion(no_oscillation=True, oscillation_threshold_N=150.0), Criterion(max_hf_rms_N=10.0))
    got = evaluate(crit, ["a", "b"], idx, t, fc, force, [1.0, 1.0])
    assert [v.passed for v in got] == [False, False, False, False]
    a = judge(crit[0], t[idx == 0], fc[idx == 0], force[idx == 0], 1.0)
    assert got[0].hf_rms_N == pytest.approx(a.hf_rms_N, rel=1e-12)


def test_the_keys_load_from_a_procedure_file():
    text = (
        '[[segment]]\nkind = "hold"\nname = "h"\nduration_s = 1\n'
        '[[acceptance]]\nsegment = "h"\nno_oscillation = true\noscillation_threshold_N = 250\n'
        "max_hf_rms_N = 400\nmax_raw_half_peak_to_peak_N = 900\n"
    )
    (c,) = loads(text, "t.toml", CFG).acceptance
    assert (c.no_oscillation, c.oscillation_threshold_N, c.max_hf_rms_N, c.max_raw_half_peak_to_peak_N) == (
        True,
        250.0,
        400,
        900,
    )
    assert "no oscillation (high-frequency rms <= 250 N)" in c.describe()
    with pytest.raises(ProcedureError, match=r"acceptance\[0\].no_oscillation = 'yes': expected true or false"):
        loads(text.replace("no_oscillation = true", 'no_oscillation = "yes"'), "t.toml", CFG)
    with pytest.raises(ProcedureError, match=r"oscillation_threshold_N = 0: allowed > 0 N"):
        loads(text.replace("oscillation_threshold_N = 250", "oscillation_threshold_N = 0"), "t.toml", CFG)
    with pytest.raises(ProcedureError, match="needs a limit"):
        loads(text.replace("no_oscillation = true", "no_oscillation = false").split("max_hf")[0], "t.toml", CFG)
