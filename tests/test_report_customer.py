"""The report a test engineer hands over: verdict banner and its counting, metadata from the campaign's
[meta] and rig run --meta through the log into the report, the site's time zone and transducers,
the PDF (paged, headers, no figure split), the paper comparison only when asked, frf.csv."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from types import SimpleNamespace

import pytest
from pypdf import PdfReader
from pypdf.generic import ContentStream
from test_report_synth import make_signals, write_log

from rig.cli import EXIT_INVALID, EXIT_OK, main
from rig.logs import open_log
from rig.report.build import build_report
from rig.report.collect import InputFailure
from rig.report.summary import FAIL, NO_CRITERIA, PASS, report_verdict, run_outcome

PROCEDURE = """
[procedure]
name = "{name}"
[[segment]]
kind = "ramp"
name = "up"
force_N = 2000
duration_s = 0.2
[[segment]]
kind = "hold"
name = "hold"
duration_s = 0.3
[[segment]]
kind = "ramp"
name = "down"
force_N = 0
duration_s = 0.2
{acceptance}
"""
GENEROUS = '[[acceptance]]\nsegment = "hold"\nmax_residual_force_N = 50000.0\n'
IMPOSSIBLE = '[[acceptance]]\nsegment = "hold"\nmax_rms_force_error_N = 1e-9\n'
SITE = """
[site]
laboratory = "Rail lab 2"
time_zone = "Europe/Rome"

[[site.transducer]]
name = "force cell"
channel = "force"
model = "HBM U10M 100 kN"
serial_number = "FC-0042"
full_scale = 100000.0
uncertainty_pct = 0.05
calibration_date = "2026-03-02"
calibration_due = "2027-03-02"
certificate = "DAkkS 12345"
"""


def _outcome(status: str, verdicts: list[bool]) -> SimpleNamespace:
    acceptance = [{"passed": p, "criterion": f"c{i}", "segment": "s", "message": "m"} for i, p in enumerate(verdicts)]
    return SimpleNamespace(name=f"{status}-{verdicts}", info={"status": status, "reason": ""}, acceptance=acceptance)


def test_only_tests_with_criteria_count_as_passed() -> None:
    tests = [_outcome("completed", [True, True]), _outcome("completed", []), _outcome("completed", [])]
    outcomes = [run_outcome(t) for t in tests]  # type: ignore[arg-type]
    assert [o for o, _ in outcomes] == [PASS, NO_CRITERIA, NO_CRITERIA]
    v = report_verdict(tests, outcomes, [])  # type: ignore[arg-type]
    assert (v["result"], v["passed"], v["no_criteria"], v["failed"]) == (PASS, 1, 2, 0)


def test_no_criteria_anywhere_is_no_criteria_not_pass() -> None:
    tests = [_outcome("completed", []), _outcome("completed", [])]
    v = report_verdict(tests, [run_outcome(t) for t in tests], [])  # type: ignore[arg-type]
    assert (v["result"], v["passed"], v["no_criteria"]) == (NO_CRITERIA, 0, 2)


def test_a_failed_criterion_a_trip_or_a_bad_input_fails_and_says_what() -> None:
    tests = [_outcome("completed", [True, False]), _outcome("tripped", []), _outcome("completed", [True])]
    outcomes = [run_outcome(t) for t in tests]  # type: ignore[arg-type]
    assert [o for o, _ in outcomes] == [FAIL, FAIL, PASS]
    v = report_verdict(tests, outcomes, [InputFailure("x.h5", "x.h5: not a rig log")])  # type: ignore[arg-type]
    assert (v["result"], v["passed"], v["failed"], v["inputs_failed"]) == (FAIL, 1, 2, 1)
    assert any("c1 (s): m" in w for w in v["what_failed"])
    assert any("run tripped" in w for w in v["what_failed"])
    assert "x.h5: not a rig log" in v["what_failed"]


@pytest.fixture(scope="module")
def campaign_report(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A three-test campaign on the simulator (about 1 s of rig time each) with [meta] and --meta, reported."""
    d = tmp_path_factory.mktemp("customer")
    for name, acc in (("ok", GENEROUS), ("plain", ""), ("strict", IMPOSSIBLE)):
        (d / f"{name}.toml").write_text(PROCEDURE.format(name=name, acceptance=acc))
    (d / "campaign.toml").write_text(
        '[campaign]\nname = "acme-qualification"\noperator = "ana"\n'
        '[meta]\ncustomer = "ACME Rail"\nspecimen = "from the campaign"\nproject = "P-17"\n'
        + "".join(f'[[test]]\nprocedure = "{n}.toml"\n' for n in ("ok", "plain", "strict"))
    )
    (d / "site.toml").write_text(SITE)
    runs, out = d / "runs", d / "report"
    code = main(
        [
            "run",
            str(d / "campaign.toml"),
            "--config",
            str(d / "site.toml"),
            "--out",
            str(runs),
            "--meta",
            "specimen=lateral actuator SN 7",
            "--quiet",
        ]
    )
    assert code != EXIT_INVALID
    assert main(["report", str(runs), "--out", str(out), "--pdf", "--quiet"]) == EXIT_OK
    data = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    return {"dir": d, "runs": runs, "out": out, "data": data, "html": (out / "report.html").read_text("utf-8")}


def test_meta_goes_from_campaign_and_command_line_through_the_log_into_the_report(campaign_report) -> None:
    with open_log(campaign_report["runs"] / "01-ok.h5") as log:
        meta = log.run_info.config_parsed["meta"]
    # the command line wins over the campaign, which wins over the configuration's (empty) [meta]
    assert meta["customer"] == "ACME Rail" and meta["specimen"] == "lateral actuator SN 7" and meta["project"] == "P-17"
    for t in campaign_report["data"]["tests"]:
        md = t["metadata"]
        assert md["meta"]["customer"] == "ACME Rail" and md["meta"]["specimen"] == "lateral actuator SN 7"
        assert md["operator"] == "ana" and md["campaign"] == "acme-qualification"
        assert md["laboratory"] == "Rail lab 2" and md["rig"] == "demonstrator"
        (tr,) = md["transducers"]
        assert tr["serial_number"] == "FC-0042" and tr["calibration_due"] == "2027-03-02"
        assert md["time_zone"] == "Europe/Rome"
        assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d CES?T \(Europe/Rome\)", md["start_time_local"])
    html = campaign_report["html"]
    for text in ("ACME Rail", "lateral actuator SN 7", "Rail lab 2", "FC-0042", "DAkkS 12345", "(Europe/Rome)"):
        assert text in html
    assert "start_time_utc" not in html and "git_dirty" not in html  # human labels, not raw keys


def test_banner_counts_the_campaign(campaign_report) -> None:
    v = campaign_report["data"]["verdict"]
    results = {t["run"]["test_name"]: t["result"] for t in campaign_report["data"]["tests"]}
    assert results == {"ok": PASS, "plain": NO_CRITERIA, "strict": FAIL}
    assert (v["result"], v["passed"], v["failed"], v["no_criteria"]) == (FAIL, 1, 1, 1)
    assert any(w.startswith("strict: ") for w in v["what_failed"])
    assert '<div id="verdict" class="banner fail">FAIL' in campaign_report["html"]


def test_no_paper_comparison_for_another_campaign_unless_asked(campaign_report, tmp_path: Path) -> None:
    assert campaign_report["data"]["paper"] == [] and 'id="campaign"' not in campaign_report["html"]
    out = tmp_path / "with-paper"
    assert main(["report", str(campaign_report["runs"]), "--out", str(out), "--paper", "--quiet"]) == EXIT_OK
    assert json.loads((out / "summary.json").read_text())["paper"]
    assert 'id="campaign"' in (out / "report.html").read_text()


def test_time_zone_option_overrides_the_logs(campaign_report, tmp_path: Path) -> None:
    out = tmp_path / "tokyo"
    args = ["report", str(campaign_report["runs"] / "01-ok.h5"), "--out", str(out), "--time-zone", "Asia/Tokyo"]
    assert main([*args, "--quiet"]) == EXIT_OK
    (t,) = json.loads((out / "summary.json").read_text())["tests"]
    assert t["metadata"]["start_time_local"].endswith("JST (Asia/Tokyo)")
    with pytest.raises(SystemExit):
        main(["report", str(campaign_report["runs"]), "--out", str(out), "--time-zone", "Mars/Olympus"])


def _image_boxes(reader: PdfReader) -> list[tuple[int, float, float, float]]:
    """(page, bottom, top, page height) of every image drawn: from the cm matrix in force at each Do."""
    boxes = []
    for n, page in enumerate(reader.pages):
        height = float(page.mediabox.height)
        stack: list[list[float]] = []
        cm = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
        for operands, op in ContentStream(page.get_contents(), reader).operations:
            if op == b"q":
                stack.append(cm)
            elif op == b"Q":
                cm = stack.pop() if stack else [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
            elif op == b"cm":
                a, b, c, d, e, f = (float(x) for x in operands)
                A, B, C, D, E, F = cm
                cm = [a * A + b * C, a * B + b * D, c * A + d * C, c * B + d * D, e * A + f * C + E, e * B + f * D + F]
            elif op == b"Do":
                bottom, top = cm[5], cm[5] + cm[3]
                boxes.append((n, min(bottom, top), max(bottom, top), height))
    return boxes


def test_pdf_pages_headers_and_no_figure_split(campaign_report) -> None:
    reader = PdfReader(campaign_report["out"] / "report.pdf")
    figures = sorted((campaign_report["out"] / "figures").glob("*.png"))
    boxes = _image_boxes(reader)
    assert len(boxes) == len(figures)  # every figure drawn once: one image, so on one page
    for _, bottom, top, height in boxes:
        assert bottom >= 15.0 and top <= height - 15.0  # inside the page, clear of header and footer
    pages = [p.extract_text() for p in reader.pages]
    assert len(pages) >= 4
    for n, text in enumerate(pages, 1):
        assert f"page {n} of {len(pages)}" in text
    for name in ("ok", "plain", "strict"):
        own = [t for t in pages if f"Test: {name}" in t]
        assert own and all(f"test {name}" in t for t in own)  # the header names the test
    assert "FAIL" in pages[0] and "ACME Rail" in pages[0]


def test_pdf_is_a_pure_function_of_the_logs(campaign_report, tmp_path: Path) -> None:
    out = tmp_path / "again"
    assert main(["report", str(campaign_report["runs"]), "--out", str(out), "--pdf", "--quiet"]) == EXIT_OK
    assert (out / "report.pdf").read_bytes() == (campaign_report["out"] / "report.pdf").read_bytes()


def test_frf_csv_columns_and_coherence(tmp_path: Path) -> None:
    log = write_log(tmp_path / "synthetic.h5", make_signals())
    out = tmp_path / "out"
    assert build_report([log], out).ok
    with (out / "frf.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == [
        "test",
        "segment_index",
        "segment",
        "estimator",
        "frequency_Hz",
        "gain",
        "gain_dB",
        "phase_deg",
        "coherence",
    ]
    assert len(rows) >= 3
    for r in rows:
        assert 0.0 <= float(r["coherence"]) <= 1.0
        assert float(r["gain_dB"]) == pytest.approx(20 * __import__("math").log10(float(r["gain"])))
    data = json.loads((out / "summary.json").read_text())
    (sweep,) = [s for s in data["tests"][0]["segments"] if s["frequency_response"]]
    points = sweep["frequency_response"]["points"]
    assert [p["frequency_Hz"] for p in points] == [float(r["frequency_Hz"]) for r in rows]
    assert sweep["figures"]["min_coherence"] == min(p["coherence"] for p in points)


SWEPT = """
[procedure]
name = "swept"
[[segment]]
kind = "hold"
name = "before"
duration_s = 0.3
[[segment]]
kind = "sweep"
name = "swept 1-60 Hz"
start_frequency_Hz = 1.0
stop_frequency_Hz = 60.0
amplitude_N = 5000.0
mean_N = 0.0
mode = "swept"
duration_s = 4.0
[[segment]]
kind = "hold"
name = "after"
duration_s = 0.3
"""


def test_a_swept_sine_on_the_simulator_has_no_end_artefact(tmp_path: Path) -> None:
    """The swept sine to 60 Hz on the simulated rig: every point inside the sweep's band, no gain above
    the loop's own (the Welch estimate read +26 dB at 60 Hz), coherence near 1 where the chirp drives it."""
    (tmp_path / "swept.toml").write_text(SWEPT)
    assert main(["run", str(tmp_path / "swept.toml"), "--out", str(tmp_path / "runs"), "--quiet"]) == EXIT_OK
    out = tmp_path / "report"
    assert main(["report", str(tmp_path / "runs"), "--out", str(out), "--quiet"]) == EXIT_OK
    (t,) = json.loads((out / "summary.json").read_text())["tests"]
    (sweep,) = [s for s in t["segments"] if s["frequency_response"]]
    points = sweep["frequency_response"]["points"]
    assert sweep["frequency_response"]["estimator"].startswith("chirp")
    f = [p["frequency_Hz"] for p in points]
    assert 1.0 < f[0] and f[-1] < 60.0
    gain_dB = [p["gain_dB"] for p in points]
    assert max(gain_dB) < 3.0  # the loop has no resonance that high; the artefact was +26 dB
    assert gain_dB[-1] < gain_dB[-2] < gain_dB[-3]  # past the loop's bandwidth it keeps falling: no rise at the end
    assert all(0.0 <= p["coherence"] <= 1.0 for p in points)
    assert min(p["coherence"] for p in points) > 0.9


def test_local_times_name_their_zone_and_old_logs_fall_back_to_utc() -> None:
    from rig.report.local_time import local, log_zone

    assert log_zone({}, {}) == ("UTC", "no zone recorded (older log): UTC")
    assert log_zone({"host_time_zone": "Asia/Tokyo"}, {"site": {"time_zone": ""}})[0] == "Asia/Tokyo"
    assert log_zone({"host_time_zone": "Asia/Tokyo"}, {"site": {"time_zone": "Europe/Rome"}})[0] == "Europe/Rome"
    assert local("2026-01-15T12:00:00.000000+00:00", "Europe/Rome") == "2026-01-15 13:00:00 CET (Europe/Rome)"
    assert local("2026-07-15T12:00:00+00:00", "Europe/Rome") == "2026-07-15 14:00:00 CEST (Europe/Rome)"
    assert local("2026-07-15T12:00:00+00:00", "UTC+05:30") == "2026-07-15 17:30:00 UTC+05:30"
    assert local(None, "UTC") is None
