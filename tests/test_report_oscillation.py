"""The report cannot hide an oscillation: a 78 Hz limit cycle under a cycle-averaged residual that
looks fine is measured, flagged with its frequency, put in red at the top and judged by acceptance."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_report_synth import DT, PROCEDURE, make_signals, write_log

from rig.analysis.oscillation import oscillation
from rig.report.build import build_report

TONE_N = 1500.0  # 78 Hz limit cycle in "(a) compensation off"
TONE_HZ = 78.0
CRITERIA = """
[[acceptance]]
segment = "(a) compensation off"
no_oscillation = true

[[acceptance]]
segment = "(b) compensation on"
no_oscillation = true
max_raw_half_peak_to_peak_N = 1000.0
"""


def with_limit_cycle():
    s = make_signals(PROCEDURE + CRITERIA)
    (a,) = [sp for sp in s.spans if sp[0] == "(a) compensation off"]
    rows = (s.t >= a[2]) & (s.t < a[3])
    s.columns["force"] = s.columns["force"] + np.where(rows, TONE_N * np.sin(2 * np.pi * TONE_HZ * s.t), 0.0)
    return s


@pytest.fixture(scope="module")
def reported(tmp_path_factory: pytest.TempPathFactory):
    d = tmp_path_factory.mktemp("osc")
    s = with_limit_cycle()
    out = d / "out"
    outcome = build_report([write_log(d / "oscillating.h5", s)], out)
    assert outcome.ok, outcome.failures
    data = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return s, data, out


def segment(data: dict, name: str) -> dict:
    (seg,) = [x for x in data["tests"][0]["segments"] if x["name"] == name]
    return seg


def test_every_segment_gets_what_a_scope_shows_as_rig_analysis_computes_it(reported) -> None:
    s, data, _ = reported
    e = s.columns["force"] - s.columns["force_command"]
    for name, kind, t0, t1, seg in s.spans:
        fig = segment(data, name)["figures"]
        if kind == "sine_disturbance":  # the residual's steady window
            a, b = fig["window_start_s"], fig["window_end_s"]
            f = seg.frequency_Hz
        else:  # the whole segment
            a, b = t0, t1
            f = seg.max_frequency_Hz or None
        assert fig["hf_band_low_Hz"] == max(30.0, 5.0 * seg.max_frequency_Hz), name
        rows = (s.t >= a - DT / 2) & (s.t < b - DT / 2)
        ref = oscillation(
            s.t[rows], e[rows], f if kind == "sine_disturbance" else None, band_low_Hz=fig["hf_band_low_Hz"]
        )
        assert fig["raw_half_peak_to_peak_N"] == pytest.approx(ref.raw_half_peak_to_peak, rel=1e-12), name
        if kind == "sweep":  # 5 x 100 Hz lies above 0.9 x Nyquist: nothing to measure
            assert fig["hf_band_low_Hz"] == 500.0 and fig["hf_rms_N"] is None
            assert segment(data, name)["oscillating"] is None
        else:
            assert fig["hf_rms_N"] == pytest.approx(ref.hf_rms, rel=1e-9), name
            assert segment(data, name)["oscillating"] is (name == "(a) compensation off")


def test_the_limit_cycle_is_flagged_with_its_frequency_beside_a_residual_that_hides_it(reported) -> None:
    _, data, _ = reported
    a = segment(data, "(a) compensation off")
    fig = a["figures"]
    assert fig["hf_rms_N"] == pytest.approx(TONE_N / math.sqrt(2), rel=0.03)
    assert fig["oscillation_frequency_Hz"] == pytest.approx(TONE_HZ, abs=0.6)
    # the cycle-averaged residual is 4 kN as before: 1.5 kN at 78 Hz averages away
    assert fig["residual_force_N"] == pytest.approx(4000.0, rel=0.03)
    assert fig["raw_half_peak_to_peak_N"] > fig["residual_force_N"] + 0.8 * TONE_N
    flagged = data["oscillation"]["flagged"]
    assert data["oscillation"]["segments_flagged"] == 1
    assert [(o["segment"], o["window"]) for o in flagged] == [("(a) compensation off", "steady window")]
    assert data["tests"][0]["oscillating_segments"] == [a["index"]]


def test_acceptance_judges_the_oscillation(reported) -> None:
    _, data, out = reported
    by = {v["segment"]: v for v in data["tests"][0]["acceptance"] if v["no_oscillation"]}
    a, b = by["(a) compensation off"], by["(b) compensation on"]
    assert not a["passed"] and a["oscillating"] is True and "oscillates at 78" in a["message"]
    assert a["oscillation_frequency_Hz"] == pytest.approx(TONE_HZ, abs=0.6)
    assert b["passed"] and b["oscillating"] is False and b["raw_half_peak_to_peak_N"] < 1000.0
    with open(out / "acceptance.csv", newline="") as fh:
        table = list(csv.DictReader(fh))
    osc = {r["segment"]: r["oscillating"] for r in table if r["no_oscillation"] == "true"}
    assert osc == {"(a) compensation off": "true", "(b) compensation on": "false"}


def test_the_html_puts_the_flagged_segment_in_red_at_the_top(reported) -> None:
    _, _, out = reported
    html = (out / "report.html").read_text(encoding="utf-8")
    top = html.index('<section id="oscillation" class="oscillation">')
    assert top < html.index('<section id="inputs">')
    block = html[top : html.index("</section>", top)]
    assert "(a) compensation off" in block and '<td class="num">78</td>' in block
    assert "(b) compensation on" not in block
    section = html[html.index('<section id="test-') :]
    assert '<p class="oscillation">segment 1 ((a) compensation off) oscillates at 78 Hz' in section
    row = section[section.index('<tr><td class="fail">1</td>') :]
    assert row.startswith('<tr><td class="fail">1</td><td class="fail">(a) compensation off</td>')


def test_a_clean_log_has_no_oscillation_block(tmp_path: Path) -> None:
    out = tmp_path / "out"
    build_report([write_log(tmp_path / "clean.h5", make_signals())], out)
    data = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert data["oscillation"] == {"segments_flagged": 0, "flagged": []}
    assert 'id="oscillation"' not in (out / "report.html").read_text(encoding="utf-8")
    assert all(s["oscillating"] in (False, None) for s in data["tests"][0]["segments"])
