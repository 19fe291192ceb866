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

from rig.report.analyses import oscillating
from rig.report.collect import InputFailure
from rig.report.metrics import SpanResult, TestResult
from rig.report.pairing import Pair, compensation_on

REPORT_FORMAT = "rig-report"
REPORT_FORMAT_VERSION = 1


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


def test_dict(t: TestResult) -> dict[str, Any]:
    passed = [v["passed"] for v in t.acceptance]
    return {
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
) -> dict[str, Any]:
    """The whole report as one JSON-ready dict."""
    verdicts = [v for t in tests for v in t.acceptance]
    n_pass = sum(1 for v in verdicts if v["passed"])
    flagged = [flagged_segment(t, s) for t in tests for s in t.spans if oscillating(s.figures)]
    return plain(
        {
            "report": {"format": REPORT_FORMAT, "format_version": REPORT_FORMAT_VERSION, "generator": generator},
            "inputs": [{"path": p, "status": s} for p, s in inputs],
            "failures": [{"path": f.path, "message": f.message} for f in failures],
            "tests": [test_dict(t) for t in tests],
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


CSV_FILES = {
    "summary.csv": segments_csv,
    "pairs.csv": pairs_csv,
    "paper.csv": paper_csv,
    "acceptance.csv": acceptance_csv,
}
