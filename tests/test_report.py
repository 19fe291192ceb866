"""rig report end to end: numbers against numpy on the same arrays, a well-formed self-contained
HTML file, bad inputs named while the others are reported, and byte-identical regeneration."""

from __future__ import annotations

import base64
import json
import math
import re
from html.parser import HTMLParser
from pathlib import Path

import h5py
import numpy as np
import pytest
from test_report_synth import (
    AREA_M2,
    DT,
    RATE_HZ,
    RESIDUAL_N,
    make_signals,
    write_crashed_log,
    write_log,
)

from rig.analysis import bandwidth_3dB, ramp_metrics
from rig.analysis.cycles import oscillation_amplitude
from rig.cli import EXIT_FAILED, EXIT_OK, main
from rig.report.build import build_report

K_PASSIVE = 232000.0


# --- independent computations (numpy only) ----------------------------------------------------------


def window_rows(t: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Rows of a window as docs/reports.md defines it: t0 - dt/2 <= t < t1 - dt/2."""
    return (t >= t0 - DT / 2) & (t < t1 - DT / 2)


def steady(t0: float, seg) -> tuple[float, float]:
    """Whole full-amplitude cycles after the taper and one more cycle, before the taper out."""
    f, taper = seg.frequency_Hz, seg.taper_cycles
    t_end = t0 + (seg.cycles - taper) / f
    k = math.floor((t_end - t0) * f - (taper + 1) + 1e-9)
    ta = t0 + (taper + 1) / f
    return ta, ta + k / f


def half_p2p_of_cycle_average(t: np.ndarray, x: np.ndarray, f: float, bins: int = 200) -> float:
    phase = np.mod((t - t[0]) * f, 1.0)
    idx = np.minimum((phase * bins).astype(int), bins - 1)
    wave = np.array([x[idx == b].mean() for b in range(bins)])
    spec = np.fft.rfft(wave)  # the documented reading keeps the wave's first 10 harmonics
    spec[11:] = 0.0
    smooth = np.fft.irfft(spec, n=bins)
    return 0.5 * float(smooth.max() - smooth.min())


def lstsq_amplitude(t: np.ndarray, x: np.ndarray, f: float) -> tuple[float, float]:
    w = 2 * np.pi * f * t
    a = np.column_stack([np.ones_like(t), np.sin(w), np.cos(w)])
    c = np.linalg.lstsq(a, x, rcond=None)[0]
    return float(np.hypot(c[1], c[2])), float(np.arctan2(c[2], c[1]))


# --- fixtures ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth():
    return make_signals()


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory, synth):
    d = tmp_path_factory.mktemp("report")
    log = write_log(d / "synthetic.h5", synth)
    out = d / "out"
    outcome = build_report([log], out, paper=True)  # not the paper campaign: its comparison asked for
    assert outcome.ok, outcome.failures
    data = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return {"dir": d, "log": log, "out": out, "data": data, "outcome": outcome}


def segment(data: dict, name: str) -> dict:
    (seg,) = [s for s in data["tests"][0]["segments"] if s["name"] == name]
    return seg


# --- numbers -------------------------------------------------------------------------------------------


def test_disturbance_amplitudes_match_numpy_and_the_physics(report, synth) -> None:
    t, c = synth.t, synth.columns
    for name, kind, t0, _t1, seg in synth.spans:
        if kind != "sine_disturbance":
            continue
        fig = segment(report["data"], name)["figures"]
        ta, tb = steady(t0, seg)
        assert fig["window_start_s"] == pytest.approx(ta, abs=1e-12)
        assert fig["window_end_s"] == pytest.approx(tb, abs=1e-12)
        rows = window_rows(t, ta, tb)
        assert rows.sum() == round((tb - ta) * RATE_HZ)
        tw = t[rows]
        err = (c["force"] - c["force_command"])[rows]
        for key, x in (
            ("residual_force_N", err),
            ("dp_amplitude_Pa", c["dp"][rows]),
            ("displacement_amplitude_m", c["position"][rows]),
            ("p1_amplitude_Pa", c["p1"][rows]),
        ):
            expected = half_p2p_of_cycle_average(tw, x, seg.frequency_Hz)
            assert fig[key] == pytest.approx(expected, rel=1e-9), key
            assert fig[key] == pytest.approx(oscillation_amplitude(tw, x, seg.frequency_Hz), rel=1e-9), key
        amp, phase = lstsq_amplitude(tw, c["dp"][rows], seg.frequency_Hz)
        assert fig["dp_fit_amplitude_Pa"] == pytest.approx(amp, rel=1e-6)
        assert math.radians(fig["dp_fit_phase_deg"]) == pytest.approx(phase, abs=1e-6)
        # the physics put in: residual amplitude at full disturbance, +/-12.5 mm
        assert fig["residual_force_N"] == pytest.approx(RESIDUAL_N[name], rel=0.03)
        assert fig["displacement_amplitude_m"] == pytest.approx(0.0125, rel=1e-3)
        k_art = fig["residual_force_N"] / fig["displacement_amplitude_m"]
        assert fig["artificial_stiffness_N_m"] == pytest.approx(k_art)
        assert fig["stiffness_ratio"] == pytest.approx(fig["artificial_stiffness_N_m"] / K_PASSIVE)
        q = np.abs(synth.truth_flow[rows]).mean()
        assert fig["mean_abs_flow_m3_s"] == pytest.approx(q, rel=1e-12)
        # sine: mean |Q| = (2/pi) A omega x0
        assert fig["mean_abs_flow_m3_s"] == pytest.approx(2 / np.pi * AREA_M2 * 2 * np.pi * 2.0 * 0.0125, rel=2e-3)
        assert fig["mean_abs_flow_l_min"] == pytest.approx(fig["mean_abs_flow_m3_s"] * 60000)


def test_compensation_pair_reduction_factor_and_stiffness(report) -> None:
    data = report["data"]
    (pair,) = data["pairs"]
    off, on = segment(data, "(a) compensation off"), segment(data, "(b) compensation on")
    assert pair["off"]["segment"] == off["name"] and pair["on"]["segment"] == on["name"]
    f = pair["figures"]
    assert f["reduction_factor"] == pytest.approx(off["figures"]["dp_amplitude_Pa"] / on["figures"]["dp_amplitude_Pa"])
    assert f["reduction_factor"] == pytest.approx(8.0, rel=0.05)  # 4000 N / 500 N put in
    assert f["passive_stiffness_N_m"] == K_PASSIVE
    assert f["artificial_stiffness_on_N_m"] == pytest.approx(on["figures"]["residual_force_N"] / 0.0125, rel=1e-3)
    assert f["stiffness_ratio_on"] == pytest.approx(f["artificial_stiffness_on_N_m"] / K_PASSIVE)
    keys = {r["key"]: r for r in data["paper"] if r["measured"] is not None}
    assert keys["residual_N_0N_2Hz_comp"]["measured"] == on["figures"]["residual_force_N"]
    assert keys["residual_N_0N_2Hz_comp"]["paper"] == 3500.0
    assert keys["reduction_factor_0N_2Hz"]["ratio"] == pytest.approx(f["reduction_factor"] / 7.0)
    assert keys["dp_MPa_0N_2Hz_comp"]["measured"] == pytest.approx(on["figures"]["dp_amplitude_Pa"] / 1e6)


def test_acceptance_limits_pass_and_fail_as_numpy_says(report, synth) -> None:
    data = report["data"]
    t, err = synth.t, synth.columns["force"] - synth.columns["force_command"]
    verdicts = {v["segment"]: v for v in data["tests"][0]["acceptance"]}
    for name, _kind, t0, t1, _seg in synth.spans:
        if name not in verdicts:
            continue
        peak = float(np.abs(err[window_rows(t, t0, t1)]).max())
        assert verdicts[name]["residual_force_N"] == pytest.approx(peak, rel=1e-12)
        assert verdicts[name]["passed"] is (peak <= verdicts[name]["max_residual_force_N"])
    assert verdicts["(b) compensation on"]["passed"] and not verdicts["(a) compensation off"]["passed"]
    assert data["acceptance"] == {"all_passed": False, "criteria": 2, "failed": 1, "passed": 1}
    csv = (report["out"] / "acceptance.csv").read_text()
    assert "(a) compensation off" in csv and ",false," in csv and ",true," in csv


def test_ramp_metrics_on_the_logged_rows(report, synth) -> None:
    t, c = synth.t, synth.columns
    (ramp,) = [s for s in synth.spans if s[0] == "ramp to 20 kN"]
    _, _, t0, t1, seg = ramp
    fig = segment(report["data"], "ramp to 20 kN")["figures"]
    rows = window_rows(t, t0 - 0.25, t1 + 0.5)  # 0.25 s before; the 0.5 s hold after
    tw, cw, yw = t[rows], c["force_command"][rows], c["force"][rows]
    rm = ramp_metrics(tw, cw, yw, t0, t0 + seg.duration_s, 20000.0, settle_window_s=tw[-1] - t1, initial_value=0.0)
    assert fig["ramp_max_error_N"] == pytest.approx(rm.max_error, rel=1e-12)
    assert fig["ramp_overshoot_pct"] == pytest.approx(rm.overshoot_pct, rel=1e-12)
    assert fig["ramp_step_height_N"] == 20000.0
    # independent of rig.analysis: the overshoot is the noise peak above 20 kN; the lag is the filter's
    after = tw >= t0
    assert fig["ramp_overshoot_pct"] == pytest.approx(100 * max(0.0, (yw[after] - 20000).max()) / 20000, rel=1e-12)
    alpha = DT / (0.004 + DT)  # the filter's steady ramp lag is (1 - alpha) / alpha * dt = tau
    assert fig["ramp_lag_s"] == pytest.approx((1 - alpha) / alpha * DT, rel=0.05)


def test_sweep_bandwidth_from_numpy_sine_fits(report, synth) -> None:
    t, c = synth.t, synth.columns
    (sw,) = [s for s in synth.spans if s[1] == "sweep"]
    _, _, t0, _t1, seg = sw
    bounds = t0 - DT + seg.step_bounds_s()
    gains = []
    for f, a, b in zip(seg.frequencies_Hz(), bounds[:-1], bounds[1:], strict=True):
        first = t[t >= a][0]  # the dwell's first row; one cycle of settling after it
        rows = (t >= first + 1.0 / f) & (t <= b)  # then whole cycles counted back from its last row
        tw = t[rows]
        n_cycles = math.floor((tw[-1] - tw[0] + DT) * f + 1e-9)
        keep = tw >= tw[-1] - n_cycles / f + DT / 2
        au, _ = lstsq_amplitude(tw[keep], c["force_command"][rows][keep], f)
        ay, _ = lstsq_amplitude(tw[keep], c["force"][rows][keep], f)
        gains.append(ay / au)
    fig = segment(report["data"], "sweep")["figures"]
    bw = bandwidth_3dB(seg.frequencies_Hz(), np.array(gains))
    assert fig["bandwidth_3dB_Hz"] == pytest.approx(bw, rel=1e-6)
    # the discrete first-order lag's own -3 dB point (alpha = dt / (tau + dt))
    alpha = DT / (0.004 + DT)
    w = np.geomspace(1, 200, 20000)
    h = np.abs(alpha / (1 - (1 - alpha) * np.exp(-1j * 2 * np.pi * w * DT)))
    f3 = w[np.argmax(20 * np.log10(h / h[0]) < -3.0)]
    assert fig["bandwidth_3dB_Hz"] == pytest.approx(f3, rel=0.1)
    assert fig["phase_10Hz_deg"] < 0


def test_run_description_and_segments(report, synth) -> None:
    t = report["data"]["tests"][0]
    run = t["run"]
    assert run["test_name"] == "synthetic" and run["operator"] == "pytest" and run["status"] == "completed"
    assert run["complete"] is True and run["rows"] == synth.t.size and run["software_version"]
    assert t["segment_source"] == "segment events"
    assert [s["kind"] for s in t["segments"]] == [k for _, k, *_ in synth.spans]
    for s, (_, _, t0, t1, _seg) in zip(t["segments"], synth.spans, strict=True):
        assert s["t_start_s"] == pytest.approx(t0) and s["t_end_s"] == pytest.approx(t1)
    assert segment(report["data"], "(a) compensation off")["compensation_on"] is False
    assert segment(report["data"], "(b) compensation on")["compensation_on"] is True
    assert t["events_total"] == len(t["events"]) > 8


# --- the HTML file -------------------------------------------------------------------------------------

VOID = {"area", "base", "br", "col", "embed", "hr", "img", "input", "link", "meta", "source", "track", "wbr"}


class Checker(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.problems: list[str] = []
        self.refs: list[str] = []
        self.images: list[str] = []
        self.seen: set[str] = set()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.seen.add(tag)
        for k, v in attrs:
            if k in ("src", "href", "action", "poster", "data"):
                self.refs.append(v or "")
        if tag == "img":
            self.images.append(dict(attrs)["src"] or "")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.handle_starttag(tag, attrs)
        if tag not in VOID:
            self.stack.pop()

    def handle_endtag(self, tag: str) -> None:
        if tag in VOID:
            self.problems.append(f"end tag for void element {tag}")
        elif not self.stack or self.stack[-1] != tag:
            self.problems.append(f"</{tag}> closes {self.stack[-1] if self.stack else 'nothing'}")
        else:
            self.stack.pop()


def test_html_is_well_formed_and_self_contained(report) -> None:
    text = (report["out"] / "report.html").read_text(encoding="utf-8")
    assert text.startswith("<!DOCTYPE html>")
    p = Checker()
    p.feed(text)
    p.close()
    assert p.problems == [] and p.stack == []
    assert {"html", "head", "body", "table", "img", "style"} <= p.seen and "script" not in p.seen
    assert "http://" not in text and "https://" not in text
    assert not re.search(r"""(src|href)\s*=\s*["']?//""", text)
    assert all(r.startswith("data:") or r.startswith("#") for r in p.refs), [r[:40] for r in p.refs]
    pngs = sorted((report["out"] / "figures").glob("*.png"))
    assert len(p.images) == len(pngs) >= 5  # time histories, 2 ramps, Bode, pair, flow
    embedded = sorted(base64.b64decode(src.split(",", 1)[1]) for src in p.images)
    assert embedded == sorted(f.read_bytes() for f in pngs)
    assert all(b.startswith(b"\x89PNG\r\n\x1a\n") for b in embedded)


def test_regenerating_gives_byte_identical_files(report) -> None:
    again = report["dir"] / "again"
    build_report([report["log"]], again, paper=True)
    for name in ("summary.json", "summary.csv", "pairs.csv", "paper.csv", "acceptance.csv", "report.html"):
        assert (again / name).read_bytes() == (report["out"] / name).read_bytes(), name
    for png in (report["out"] / "figures").glob("*.png"):
        assert (again / "figures" / png.name).read_bytes() == png.read_bytes(), png.name


def test_summary_json_is_deterministic_json(report) -> None:
    text = (report["out"] / "summary.json").read_text(encoding="utf-8")
    data = json.loads(text)
    assert json.dumps(data, sort_keys=True, indent=2, ensure_ascii=False) + "\n" == text
    assert "NaN" not in text and "Infinity" not in text
    assert str(report["out"]) not in text  # nothing of where or when the report ran


# --- bad inputs ----------------------------------------------------------------------------------------


def test_bad_inputs_are_named_and_the_others_reported(tmp_path: Path, report, capsys) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    good = logs / "good.h5"
    good.write_bytes(report["log"].read_bytes())
    data = good.read_bytes()
    (logs / "truncated.h5").write_bytes(data[: len(data) // 3])
    (logs / "notes.h5").write_text("not a log at all\n")
    with h5py.File(logs / "foreign.h5", "w") as f:
        f["x"] = np.arange(3)
    crashed = write_crashed_log(logs / "crashed.h5", rows=6000)
    (tmp_path / "empty").mkdir()
    out = tmp_path / "out"
    code = main(["report", str(logs), str(tmp_path / "missing.h5"), str(tmp_path / "empty"), "--out", str(out), "-q"])
    assert code == EXIT_FAILED
    err = capsys.readouterr().err
    for name in ("truncated.h5", "notes.h5", "foreign.h5", "missing.h5", "empty"):
        assert re.search(rf"rig report: \S*{re.escape(name)}\S*: ", err), name
    assert "good.h5" not in err and "crashed.h5" not in err
    summary = json.loads((out / "summary.json").read_text())
    by_file = {t["file"]: t for t in summary["tests"]}
    assert set(by_file) == {"good.h5", "crashed.h5"}
    assert {Path(f["path"]).name for f in summary["failures"]} == {
        "truncated.h5",
        "notes.h5",
        "foreign.h5",
        "missing.h5",
        "empty",
    }
    messages = " ".join(f["message"] for f in summary["failures"])
    assert "not an HDF5 file" in messages and "not a rig log" in messages and "no such file" in messages
    # the crashed log: reported as incomplete, with what it holds
    c = by_file["crashed.h5"]
    assert c["run"]["complete"] is False and c["run"]["status"] == "running"
    assert 0 < c["run"]["rows"] <= 6000
    cut = [s for s in c["segments"] if s["name"] == "(b) compensation on"][0]
    assert cut["completed"] is False and any("cut short" in n for n in cut["notes"])
    assert cut["figures"]["residual_force_N"] == pytest.approx(500.0, rel=0.05)
    not_run = [v for v in c["acceptance"] if not v["passed"]]
    assert not_run and all(v["segment"] != "(b) compensation on" for v in not_run)
    html_text = (out / "report.html").read_text()
    assert "Incomplete log" in html_text and "truncated.h5" in html_text
    assert {i["status"] for i in summary["inputs"]} == {"reported", "reported (incomplete)", "failed"}
    assert crashed.exists()


def test_all_good_inputs_exit_0(tmp_path: Path, report) -> None:
    assert main(["report", str(report["log"]), "--out", str(tmp_path / "o"), "-q"]) == EXIT_OK
    assert (tmp_path / "o" / "report.html").exists()


def test_a_log_damaged_inside_is_named_and_leaves_no_threads(tmp_path: Path, report) -> None:
    import threading

    bad = tmp_path / "damaged.h5"
    bad.write_bytes(report["log"].read_bytes())
    with h5py.File(bad, "r") as f:
        ds = f["control"]["data"]
        info = ds.id.get_chunk_info(ds.id.get_num_chunks() // 2)
        offset, size = info.byte_offset, info.size
    raw = bytearray(bad.read_bytes())
    raw[offset : offset + size] = b"\xff" * size  # one compressed block of rows turned to garbage
    bad.write_bytes(bytes(raw))
    before = threading.active_count()
    outcome = build_report([bad, report["log"]], tmp_path / "out")
    assert [Path(f.path).name for f in outcome.failures] == ["damaged.h5"]
    assert "damaged.h5" in outcome.failures[0].message
    assert [t.path.name for t in outcome.tests] == ["synthetic.h5"]
    assert threading.active_count() == before
