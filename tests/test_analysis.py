"""Tests for rig.analysis: each function against synthetic signals with a known answer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import optimize, signal

from rig.analysis import (
    AnalysisError,
    StepWindow,
    bandwidth_3dB,
    flow_from_velocity,
    frequency_response,
    half_peak_to_peak,
    mean_abs_flow,
    mean_flow,
    peak_to_peak,
    phase_at,
    ramp_metrics,
    sine_fit,
    sine_fit_chunks,
    tracking_error,
)
from rig.errors import RigError

FS_HZ = 1000.0


def _t(duration_s: float, fs_Hz: float = FS_HZ) -> np.ndarray:
    return np.arange(round(duration_s * fs_Hz)) / fs_Hz


def _wrap(phase_rad: float) -> float:
    return (phase_rad + math.pi) % (2 * math.pi) - math.pi


# --- sine fit -------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(
    amplitude=st.floats(1e-2, 1e4),
    frequency_Hz=st.floats(0.1, 50.0),
    phase_rad=st.floats(-math.pi, math.pi),
    offset=st.floats(-1e5, 1e5),
    seed=st.integers(0, 2**32 - 1),
)
def test_sine_fit_recovers_amplitude_phase_offset_under_noise(amplitude, frequency_Hz, phase_rad, offset, seed):
    # >= 2000 samples with noise at 1 % of the amplitude: the fit's standard error is
    # 0.01*A*sqrt(2/n) <= 3e-4*A, so 5e-3 is > 15 standard errors (never flaky).
    t = _t(max(2.0, 3.0 / frequency_Hz))
    noise = 0.01 * amplitude * np.random.default_rng(seed).standard_normal(t.size)
    x = offset + amplitude * np.sin(2 * np.pi * frequency_Hz * t + phase_rad) + noise
    fit = sine_fit(t, x, frequency_Hz)
    assert fit.amplitude == pytest.approx(amplitude, rel=5e-3)
    assert abs(_wrap(fit.phase_rad - phase_rad)) < 5e-3
    assert fit.offset == pytest.approx(offset, abs=5e-3 * amplitude + 1e-9 * abs(offset))
    assert fit.residual_rms == pytest.approx(0.01 * amplitude, rel=0.1)
    assert fit.cycles_used == math.floor(fit.cycles_used) >= 1


def test_whole_cycle_window_is_the_last_whole_cycles_after_settling():
    t = _t(10.0)
    x = np.sin(2 * np.pi * 1.3 * t)
    fit = sine_fit(t, x, 1.3, settle_s=0.7)
    # 9.3 s remain after settling: 12 whole cycles of 1/1.3 s = 9.2308 s, ending at the last sample.
    assert fit.cycles_used == 12.0
    assert fit.samples_used == round(12 / 1.3 * FS_HZ)
    assert fit.window_s[1] == t[-1]
    assert fit.window_s[0] >= 0.7
    assert sine_fit(t, x, 1.3, settle_s=0.7, whole_cycles=False).samples_used == t.size - 700


def test_whole_cycles_keep_an_unmodelled_harmonic_out_of_the_fundamental():
    # Over whole cycles the 2nd harmonic is orthogonal to the fundamental; over 1.7 cycles it leaks.
    t = _t(1.7)
    theta = 2 * np.pi * 1.0 * t
    x = np.sin(theta + 0.4) + 0.3 * np.sin(2 * theta)
    assert sine_fit(t, x, 1.0).amplitude == pytest.approx(1.0, abs=1e-9)
    assert abs(sine_fit(t, x, 1.0, whole_cycles=False).amplitude - 1.0) > 1e-2
    fit2 = sine_fit(t, x, 1.0, whole_cycles=False, harmonics=2)
    assert fit2.amplitude == pytest.approx(1.0, abs=1e-9)
    assert fit2.harmonic_amplitudes[1] == pytest.approx(0.3, abs=1e-9)


def test_harmonics_fit_reports_each_harmonic_and_the_fundamental():
    t = _t(4.0)
    theta = 2 * np.pi * 2.0 * t
    x = 5.0 + 2.0 * np.sin(theta + 1.0) + 0.5 * np.sin(2 * theta - 0.7) + 0.2 * np.sin(3 * theta + 2.5)
    fit = sine_fit(t, x, 2.0, harmonics=3)
    assert (fit.amplitude, fit.phase_rad, fit.offset) == pytest.approx((2.0, 1.0, 5.0), abs=1e-9)
    assert fit.harmonic_amplitudes == pytest.approx((2.0, 0.5, 0.2), abs=1e-9)
    assert fit.harmonic_phases_rad == pytest.approx((1.0, -0.7, 2.5), abs=1e-9)
    assert fit.residual_rms < 1e-9
    np.testing.assert_allclose(fit.evaluate(t), x, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(
    cuts=st.lists(st.integers(0, 7000), max_size=12),
    settle_s=st.floats(0.0, 2.0),
    whole=st.booleans(),
    harmonics=st.integers(1, 3),
)
def test_chunked_fit_equals_unchunked(cuts, settle_s, whole, harmonics):
    t = _t(7.0)
    x = 1e4 + 300 * np.sin(2 * np.pi * 0.7 * t + 0.3) + 20 * np.sin(2 * np.pi * 1.4 * t)
    x += np.random.default_rng(3).standard_normal(t.size)
    edges = [0, *sorted(cuts), t.size]
    parts = ((t[a:b], x[a:b]) for a, b in zip(edges[:-1], edges[1:], strict=True))
    whole_fit = sine_fit(t, x, 0.7, settle_s, whole, harmonics)
    chunk_fit = sine_fit_chunks(parts, 0.7, settle_s, whole, harmonics)
    assert chunk_fit.samples_used == whole_fit.samples_used
    assert chunk_fit.window_s == whole_fit.window_s
    assert chunk_fit.cycles_used == pytest.approx(whole_fit.cycles_used, rel=1e-12)
    for name in ("amplitude", "phase_rad", "offset"):
        assert getattr(chunk_fit, name) == pytest.approx(getattr(whole_fit, name), rel=1e-9, abs=1e-9)
    # sine_fit takes a second pass for its residual; the one-pass form agrees to sqrt(eps)-ish
    assert chunk_fit.residual_rms == pytest.approx(whole_fit.residual_rms, rel=1e-5)


def test_peak_to_peak_over_whole_cycles_after_settling():
    t = _t(6.0)
    x = 2.0 * np.sin(2 * np.pi * 1.0 * t) + 10.0 * (t < 0.5)  # a start-up spike the settling drops
    assert peak_to_peak(x) == pytest.approx(14.0, abs=1e-3)
    assert peak_to_peak(x, t, 1.0, settle_s=0.5) == pytest.approx(4.0, abs=1e-3)
    assert half_peak_to_peak(x, t, 1.0, settle_s=0.5) == pytest.approx(2.0, abs=1e-3)


def test_tracking_error_is_the_force_residual_about_its_command():
    # Paper section 6: 1.7 kN force ripple at 0.5 Hz on top of a 33 kN steady command.
    t = _t(12.0)
    command = 33000.0 + 0.0 * t
    noise = 5.0 * np.random.default_rng(0).standard_normal(t.size)
    force = command + 1700.0 * np.sin(2 * np.pi * 0.5 * t - 0.9) + noise
    err = tracking_error(t, force, command, 0.5, settle_s=1.0)
    assert err.amplitude == pytest.approx(1700.0, rel=1e-3)
    assert err.phase_rad == pytest.approx(-0.9, abs=1e-3)
    assert err.rms == pytest.approx(1700.0 / math.sqrt(2), rel=1e-3)
    assert 1700.0 < err.max_abs < 1730.0
    assert err.fit.offset == pytest.approx(0.0, abs=1.0)
    assert err.fit.residual_rms == pytest.approx(5.0, rel=0.05)


# --- errors ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda t, x: sine_fit(t, x, 0.3), "fewer than one whole cycle"),
        (lambda t, x: sine_fit(t, x, 1.0, settle_s=1.6), "fewer than one whole cycle"),
        (lambda t, x: sine_fit(t, x, 1.0, settle_s=5.0), "drops every sample"),
        (lambda t, x: sine_fit(t, x[:-1], 1.0), "lengths must match"),
        (lambda t, x: sine_fit(t, np.where(t > 1, np.nan, x), 1.0), "x[1001] = nan"),
        (lambda t, x: sine_fit(t, x, 0.0), "frequency_Hz = 0.0"),
        (lambda t, x: sine_fit(t, x, -2.0), "must be a finite frequency > 0"),
        (lambda t, x: sine_fit(t, x, 1.0, harmonics=0), "harmonics = 0"),
        (lambda t, x: sine_fit(t, x, 200.0, harmonics=3), "Nyquist"),
        (lambda t, x: sine_fit(t[::-1], x, 1.0), "times must increase"),
        (lambda t, x: sine_fit_chunks([(t[10:], x[10:]), (t[:10], x[:10])], 1.0), "after the previous chunk"),
        (lambda t, x: sine_fit_chunks([], 1.0), "no samples"),
        (lambda t, x: flow_from_velocity(x, 0.0), "area_m2 = 0.0"),
    ],
)
def test_bad_inputs_raise_analysis_error_with_a_clear_message(call, message):
    t = _t(2.5)
    x = np.sin(2 * np.pi * t)
    with pytest.raises(AnalysisError) as info:
        call(t, x)
    assert message in str(info.value)
    assert isinstance(info.value, RigError) and isinstance(info.value, ValueError)


# --- frequency response ---------------------------------------------------------------------------

FN_HZ, ZETA = 8.0, 0.5
WN = 2 * np.pi * FN_HZ
PLANT = signal.lti([WN**2], [1.0, 2 * ZETA * WN, WN**2])


def _plant_H(f_Hz: np.ndarray) -> np.ndarray:
    """Analytic response of the second-order plant, times the sinc^2(f/fs) gain that lsim's
    piecewise-linear interpolation of a sampled sine adds (0.3 % at 30 Hz, zero phase)."""
    s = 2j * np.pi * np.asarray(f_Hz)
    return WN**2 / (s**2 + 2 * ZETA * WN * s + WN**2) * np.sinc(np.asarray(f_Hz) / FS_HZ) ** 2


def _analytic_bandwidth_Hz() -> float:
    return optimize.brentq(lambda f: 20 * np.log10(abs(_plant_H(f))) + 3.0, 1.0, 50.0)


def test_stepped_sine_of_a_second_order_plant_gives_analytic_gain_phase_and_bandwidth():
    freqs = np.geomspace(1.0, 30.0, 25)
    pieces, windows, n0 = [], [], 0
    for f in freqs:  # each dwell: 0.5 s settling (12 decay times 1/(zeta*wn)) plus >= 4 cycles
        n = round((0.5 + max(4.0 / f, 1.0)) * FS_HZ)
        pieces.append(np.sin(2 * np.pi * f * np.arange(n) / FS_HZ))
        windows.append(StepWindow(n0 / FS_HZ, (n0 + n - 1) / FS_HZ, float(f)))
        n0 += n
    u = np.concatenate(pieces)
    t = np.arange(u.size) / FS_HZ
    _, y, _ = signal.lsim(PLANT, u, t)
    y = y + 1e-3 * np.random.default_rng(7).standard_normal(y.size)
    fr = frequency_response(t, u, y, windows=[(w.t_start_s, w.t_end_s, w.frequency_Hz) for w in windows], settle_s=0.5)
    h = _plant_H(freqs)
    # Noise 1e-3 on >= 1000 samples: gain standard error <= 1e-3*sqrt(2/1000)/|H| <~ 7e-4 relative.
    np.testing.assert_allclose(fr.gain, np.abs(h), rtol=5e-3)
    np.testing.assert_allclose(fr.phase_deg, np.degrees(np.angle(h)), atol=0.2)
    assert fr.coherence is not None and fr.coherence.min() > 0.999  # noiseless: the fitted sine is all of y
    # Bandwidth: the estimator's part (vs the analytic gain on the same grid) is tiny; the
    # (log f, dB) interpolation over 15 % frequency steps adds < 1 % on this resonant curve.
    bw_grid = bandwidth_3dB(freqs, np.abs(h))
    assert bandwidth_3dB(fr.frequency_Hz, fr.gain) == pytest.approx(bw_grid, rel=2e-3)
    assert bw_grid == pytest.approx(_analytic_bandwidth_Hz(), rel=1e-2)
    assert phase_at(fr.frequency_Hz, fr.phase_deg, FN_HZ) == pytest.approx(-90.0, abs=0.3)


def test_swept_sine_of_a_second_order_plant_gives_analytic_gain_phase_and_bandwidth():
    t = _t(60.0)
    u = signal.chirp(t, 0.5, t[-1], 50.0, method="logarithmic")
    _, y, _ = signal.lsim(PLANT, u, t)
    freqs = np.geomspace(1.0, 30.0, 100)
    fr = frequency_response(t, u, y, freqs, segment_s=4.0)
    h = _plant_H(freqs)
    # The H1 estimate from 4-s segments is biased by the plant's impulse response (decay time
    # 1/(zeta*wn) = 40 ms) leaking across segment edges and by the sweep not being stationary
    # within a segment: ~1 % and ~1 degree here, so the tolerances are 3 % and 2 degrees.
    np.testing.assert_allclose(fr.gain, np.abs(h), rtol=3e-2)
    np.testing.assert_allclose(fr.phase_deg, np.degrees(np.angle(h)), atol=2.0)
    assert fr.coherence is not None and fr.coherence.min() > 0.98
    assert bandwidth_3dB(fr.frequency_Hz, fr.gain) == pytest.approx(_analytic_bandwidth_Hz(), rel=3e-2)


def test_first_order_plant_phase_at_corner_is_minus_45_degrees():
    fc_Hz = 5.0
    t = _t(20.0)
    u = signal.chirp(t, 0.2, t[-1], 40.0, method="logarithmic")
    _, y, _ = signal.lsim(signal.lti([1.0], [1 / (2 * np.pi * fc_Hz), 1.0]), u, t)
    freqs = np.geomspace(0.5, 30.0, 60)
    fr = frequency_response(t, u, y, freqs, segment_s=4.0)
    assert phase_at(fr.frequency_Hz, fr.phase_deg, fc_Hz) == pytest.approx(-45.0, abs=1.5)
    # -3.0 dB (not -3.01) is reached at fc*sqrt(10**0.3 - 1) = 0.9976 fc.
    assert bandwidth_3dB(fr.frequency_Hz, fr.gain) == pytest.approx(fc_Hz * math.sqrt(10**0.3 - 1), rel=3e-2)


def test_bandwidth_and_phase_at_edge_cases():
    f = np.geomspace(1.0, 100.0, 50)
    flat = np.ones_like(f)
    assert bandwidth_3dB(f, flat) is None
    with pytest.raises(AnalysisError, match="below the data"):
        bandwidth_3dB(f, flat, reference_gain=2.0)
    with pytest.raises(AnalysisError, match="strictly increasing"):
        bandwidth_3dB(f[::-1], flat)
    delay_phase = -360.0 * f * 0.01  # 10 ms delay: -360 degrees at 100 Hz
    wrapped = 180.0 - np.mod(180.0 - delay_phase, 360.0)
    assert phase_at(f, wrapped, 70.0) == pytest.approx(-252.0, abs=1.0)
    assert phase_at(f, wrapped, np.array([1.0, 100.0])) == pytest.approx([-3.6, -360.0], abs=1e-9)
    with pytest.raises(AnalysisError, match="within the measured"):
        phase_at(f, wrapped, 200.0)
    t = _t(10.0)
    with pytest.raises(AnalysisError, match="not both"):
        frequency_response(t, t, t, [1.0], windows=[(0.0, 1.0, 1.0)])
    with pytest.raises(AnalysisError, match="estimate covers"):
        frequency_response(t, np.sin(t), np.sin(t), [0.01])


# --- ramp -----------------------------------------------------------------------------------------

T0_S, T1_S, F_N = 0.5, 0.5 + 1.63, 55000.0  # paper figure 8: 0 -> 55 kN in 1.63 s
RATE_N_S = F_N / (T1_S - T0_S)


def _ramp(t: np.ndarray) -> np.ndarray:
    return np.clip((t - T0_S) * RATE_N_S, 0.0, F_N)


def test_ramp_followed_with_a_pure_delay():
    t = _t(4.0)
    delay_s = 0.02
    m = ramp_metrics(t, _ramp(t), _ramp(t - delay_s), T0_S, T1_S, F_N)
    assert m.max_error == pytest.approx(RATE_N_S * delay_s, rel=1e-3)
    assert m.lag_s == pytest.approx(delay_s, rel=1e-3)
    assert m.overshoot_pct == 0.0
    assert m.settling_time_s == pytest.approx(0.0, abs=1e-3)  # inside the 2 % band before the ramp ends
    assert m.step_height == F_N
    d = T1_S - T0_S  # error rises to rate*delay in the first delay, then stays there
    assert m.rms_error == pytest.approx(RATE_N_S * delay_s * math.sqrt((d - delay_s + delay_s / 3) / d), rel=2e-3)


def test_ramp_through_a_first_order_lag():
    tau_s = 0.1
    t = _t(4.0)
    s = np.clip(t - T0_S, 0.0, T1_S - T0_S)
    y = RATE_N_S * (s - tau_s * (1 - np.exp(-s / tau_s)))
    y_end = y[-1]
    y = np.where(t > T1_S, F_N + (y_end - F_N) * np.exp(-(t - T1_S) / tau_s), y)
    m = ramp_metrics(t, _ramp(t), y, T0_S, T1_S, F_N)
    assert m.lag_s == pytest.approx(tau_s, rel=1e-3)
    assert m.max_error == pytest.approx(F_N - y_end, rel=1e-3)
    assert m.overshoot_pct == 0.0
    assert m.settling_time_s == pytest.approx(tau_s * math.log((F_N - y_end) / (0.02 * F_N)), abs=2e-3)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_ramp_overshoot_of_a_damped_ring_in_either_direction(sign):
    t = _t(4.0)
    a, tau_s, w = 0.1 * F_N, 0.15, 2 * np.pi * 3.0
    after = np.clip(t - T1_S, 0.0, None)
    y = _ramp(t) + a * np.exp(-after / tau_s) * np.sin(w * after)
    m = ramp_metrics(t, sign * _ramp(t), sign * y, T0_S, T1_S, sign * F_N)
    s_peak = math.atan(w * tau_s) / w
    assert m.overshoot_pct == pytest.approx(100 * a * math.exp(-s_peak / tau_s) * math.sin(w * s_peak) / F_N, rel=1e-3)
    assert 0.0 < m.settling_time_s <= tau_s * math.log(a / (0.02 * F_N))
    assert m.lag_s == pytest.approx(0.0, abs=1e-9)


def test_ramp_not_settled_in_the_window_reports_none():
    t = _t(4.0)
    m = ramp_metrics(t, _ramp(t), 0.9 * _ramp(t), T0_S, T1_S, F_N, settle_window_s=1.0)
    assert m.settling_time_s is None
    assert m.max_error == pytest.approx(0.1 * F_N, rel=1e-6)
    with pytest.raises(AnalysisError, match="no step"):
        ramp_metrics(t, _ramp(t), _ramp(t), T0_S, T1_S, 0.0)
    with pytest.raises(AnalysisError, match="the log's span"):
        ramp_metrics(t, _ramp(t), _ramp(t), T1_S, T0_S, F_N)


# --- flow -----------------------------------------------------------------------------------------


def test_mean_abs_flow_of_a_sine_is_two_over_pi_of_its_peak():
    t = _t(7.3)  # not a whole number of 0.5-Hz cycles: the window trims to 3 cycles
    q = 1e-3 * np.sin(2 * np.pi * 0.5 * t + 0.2)
    assert mean_abs_flow(t, q, 0.5) == pytest.approx(2 / math.pi * 1e-3, rel=1e-5)
    assert mean_flow(t, q, 0.5) == pytest.approx(0.0, abs=1e-8)
    assert abs(mean_flow(t, q) - 0.0) > 1e-5  # all 7.3 s: a part cycle biases the mean


def test_paper_flow_for_20mm_at_half_a_hertz():
    # Paper section 4: +/-20 mm at 0.5 Hz draws 6.7 l/min on average; actuator area 2.8e-3 m^2.
    t = _t(10.0)
    velocity = 2 * np.pi * 0.5 * 0.020 * np.cos(2 * np.pi * 0.5 * t)
    q = flow_from_velocity(velocity, 2.8e-3)
    assert mean_abs_flow(t, q, 0.5) * 60e3 == pytest.approx(6.7, rel=1e-2)


def test_oscillation_amplitude_reads_a_distorted_wave_and_ignores_noise():
    from rig.analysis.cycles import oscillation_amplitude

    rng = np.random.default_rng(3)
    t = np.arange(0, 4.0, 1e-3)
    wave = 100.0 * np.sin(2 * np.pi * 2.0 * t) + 30.0 * np.sin(2 * np.pi * 6.0 * t + 0.4)
    exact = 0.5 * (wave.max() - wave.min())
    noisy = wave + rng.normal(0.0, 20.0, t.size)
    assert oscillation_amplitude(t, wave, 2.0) == pytest.approx(exact, rel=0.01)
    # noise of a fifth of the amplitude moves the reading by well under its own size
    assert oscillation_amplitude(t, noisy, 2.0) == pytest.approx(exact, rel=0.04)
    raw_half_p2p = 0.5 * (noisy.max() - noisy.min())
    assert raw_half_p2p > 1.3 * exact


def test_chirp_response_reads_a_plant_to_the_top_of_the_sweep_without_end_artefact():
    """A 10-s log chirp 1-60 Hz through the second-order plant, with noise: the band-averaged estimate
    at chirp_points matches the plant to the sweep's top end; coherence in [0, 1], near 1."""
    from rig.analysis import chirp_points, chirp_response

    fs, T = 1000.0, 10.0
    t = np.arange(1, int(T * fs) + 1) / fs
    k = math.log(60.0)
    u = 5000.0 * np.sin(2 * np.pi * T / k * np.expm1(k * t / T))
    _, y, _ = signal.lsim(PLANT, u, t)
    y = y + np.random.default_rng(3).normal(0.0, 50.0, y.size)
    f = chirp_points(1.0, 60.0, 25)
    assert f[0] > 1.0 and f[-1] < 60.0
    fr = chirp_response(t, u, y, f)
    h = _plant_H(f)
    # each point averages H over +/-0.05 decade: on the 40 dB/decade slope above 8 Hz that, and the
    # noise 35 dB under the input there, move it by up to about half a dB
    np.testing.assert_allclose(fr.gain_dB, 20 * np.log10(np.abs(h)), atol=1.0)
    np.testing.assert_allclose(fr.phase_deg, np.degrees(np.angle(h)), atol=3.0)
    assert fr.coherence is not None and (fr.coherence >= 0).all() and (fr.coherence <= 1).all()
    # near 1 where the output stands well above the 50 N noise, lower at the top where the plant's
    # output has fallen 33 dB
    assert fr.coherence[:10].min() > 0.99 and fr.coherence[-1] < 0.95
    with pytest.raises(AnalysisError, match="narrower than one estimation band"):
        chirp_points(10.0, 11.0, 5)
