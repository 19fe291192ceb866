"""summary.json and the CSV tables: the report's numbers, machine-readable and deterministic.

Keys are sorted, floats written in their shortest round-trip form, "not available" is null in
JSON and empty in CSV, and nothing of the report run itself (time, host, output path) goes in:
the same logs give byte-identical files.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from rig.report import local_time
from rig.report.analyses import oscillating
from rig.report.collect import InputFailure
from rig.report.metrics import SpanResult, TestResult
from rig.report.pairing import Pair, compensation_on

REPORT_FORMAT = "rig-report"
REPORT_FORMAT_VERSION = 2  # 2: verdict, metadata, per-test result, frequency-response points, local times
PASS, FAIL, NO_CRITERIA = "pass", "fail", "ran, no criteria"


def plain(value: Any) -> Any:
    """A value as JSON can hold it: numpy to Python, NaN and inf to None, tuples to lists."""
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return [plain(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (str, int, bool)):
        return value
    return str(value)


def segment_dict(sr: SpanResult) -> dict[str, Any]:
    sp = sr.span
    return {
        "index": sp.index,
        "name": sp.name,
        "kind": sp.kind,
        "t_start_s": sp.t_start_s,
        "t_end_s": sp.t_end_s,
        "duration_s": sp.duration_s,
        "planned_duration_s": sp.planned_duration_s,
        "completed": sp.completed,
        "speed_compensation_declared": sp.speed_compensation,
        "compensation_on": compensation_on(sr),
        "source": sp.source,
        "parameters": dict(sp.parameters),
        "figures": dict(sr.figures),
        "oscillating": oscillating(sr.figures),
        "info": dict(sr.info),
        "notes": list(sr.notes),
        "frequency_response": frequency_response_dict(sr),
    }


def frequency_response_dict(sr: SpanResult) -> dict[str, Any] | None:
    """The FRF points of a sweep segment (frequency, gain, gain in dB, phase, coherence), or None."""
    b = sr.series.get("bode")
    if b is None:
        return None
    coh = b.get("coherence")
    points = [
        {
            "frequency_Hz": float(f),
            "gain": float(g),
            "gain_dB": 20.0 * math.log10(g) if g > 0 else None,
            "phase_deg": float(p),
            "coherence": None if coh is None or not math.isfinite(coh[i]) else float(coh[i]),
        }
        for i, (f, g, p) in enumerate(zip(b["frequency_Hz"], b["gain"], b["phase_deg"], strict=True))
    ]
    return {"estimator": b.get("estimator", ""), "points": points}


def run_outcome(t: TestResult) -> tuple[str, list[str]]:
    """(pass | fail | ran, no criteria, what failed): a test fails on a failed criterion or a run
    that did not complete; it passes only with criteria, all passed."""
    why: list[str] = []
    status = t.info.get("status")
    if status != "completed":
        reason = t.info.get("reason")
        why.append(f"run {status}" + (f": {reason}" if reason else ""))
    for v in t.acceptance:
        if not v["passed"]:
            where = f" ({v['segment']})" if v.get("segment") else ""
            why.append(f"{v['criterion']}{where}: {v['message']}")
    if why:
        return FAIL, why
    return (PASS if t.acceptance else NO_CRITERIA), []


def log_metadata(t: TestResult, zone_override: str | None) -> dict[str, Any]:
    """The metadata block's values for one log: rig, site, test metadata, transducers, local times."""
    parsed = t.config_parsed

    def table(name: str) -> dict[str, Any]:
        value = parsed.get(name)
        return value if isinstance(value, dict) else {}  # a log older than the table has none

    site, meta, rig = table("site"), table("meta"), table("rig")
    zone, zone_source = (
        (zone_override, "rig report --time-zone") if zone_override else local_time.log_zone(t.info, parsed)
    )
    return {
        "rig": rig.get("name", ""),
        "laboratory": site.get("laboratory", ""),
        "meta": {k: v for k, v in sorted(meta.items()) if isinstance(v, str)},
        "operator": t.info.get("operator") or "",
        "procedure": t.info.get("procedure_name") or "",
        "campaign": t.info.get("campaign") or "",
        "transducers": [dict(x) for x in site.get("transducer", []) if isinstance(x, dict)],
        "time_zone": zone,
        "time_zone_source": zone_source,
        "start_time_local": local_time.local(t.info.get("start_time_utc"), zone),
        "end_time_local": local_time.local(t.info.get("end_time_utc"), zone),
    }


def flagged_segment(t: TestResult, sr: SpanResult) -> dict[str, Any]:
    """One oscillating segment, as the report's top lists it."""
    fig = sr.figures
    return {
        "test": t.slug,
        "test_name": t.name,
        "segment": sr.span.name,
        "segment_index": sr.span.index,
        "frequency_Hz": fig.get("oscillation_frequency_Hz"),
        "hf_rms_N": fig.get("hf_rms_N"),
        "hf_band_low_Hz": fig.get("hf_band_low_Hz"),
        "threshold_N": fig.get("oscillation_threshold_N"),
        "raw_half_peak_to_peak_N": fig.get("raw_half_peak_to_peak_N"),
        "window": sr.info.get("oscillation_window", ""),
    }


def test_dict(t: TestResult, zone_override: str | None = None) -> dict[str, Any]:
    passed = [v["passed"] for v in t.acceptance]
    result, failed = run_outcome(t)
    return {
        "result": result,
        "failed": failed,
        "metadata": log_metadata(t, zone_override),
        "slug": t.slug,
        "file": t.path.name,
        "sha256": t.sha256,
        "run": t.info,
        "notes": list(t.notes),
        "segment_source": t.segment_source,
        "segments": [segment_dict(s) for s in t.spans],
        "oscillating_segments": [s.span.index for s in t.spans if oscillating(s.figures)],
        "acceptance": t.acceptance,
        "acceptance_passed": all(passed) if passed else None,
        "events_total": t.events_total,
        "events": t.events,
        "trips": t.trips,
    }


def summary(
    tests: Sequence[TestResult],
    failures: Sequence[InputFailure],
    inputs: Sequence[tuple[str, str]],
    pairs: Sequence[Pair],
    unpaired: Sequence[tuple[TestResult, SpanResult]],
    paper_rows: Sequence[Mapping[str, Any]],
    generator: str,
    zone_override: str | None = None,
) -> dict[str, Any]:
    """The whole report as one JSON-ready dict."""
    verdicts = [v for t in tests for v in t.acceptance]
    outcomes = [run_outcome(t) for t in tests]
    n_pass = sum(1 for v in verdicts if v["passed"])
    flagged = [flagged_segment(t, s) for t in tests for s in t.spans if oscillating(s.figures)]
    return plain(
        {
            "report": {"format": REPORT_FORMAT, "format_version": REPORT_FORMAT_VERSION, "generator": generator},
            "inputs": [{"path": p, "status": s} for p, s in inputs],
            "failures": [{"path": f.path, "message": f.message} for f in failures],
            "verdict": report_verdict(tests, outcomes, failures),
            "tests": [test_dict(t, zone_override) for t in tests],
            "pairs": [p.as_dict() for p in pairs],
            "unpaired": [{"test": t.slug, "segment": s.span.name, "segment_index": s.span.index} for t, s in unpaired],
            "paper": list(paper_rows),
            "oscillation": {"segments_flagged": len(flagged), "flagged": flagged},
            "acceptance": {
                "criteria": len(verdicts),
                "passed": n_pass,
                "failed": len(verdicts) - n_pass,
                "all_passed": n_pass == len(verdicts),
            },
        }
    )


def report_verdict(
    tests: Sequence[TestResult], outcomes: Sequence[tuple[str, list[str]]], failures: Sequence[InputFailure]
) -> dict[str, Any]:
    """The banner: fail when any test failed or any input could not be reported, pass when every test
    with criteria passed (and at least one has criteria), else no criteria. Only tests with criteria
    count as passed; the others ran, with no criteria."""
    counts = {r: sum(1 for o, _ in outcomes if o == r) for r in (PASS, FAIL, NO_CRITERIA)}
    failed = [f"{t.name}: {why}" for t, (o, whys) in zip(tests, outcomes, strict=True) if o == FAIL for why in whys]
    failed += [f.message for f in failures]
    if failed:
        result = FAIL
    elif counts[PASS]:
        result = PASS
    else:
        result = NO_CRITERIA if tests else FAIL
        if not tests:
            failed.append("no log was reported")
    return {
        "result": result,
        "tests": len(tests),
        "passed": counts[PASS],
        "failed": counts[FAIL],
        "no_criteria": counts[NO_CRITERIA],
        "inputs_failed": len(failures),
        "what_failed": failed,
    }


def to_json(data: Mapping[str, Any]) -> str:
    return json.dumps(data, sort_keys=True, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([_cell(v) for v in r])
    return buf.getvalue()


def segments_csv(data: Mapping[str, Any]) -> str:
    """One row per segment of every test: identity, then every figure (columns sorted)."""
    names = sorted({k for t in data["tests"] for s in t["segments"] for k in s["figures"]})
    head = ["test", "file", "segment_index", "segment", "kind", "compensation_on", "t_start_s", "t_end_s", "completed"]
    rows = [
        [
            t["slug"],
            t["file"],
            s["index"],
            s["name"],
            s["kind"],
            s["compensation_on"],
            s["t_start_s"],
            s["t_end_s"],
            s["completed"],
            *[s["figures"].get(k) for k in names],
        ]
        for t in data["tests"]
        for s in t["segments"]
    ]
    return _csv(head + names, rows)


def pairs_csv(data: Mapping[str, Any]) -> str:
    names = sorted({k for p in data["pairs"] for k in p["figures"]})
    head = ["case", "force_N", "amplitude_m", "frequency_Hz", "off_test", "off_segment", "on_test", "on_segment"]
    rows = [
        [
            p["case"],
            p["force_N"],
            p["amplitude_m"],
            p["frequency_Hz"],
            p["off"]["test"],
            p["off"]["segment"],
            p["on"]["test"],
            p["on"]["segment"],
            *[p["figures"].get(k) for k in names],
        ]
        for p in data["pairs"]
    ]
    return _csv(head + names, rows)


def paper_csv(data: Mapping[str, Any]) -> str:
    head = ["key", "paper", "paper_source", "measured", "ratio", "test", "segment", "note"]
    return _csv(head, [[r[k] for k in head] for r in data["paper"]])


def acceptance_csv(data: Mapping[str, Any]) -> str:
    head = [
        "test",
        "criterion",
        "segment",
        "segment_index",
        "max_residual_force_N",
        "residual_force_N",
        "max_rms_force_error_N",
        "rms_force_error_N",
        "max_raw_half_peak_to_peak_N",
        "raw_half_peak_to_peak_N",
        "max_hf_rms_N",
        "hf_rms_N",
        "hf_band_low_Hz",
        "no_oscillation",
        "oscillation_threshold_N",
        "oscillating",
        "oscillation_frequency_Hz",
        "settle_s",
        "passed",
        "message",
    ]
    rows = [[t["slug"], *[v[k] for k in head[1:]]] for t in data["tests"] for v in t["acceptance"]]
    return _csv(head, rows)


FRF_COLUMNS = (
    "test",
    "segment_index",
    "segment",
    "estimator",
    "frequency_Hz",
    "gain",
    "gain_dB",
    "phase_deg",
    "coherence",
)


def frf_csv(data: Mapping[str, Any]) -> str:
    """Every frequency-response point of every sweep segment (docs/analysis.md: frequency response)."""
    rows = [
        [t["slug"], s["index"], s["name"], fr["estimator"], *[p[k] for k in FRF_COLUMNS[4:]]]
        for t in data["tests"]
        for s in t["segments"]
        if (fr := s.get("frequency_response"))
        for p in fr["points"]
    ]
    return _csv(FRF_COLUMNS, rows)


CSV_FILES = {
    "summary.csv": segments_csv,
    "frf.csv": frf_csv,
    "pairs.csv": pairs_csv,
    "paper.csv": paper_csv,
    "acceptance.csv": acceptance_csv,
}
