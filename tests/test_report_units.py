"""Pieces of rig.report: streaming accumulators against rig.analysis on arrays, segments found
without events (procedure timing, detection from the signals), pairing across logs, and a real
simulated run through the supervisor."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_report_synth import DT, PROCEDURE, RESIDUAL_N, make_signals, write_log

from rig.analysis import AnalysisError, mean_abs_flow, sine_fit, sine_fit_chunks
from rig.analysis.cycles import cycle_average, waveform_amplitude
from rig.logs import open_log
from rig.report.accumulators import CycleAverage, EnvelopeSet, Moments
from rig.report.metrics import analyse_log
from rig.report.pairing import find_pairs
from rig.report.paper import force_key, frequency_key, span_measures
from rig.report.pull_feed import PullFeed

REPO = Path(__file__).resolve().parents[1]


def splits(n: int, cuts: list[int]) -> list[tuple[int, int]]:
    edges = sorted({0, n, *[c % (n + 1) for c in cuts]})
    return list(zip(edges[:-1], edges[1:], strict=True))


@given(
    n=st.integers(1, 3000),
    columns=st.integers(1, 40),
    cuts=st.lists(st.integers(0, 3000), max_size=8),
    seed=st.integers(0, 1000),
)
def test_envelope_is_min_and_max_per_column_however_the_rows_are_chunked(n, columns, cuts, seed) -> None:
    x = np.random.default_rng(seed).normal(size=n)
    t = np.arange(n) * 1e-3
    env = EnvelopeSet(n, ["x"], columns=columns)
    for a, b in splits(n, cuts):
        env.push(a, t[a:b], {"x": x[a:b]})
    tr = env.trace("x")
    if n <= 2 * columns:
        assert not tr.decimated
        np.testing.assert_array_equal(tr.lo, x)
        np.testing.assert_array_equal(tr.t_s, t)
        return
    col = np.arange(n) * columns // n
    np.testing.assert_array_equal(tr.lo, [x[col == c].min() for c in range(columns)])
    np.testing.assert_array_equal(tr.hi, [x[col == c].max() for c in range(columns)])
    np.testing.assert_allclose(tr.t_s, [t[col == c].mean() for c in range(columns)], rtol=1e-12, atol=1e-15)
    xs, ys = tr.polyline()
    assert xs.size == ys.size == 2 * columns


@pytest.mark.parametrize("f", [0.5, 2.0, 3.125, 3.1])
def test_cycle_average_streamed_equals_rig_analysis(f: float) -> None:
    rng = np.random.default_rng(3)
    k = 4
    t = 10.0 + np.arange(int(round(k / f / DT))) * DT
    x = 3.0 + 2.0 * np.sin(2 * np.pi * f * t + 0.3) + 0.4 * np.sin(4 * np.pi * f * t) + rng.normal(0, 0.01, t.size)
    ca = CycleAverage(f, ["x"])
    for a, b in splits(t.size, [777, 1500, 2222, 3999]):
        ca.push(t[a:b], {"x": x[a:b]})
    ref = cycle_average(t, x, f)
    amp = waveform_amplitude(ref)
    if (1 / f / DT).is_integer():  # whole cycles are whole numbers of samples: the same rows, the same result
        np.testing.assert_allclose(ca.waveform("x"), ref, rtol=1e-12)
        assert ca.amplitude("x") == pytest.approx(amp, rel=1e-12)
    else:  # rig.analysis keeps 3 whole cycles of these 3.999: agree closely
        assert ca.amplitude("x") == pytest.approx(amp, rel=2e-3)


def test_cycle_average_refuses_non_finite_samples() -> None:
    t = np.arange(2000) * DT
    x = np.sin(2 * np.pi * t)
    x[5] = np.nan
    ca = CycleAverage(1.0, ["x"])
    ca.push(t, {"x": x})
    with pytest.raises(AnalysisError, match="not finite"):
        ca.amplitude("x")


def test_moments_match_numpy_and_count_bad_samples() -> None:
    x = np.random.default_rng(1).normal(2.0, 3.0, 10_000)
    x[[10, 20]] = [np.nan, np.inf]
    m = Moments(track_abs=True)
    for a, b in splits(x.size, [100, 5000, 9999]):
        m.push(x[a:b])
    ok = x[np.isfinite(x)]
    assert m.bad == 2 and m.n == ok.size
    assert m.mean == pytest.approx(ok.mean(), rel=1e-12)
    assert m.rms == pytest.approx(np.sqrt(np.mean(ok**2)), rel=1e-12)
    assert m.max_abs == np.abs(ok).max() and m.min == ok.min() and m.max == ok.max()
    t = np.arange(ok.size) * DT
    assert m.mean_abs == pytest.approx(mean_abs_flow(t, ok), rel=1e-12)
    assert math.isnan(Moments().mean_abs)


def test_pull_feed_gives_sine_fit_chunks_result_and_its_errors() -> None:
    t = np.arange(20_000) * DT
    x = 5.0 * np.sin(2 * np.pi * 2.0 * t + 0.7) + 1.0
    feed = PullFeed(lambda parts: sine_fit_chunks(parts, 2.0))
    for a, b in splits(t.size, [1000, 1001, 13_000]):
        feed.push((t[a:b], x[a:b]))
    fit = feed.result()
    ref = sine_fit(t, x, 2.0)
    assert fit.amplitude == pytest.approx(ref.amplitude, rel=1e-12)
    assert fit.phase_rad == pytest.approx(ref.phase_rad, abs=1e-12)

    def fails_at_once(parts):
        next(iter(parts))
        raise AnalysisError("refused")

    bad = PullFeed(fails_at_once)
    for _ in range(50):  # more than the queue holds: pushing to a failed analysis never blocks
        bad.push((t[:10], x[:10]))
    with pytest.raises(AnalysisError, match="refused"):
        bad.result()


# --- segments without events ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("logs")
    s = make_signals()
    return {
        "synth": s,
        "events": write_log(d / "events.h5", s),
        "procedure": write_log(d / "procedure.h5", s, events=False),
        "signals": write_log(d / "signals.h5", s, events=False, procedure=False, truth=False),
    }


def analyse(path: Path):
    with open_log(path) as log:
        return analyse_log(log, path, "0" * 64, path.stem)


def test_procedure_timed_by_running_cycles_gives_the_same_segments(logs) -> None:
    by_events, by_procedure = analyse(logs["events"]), analyse(logs["procedure"])
    assert by_procedure.segment_source == "procedure, timed by running cycles"
    assert [s.span.name for s in by_procedure.spans] == [s.span.name for s in by_events.spans]
    for a, b in zip(by_events.spans, by_procedure.spans, strict=True):
        assert b.span.t_start_s == pytest.approx(a.span.t_start_s, abs=DT / 2)
        assert b.span.t_end_s == pytest.approx(a.span.t_end_s, abs=DT / 2)
        for key in ("residual_force_N", "dp_amplitude_Pa", "ramp_max_error_N", "bandwidth_3dB_Hz"):
            assert b.figures.get(key) == a.figures.get(key)
    assert [v["passed"] for v in by_procedure.acceptance] == [v["passed"] for v in by_events.acceptance]


def test_segments_detected_from_the_signals(logs) -> None:
    r = analyse(logs["signals"])
    assert r.segment_source == "detected from the signals"
    dist = [s for s in r.spans if s.span.kind == "sine_disturbance"]
    assert len(dist) == 2
    assert [s.figures["compensation_fraction"] > 0.5 for s in dist] == [False, True]
    for s, name in zip(dist, ("(a) compensation off", "(b) compensation on"), strict=True):
        assert s.span.parameters["frequency_Hz"] == pytest.approx(2.0, rel=1e-3)
        assert s.figures["residual_force_N"] == pytest.approx(RESIDUAL_N[name], rel=0.05)
        assert s.info["flow_source"] == "actuator area x measured velocity"
    pairs, _ = find_pairs([r])
    assert len(pairs) == 1 and pairs[0].figures["reduction_factor"] == pytest.approx(8.0, rel=0.1)
    ramps = [s for s in r.spans if s.span.kind == "ramp"]
    assert ramps and ramps[0].span.parameters["force_N"] == pytest.approx(20000.0, rel=1e-3)
    assert ramps[0].figures["ramp_max_error_N"] is not None


def test_python_procedure_sine_parameters_are_measured(tmp_path: Path) -> None:
    s = make_signals()
    s.procedure_text = "def procedure(config):\n    yield from ()\n"  # a Python procedure: not rebuilt
    r = analyse(write_log(tmp_path / "py.h5", s))
    assert r.segment_source.startswith("segment events; sine parameters measured")
    (on,) = [x for x in r.spans if x.span.name == "(b) compensation on"]
    assert on.figures["frequency_Hz"] == pytest.approx(2.0, rel=1e-3)
    assert on.figures["residual_force_N"] == pytest.approx(RESIDUAL_N["(b) compensation on"], rel=0.05)
    assert r.acceptance == []  # no limits stated anywhere


def one_disturbance(comp: bool) -> str:
    head = PROCEDURE.split("[[segment]]")[0]
    return (
        head
        + f"""
[[segment]]
kind = "sine_disturbance"
name = "{"(b) compensation on" if comp else "(a) compensation off"}"
amplitude_m = 0.0125
frequency_Hz = 1.0
cycles = 5
speed_compensation = {"true" if comp else "false"}
"""
    )


def test_pairs_form_across_logs_and_feed_the_paper_table(tmp_path: Path) -> None:
    off = analyse(write_log(tmp_path / "off.h5", make_signals(one_disturbance(False))))
    on = analyse(write_log(tmp_path / "on.h5", make_signals(one_disturbance(True))))
    pairs, unpaired = find_pairs([off, on])
    assert unpaired == [] and len(pairs) == 1
    p = pairs[0]
    assert p.off[0] is off and p.on[0] is on and p.case.frequency_Hz == 1.0 and p.case.force_N == 0.0
    assert p.figures["reduction_factor"] == pytest.approx(8.0, rel=0.05)
    keys = dict(span_measures(on.spans[0]))
    assert set(keys) == {"residual_N_0N_1Hz_comp", "dp_MPa_0N_1Hz_comp"}
    assert dict(span_measures(off.spans[0])) == {"residual_N_0N_1Hz_nocomp": off.spans[0].figures["residual_force_N"]}


def test_paper_keys() -> None:
    assert [force_key(x) for x in (0.0, 320.0, -100.0, 33000.0, 32600.0, 55000.0)] == [
        "0N",
        "0N",
        "0N",
        "33kN",
        "33kN",
        "55kN",
    ]
    assert [frequency_key(x) for x in (0.5, 2.0, 1.0000001, 0.49999)] == ["0.5Hz", "2Hz", "1Hz", "0.5Hz"]


# --- a real simulated run ---------------------------------------------------------------------------


def test_real_simulated_run_through_the_supervisor(tmp_path: Path, cfg) -> None:
    from rig.analysis.cycles import oscillation_amplitude
    from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
    from rig.logs import LogWriter, RunInfo, config_as_dict
    from rig.procedure.acceptance import evaluate
    from rig.procedure.loader import load_procedure
    from rig.supervisor import Supervisor
    from sim_backend.backend import SimBackend

    proc = load_procedure(REPO / "procedures" / "paper" / "fig12_0N_2Hz.toml", cfg)
    sup = Supervisor(cfg, SimBackend(cfg, seed=3))
    sub = sup.stream.subscribe("log", maxsize=100_000)
    path = tmp_path / "fig12.h5"
    w = LogWriter(
        path,
        RunInfo(
            test_name=proc.name,
            procedure_name=proc.name,
            procedure_text=proc.text,
            config_text=cfg.text,
            config_parsed=config_as_dict(cfg),
            backend="sim",
            seed=3,
        ),
        channels=CONTROL_CHANNELS,
        truth_channels=TRUTH_CHANNELS,
    )
    w.start(sub)
    result = sup.run(proc.open(cfg))
    sup.close()
    w.close("completed" if result.ok else "stopped", result.reason)
    r = analyse(path)
    assert r.segment_source == "segment events"
    assert [s.span.name for s in r.spans] == [s.name for s in proc.segments]
    pairs, _ = find_pairs([r])
    assert len(pairs) == 1 and pairs[0].figures["reduction_factor"] > 2.0
    with open_log(path) as log:
        ch = log.channels
        t, dp, f, fc = ch["time"].values, ch["dp"].values, ch["force"].values, ch["force_command"].values
        seg_events = [e for e in log.events if e.kind == "segment"]
    for s in r.spans:
        if s.span.kind == "sine_disturbance":
            a, b = s.figures["window_start_s"], s.figures["window_end_s"]
            rows = (t >= a - DT / 2) & (t < b - DT / 2)
            assert s.figures["dp_amplitude_Pa"] == pytest.approx(
                oscillation_amplitude(t[rows], dp[rows], 2.0), rel=1e-9
            )
    # acceptance as rig.procedure.acceptance judges the whole arrays
    idx = np.full(t.size, -1)
    bounds = [e.time_s for e in seg_events] + [r.spans[-1].span.t_end_s]
    for i in range(len(seg_events)):
        idx[(t >= bounds[i] - DT / 2) & (t < bounds[i + 1] - DT / 2)] = i
    ref = evaluate(proc.acceptance, [s.name for s in proc.segments], idx, t, fc, f)
    assert [(v["segment"], v["passed"]) for v in r.acceptance] == [(v.segment, v.passed) for v in ref]
    assert [v["residual_force_N"] for v in r.acceptance] == pytest.approx([v.residual_force_N for v in ref], rel=1e-12)
