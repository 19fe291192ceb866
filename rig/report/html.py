"""One self-contained HTML file: inline CSS, figures as base64 PNG data URIs, no scripts, no
external requests, every text escaped and every element closed, so it opens offline anywhere."""

from __future__ import annotations

import base64
import html
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from rig.report import labels
from rig.report.figures import FigureFile

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto; max-width: 1250px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { border-bottom: 2px solid #333; padding-bottom: .2em; }
h2 { border-bottom: 1px solid #bbb; margin-top: 2em; }
h3 { margin-top: 1.5em; }
table { border-collapse: collapse; margin: .6em 0 1em 0; font-size: 0.88em; }
th, td { border: 1px solid #ccc; padding: .25em .5em; text-align: left; vertical-align: top; }
th { background: #f0f0f0; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.pass { background: #e3f5e1; color: #1b5e20; font-weight: bold; }
.fail { background: #fde2e1; color: #b71c1c; font-weight: bold; }
.warn { background: #fff4d6; border-left: 4px solid #e6a700; padding: .5em 1em; }
.error { background: #fde2e1; border-left: 4px solid #b71c1c; padding: .5em 1em; }
.muted { color: #777; }
.oscillation { background: #fde2e1; border: 2px solid #b71c1c; color: #b71c1c; padding: .5em 1em; }
.oscillation table { color: #222; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: .85em; color: #555; }
details { margin: .4em 0; }
code { font-size: .92em; }
.banner { font-size: 1.3em; padding: .6em 1em; margin: 1em 0; border: 2px solid; }
.banner.pass { border-color: #1b5e20; }
.banner.fail { border-color: #b71c1c; }
.banner.none { background: #eceff1; color: #37474f; border-color: #607d8b; font-weight: bold; }
.banner ul { font-size: .75em; font-weight: normal; margin: .3em 0 0 0; }
@media print {
  body { max-width: none; margin: 0; padding: 0; font-size: 10pt; }
  nav { display: none; }
  h1, h2, h3, h4 { break-after: avoid; page-break-after: avoid; break-inside: avoid; }
  figure, .banner, tr, .oscillation { break-inside: avoid; page-break-inside: avoid; }
  figure img { max-height: 24cm; }
  section.test { break-before: page; page-break-before: always; }
  details > summary { list-style: none; font-weight: bold; }
  details::details-content { content-visibility: visible; display: contents; }
  a { color: inherit; text-decoration: none; }
}
"""


def esc(x: Any) -> str:
    return html.escape("" if x is None else str(x), quote=True)


def fmt(x: Any, digits: int = 4) -> str:
    """A value for a table cell: numbers to ``digits`` significant figures, None as a dash."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        if 1e4 <= abs(x) < 1e15:
            return f"{x:,.0f}"  # 232,000 as the paper writes it, not 2.32e+05
        return f"{x:.{digits}g}"
    if isinstance(x, int) and abs(x) >= 10_000:
        return f"{x:,}"
    return str(x)


def table(header: Sequence[str], rows: Iterable[Sequence[Any]], classes: Iterable[Sequence[str]] | None = None) -> str:
    """A table; cells are (escaped) text unless given as ("html", markup)."""
    out = ["<table>", "<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in header) + "</tr></thead>", "<tbody>"]
    cls_rows = list(classes) if classes is not None else None
    for i, row in enumerate(rows):
        cells = []
        for j, v in enumerate(row):
            cls = cls_rows[i][j] if cls_rows is not None and j < len(cls_rows[i]) else ""
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not cls:
                cls = "num"
            attr = f' class="{esc(cls)}"' if cls else ""
            text = v[1] if isinstance(v, tuple) and len(v) == 2 and v[0] == "html" else esc(fmt(v))
            cells.append(f"<td{attr}>{text}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</tbody></table>")
    return "\n".join(out)


def verdict_cell(passed: bool | None) -> tuple[str, str]:
    if passed is None:
        return ("html", "–")
    return ("html", '<span class="pass">pass</span>' if passed else '<span class="fail">fail</span>')


def figure(ff: FigureFile) -> str:
    data = base64.b64encode(ff.png).decode("ascii")
    return (
        f'<figure><img src="data:image/png;base64,{data}" alt="{esc(ff.caption)}">'
        f"<figcaption>{esc(ff.caption)} (figures/{esc(ff.name)})</figcaption></figure>"
    )


def definition_table(items: Mapping[str, Any]) -> str:
    return table(
        ["item", "value"], [[k, v if not isinstance(v, (dict, list)) else _compact(v)] for k, v in items.items()]
    )


def _compact(v: Any) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k} = {fmt(x)}" for k, x in sorted(v.items())) or "–"
    return ", ".join(fmt(x) for x in v) or "–"


KEY_FIGURES: dict[str, list[tuple[str, str, float, str]]] = {
    # kind -> (figure, label, scale, unit)
    "sine_disturbance": [
        ("dp_amplitude_Pa", "dp amplitude ±", 1e-6, "MPa"),
        ("residual_force_N", "residual force amplitude ±", 1.0, "N"),
        ("displacement_amplitude_m", "displacement ±", 1e3, "mm"),
        ("artificial_stiffness_N_m", "artificial stiffness", 1.0, "N/m"),
        ("stiffness_ratio", "/ passive k", 1.0, ""),
        ("mean_abs_flow_l_min", "mean |Q|", 1.0, "l/min"),
    ],
    "sine_force": [
        ("force_command_amplitude_N", "F_c ±", 1.0, "N"),
        ("gain", "gain", 1.0, ""),
        ("phase_deg", "phase", 1.0, "deg"),
        ("force_error_amplitude_N", "residual force amplitude ±", 1.0, "N"),
    ],
    "ramp": [
        ("ramp_max_error_N", "max error", 1.0, "N"),
        ("ramp_overshoot_pct", "overshoot", 1.0, "%"),
        ("ramp_lag_s", "lag", 1e3, "ms"),
        ("ramp_settling_time_s", "2 % settling", 1.0, "s"),
    ],
    "sweep": [("bandwidth_3dB_Hz", "-3 dB bandwidth", 1.0, "Hz"), ("phase_10Hz_deg", "phase at 10 Hz", 1.0, "deg")],
}
DEFAULT_FIGURES = [
    ("mean_force_command_N", "mean F_c", 1.0, "N"),
    ("rms_force_error_N", "rms F - F_c", 1.0, "N"),
    ("max_abs_force_error_N", "peak |F - F_c|", 1.0, "N"),
]


def key_figures(seg: Mapping[str, Any]) -> str:
    fig = seg["figures"]
    parts = []
    for key, label, scale, unit in KEY_FIGURES.get(seg["kind"], []) + DEFAULT_FIGURES[1:]:
        v = fig.get(key)
        parts.append(f"{label} {fmt(None if v is None else v * scale)} {unit}".rstrip())
    if "hf_rms_N" in fig:
        parts.append(f"raw half peak-to-peak {fmt(fig.get('raw_half_peak_to_peak_N'))} N")
        parts.append(f"rms above {fmt(fig.get('hf_band_low_Hz'))} Hz {fmt(fig.get('hf_rms_N'))} N")
    if seg.get("oscillating"):
        parts.append(f"OSCILLATES at {fmt(fig.get('oscillation_frequency_Hz'))} Hz")
    return "; ".join(parts)


def oscillation_text(o: Mapping[str, Any], with_test: bool = True) -> str:
    """One flagged segment in words: where, at what frequency, how strong, against what."""
    where = (
        f"{o['test_name']}: segment {o['segment_index']} ({o['segment']})"
        if with_test
        else (f"segment {o['segment_index']} ({o['segment']})")
    )
    return (
        f"{where} oscillates at {fmt(o['frequency_Hz'])} Hz: rms of F - Fc above {fmt(o['hf_band_low_Hz'])} Hz "
        f"{fmt(o['hf_rms_N'])} N > {fmt(o['threshold_N'])} N, "
        f"raw half peak-to-peak {fmt(o['raw_half_peak_to_peak_N'])} N ({o['window']})"
    )


def oscillation_block(flagged: Sequence[Mapping[str, Any]]) -> str:
    """The red block at the top of the report: every oscillating segment, with its frequency."""
    out = ['<section id="oscillation" class="oscillation">']
    out.append(f"<h2>Oscillation: {len(flagged)} segment(s)</h2>")
    out.append(
        "<p>The force loop oscillated in these segments. A residual read from the cycle-averaged wave hides "
        "this; a scope on the rig shows it. Their other figures do not describe a working loop.</p>"
    )
    out.append(
        table(
            ["test", "segment", "frequency (Hz)", "rms above band (N)", "band from (Hz)", "raw ± (N)", "window"],
            [
                [
                    o["test_name"],
                    f"{o['segment_index']}: {o['segment']}",
                    o["frequency_Hz"],
                    o["hf_rms_N"],
                    o["hf_band_low_Hz"],
                    o["raw_half_peak_to_peak_N"],
                    o["window"],
                ]
                for o in flagged
            ],
        )
    )
    out.append("</section>")
    return "\n".join(out)


BANNER_TEXT = {"pass": "PASS", "fail": "FAIL", "ran, no criteria": "NO CRITERIA"}


def verdict_counts(v: Mapping[str, Any]) -> str:
    """``2 passed, 1 failed, 3 ran with no criteria`` (only tests with criteria pass)."""
    text = f"{v['passed']} passed, {v['failed']} failed, {v['no_criteria']} ran with no criteria"
    return text + (f"; {v['inputs_failed']} input(s) could not be reported" if v["inputs_failed"] else "")


def verdict_banner(v: Mapping[str, Any]) -> str:
    """The report's verdict on top: pass, fail (and what failed) or no criteria, with the counts."""
    cls = {"pass": "pass", "fail": "fail"}.get(v["result"], "none")
    counts = verdict_counts(v)
    out = [f'<div id="verdict" class="banner {cls}">{esc(BANNER_TEXT.get(v["result"], v["result"]))}: {esc(counts)}']
    if v["what_failed"]:
        out.append("<ul>" + "".join(f"<li>{esc(w)}</li>" for w in v["what_failed"]) + "</ul>")
    out.append("</div>")
    return "".join(out)


def _distinct(values: Iterable[Any]) -> str:
    seen = list(dict.fromkeys(str(v) for v in values if v not in (None, "")))
    return "; ".join(seen) if seen else "–"


META_LABELS = {
    "customer": "customer",
    "specimen": "specimen",
    "specimen_serial_number": "specimen serial number",
    "project": "project",
    "description": "description",
}
TRANSDUCER_COLUMNS = [
    ("name", "transducer"),
    ("channel", "channel"),
    ("model", "model"),
    ("serial_number", "serial number"),
    ("full_scale", "full scale (channel unit)"),
    ("uncertainty_pct", "uncertainty (% FS)"),
    ("calibration_date", "calibrated"),
    ("calibration_due", "calibration due"),
    ("certificate", "certificate"),
]


def metadata_block(tests: Sequence[Mapping[str, Any]]) -> str:
    """Rig, site, customer, specimen, operator, procedure, time zone and transducers of the logs."""
    md = [t["metadata"] for t in tests]
    rows: list[list[Any]] = [
        ["rig", _distinct(m["rig"] for m in md)],
        ["laboratory", _distinct(m["laboratory"] for m in md)],
    ]
    rows += [[label, _distinct(m["meta"].get(key) for m in md)] for key, label in META_LABELS.items()]
    rows += [
        ["operator", _distinct(m["operator"] for m in md)],
        ["campaign", _distinct(m["campaign"] for m in md)],
        ["procedure", _distinct(m["procedure"] for m in md)],
        ["first start", min((m["start_time_local"] for m in md if m["start_time_local"]), default="–")],
        ["time zone", _distinct(f"{m['time_zone']} ({m['time_zone_source']})" for m in md)],
    ]
    out = ['<section id="metadata"><h2>Test metadata</h2>', table(["item", "value"], rows)]
    transducers: dict[str, Mapping[str, Any]] = {}
    for m in md:
        for x in m["transducers"]:
            transducers.setdefault(str(x.get("name")), x)
    if transducers:
        out.append("<h3>Transducers and calibration</h3>")
        out.append(
            table(
                [h for _, h in TRANSDUCER_COLUMNS],
                [
                    [x.get(k) if x.get(k) not in ("", 0.0) else "–" for k, _ in TRANSDUCER_COLUMNS]
                    for x in transducers.values()
                ],
            )
        )
    else:
        out.append('<p class="muted">No transducers listed in the rig configuration ([[site.transducer]]).</p>')
    out.append("</section>")
    return "\n".join(out)


def tests_table(tests: Sequence[Mapping[str, Any]]) -> str:
    """One row per test: when, how long, how it ended, its result."""
    rows, cls = [], []
    for t in tests:
        run = t["run"]
        r = t["result"]
        rows.append(
            [
                ("html", f'<a href="#test-{esc(t["slug"])}">{esc(run.get("test_name") or t["slug"])}</a>'),
                run.get("procedure_name"),
                t["metadata"]["start_time_local"],
                run.get("duration_s"),
                run.get("status"),
                r,
                "; ".join(t["failed"]),
            ]
        )
        cls.append(["", "", "", "", "", {"pass": "pass", "fail": "fail"}.get(r, ""), ""])
    return table(["test", "procedure", "started", "duration (s)", "run ended", "result", "what failed"], rows, cls)


def segment_summary(t: Mapping[str, Any]) -> str:
    """Per segment, its key figures under their display names and units (docs/analysis.md)."""
    rows: list[list[Any]] = []
    for s in t["segments"]:
        first = True
        for name, value in labels.summary_rows(s):
            rows.append([f"{s['index']}: {s['name']}" if first else "", name, value])
            first = False
    return table(["segment", "figure", "value"], rows) if rows else '<p class="muted">No segment figures.</p>'


def twin_table(tw: Mapping[str, Any]) -> str:
    """Measured minus twin per segment (rig.report.twin), in the units the figures show."""
    from rig.report.twin import CHANNELS

    header = ["#", "segment"] + [f"{label}: rms / max |measured - twin| ({unit})" for _k, label, unit, _s in CHANNELS]
    rows = []
    for s in tw["segments"]:
        cells = [s["segment"], s["name"]]
        for key, _label, _unit, scale in CHANNELS:
            rms, mx = s.get(f"{key}_rms"), s.get(f"{key}_max")
            cells.append("-" if rms is None else f"{fmt(rms * scale, 3)} / {fmt(mx * scale, 3)}")
        rows.append(cells)
    trips = tw.get("trip_causes") or []
    note = f'<p class="warn">The twin went non-finite: {esc("; ".join(trips))}.</p>' if trips else ""
    return (
        f"<h3>Measured beside the twin</h3><p>The twin replayed this log's commands with "
        f"<code>{esc(tw['overlay'])}</code>.</p>" + note + table(header, rows)
    )


def test_section(t: Mapping[str, Any], figures: Sequence[FigureFile]) -> str:
    run = t["run"]
    out = [
        f'<section id="test-{esc(t["slug"])}" class="test">',
        f"<h2>Test: {esc(run.get('test_name') or t['slug'])}</h2>",
    ]
    r = t["result"]
    out.append(
        f'<p>Result: <span class="{ {"pass": "pass", "fail": "fail"}.get(r, "muted") }">{esc(r)}</span>'
        + (": " + esc("; ".join(t["failed"])) if t["failed"] else "")
        + "</p>"
    )
    status_cls = "pass" if run.get("status") == "completed" else "fail"
    out.append(
        f"<p>Log <code>{esc(t['file'])}</code> (sha256 <code>{esc(t['sha256'][:16])}…</code>), run ended "
        f'<span class="{status_cls}">{esc(run.get("status"))}</span>'
        f"{': ' + esc(run.get('reason')) if run.get('reason') else ''}.</p>"
    )
    if not run.get("complete"):
        out.append(
            f'<p class="warn">Incomplete log: {esc(run.get("incomplete_note"))}. Reported with what it holds.</p>'
        )
    for n in t["notes"]:
        out.append(f'<p class="muted">{esc(n)}</p>')
    for s in t["segments"]:
        if s.get("oscillating"):
            fig = s["figures"]
            o = {
                "test_name": "",
                "segment": s["name"],
                "segment_index": s["index"],
                "frequency_Hz": fig.get("oscillation_frequency_Hz"),
                "hf_rms_N": fig.get("hf_rms_N"),
                "hf_band_low_Hz": fig.get("hf_band_low_Hz"),
                "threshold_N": fig.get("oscillation_threshold_N"),
                "raw_half_peak_to_peak_N": fig.get("raw_half_peak_to_peak_N"),
                "window": s["info"].get("oscillation_window", ""),
            }
            out.append(f'<p class="oscillation">{esc(oscillation_text(o, with_test=False))}</p>')
    md = t["metadata"]
    dirty = run.get("git_dirty")
    commit = run.get("git_commit") or "unknown"
    if dirty is True:
        commit += " (with uncommitted changes)"
    what = [
        ["procedure", run.get("procedure_name")],
        ["campaign", run.get("campaign") or "–"],
        ["operator", run.get("operator") or "–"],
        ["backend", run.get("backend")],
        ["simulator seed", run.get("seed") if run.get("seed") is not None else "–"],
        ["started", md["start_time_local"]],
        ["ended", md["end_time_local"]],
        ["duration (s)", run.get("duration_s")],
        ["control rate (Hz)", run.get("rate_Hz")],
        ["rows recorded", run.get("rows")],
        ["rows dropped", run.get("dropped_rows")],
        ["passive lateral stiffness k (kN/m)", (run.get("passive_stiffness_N_m") or 0.0) * 1e-3],
        ["actuator area A (cm²)", (run.get("actuator_area_m2") or 0.0) * 1e4],
        ["software", f"rig {run.get('software_version')}, commit {commit}"],
        ["segments from", t["segment_source"]],
    ]
    if run.get("parameters"):
        what.append(["parameters", _compact(run.get("parameters") or {})])
    out.append("<h3>What was run</h3>")
    out.append(table(["item", "value"], what))
    out.append("<h3>Summary</h3>")
    out.append(segment_summary(t))
    if t["acceptance"]:
        out.append("<h3>Acceptance</h3>")
        out.append(
            table(
                [
                    "criterion",
                    "segment",
                    "peak |F - F_c| after settling (N)",
                    "measured rms (N)",
                    "raw ± (N)",
                    "rms above band (N)",
                    "result",
                    "message",
                ],
                [
                    [
                        v["criterion"],
                        v["segment"],
                        v["residual_force_N"],
                        v["rms_force_error_N"],
                        v["raw_half_peak_to_peak_N"],
                        v["hf_rms_N"],
                        verdict_cell(v["passed"]),
                        v["message"],
                    ]
                    for v in t["acceptance"]
                ],
            )
        )
    if t.get("twin"):
        out.append(twin_table(t["twin"]))
    out.append("<h3>Figures</h3>")
    out.extend(figure(ff) for ff in figures)
    out.append("<h3>Segments</h3>")
    rows, cls = [], []
    for s in t["segments"]:
        rows.append(
            [
                s["index"],
                s["name"],
                s["kind"],
                s["t_start_s"],
                s["duration_s"],
                fmt(s["compensation_on"]),
                key_figures(s),
                "; ".join(s["notes"]),
            ]
        )
        if s.get("oscillating"):
            cls.append(["fail"] * 8)
        else:
            cls.append(["", "", "", "", "", "", "", "warn" if s["notes"] else ""])
    out.append(
        table(["#", "segment", "kind", "start (s)", "duration (s)", "speed comp.", "key figures", "notes"], rows, cls)
    )
    for s in t["segments"]:
        figs = sorted(s["figures"].items())
        out.append(f"<details open><summary>Segment {s['index']} ({esc(s['name'])}): every figure</summary>")
        out.append(
            table(
                ["key (summary.json)", "figure", "value"], [[k, labels.label(k), labels.shown(k, v)] for k, v in figs]
            )
        )
        if s["parameters"]:
            out.append(table(["parameter", "value"], sorted(s["parameters"].items())))
        out.append("</details>")
    out.append("<h3>Events and trips</h3>")
    if t["trips"]:
        out.append('<p class="error">' + esc(f"{len(t['trips'])} trip, limit or fault event(s):") + "</p>")
        out.append(
            table(
                ["time (s)", "kind", "state", "message"],
                [[e["time_s"], e["kind"], e["state"], e["message"]] for e in t["trips"]],
                [["", "fail", "", ""] for _ in t["trips"]],
            )
        )
    out.append(f"<details open><summary>All {t['events_total']} events</summary>")
    out.append(
        table(
            ["time (s)", "kind", "state", "message"],
            [[e["time_s"], e["kind"], e["state"], e["message"]] for e in t["events"]],
        )
    )
    if t["events_total"] > len(t["events"]):
        out.append(f'<p class="muted">first {len(t["events"])} shown; summary.json holds the same.</p>')
    out.append("</details>")
    out.append("</section>")
    return "\n".join(out)


def page(
    data: Mapping[str, Any],
    test_figures: Mapping[str, Sequence[FigureFile]],
    pair_figures: Sequence[FigureFile],
    flow: FigureFile | None,
    title: str = "Test report",
) -> str:
    """The whole report as HTML text."""
    tests, failures = data["tests"], data["failures"]
    out = [
        "<!DOCTYPE html>",
        '<html lang="en">',
        "<head>",
        '<meta charset="utf-8">',
        f"<title>{esc(title)}</title>",
        f"<style>{CSS}</style>",
        "</head>",
        "<body>",
        f"<h1>{esc(title)}</h1>",
    ]
    acc = data["acceptance"]
    out.append(verdict_banner(data["verdict"]))
    out.append(
        f"<p>{len(tests)} log(s) reported, {len(failures)} input(s) failed; acceptance: {acc['passed']} of "
        f"{acc['criteria']} criteria passed. Made by {esc(data['report']['generator'])} from the logs alone: "
        "regenerating it from the same logs gives the same report. Figures are defined in docs/analysis.md "
        "under the names shown here.</p>"
    )
    out.append(metadata_block(tests))
    out.append('<section id="tests"><h2>Tests</h2>')
    out.append(tests_table(tests))
    out.append("</section>")
    flagged = data["oscillation"]["flagged"]
    if flagged:
        out.append(oscillation_block(flagged))
    with_paper = bool(data["report"].get("paper_comparison"))
    out.append(
        "<nav><ul>"
        + "".join(
            f'<li><a href="#{a}">{esc(b)}</a></li>'
            for a, b in (
                ("metadata", "Test metadata"),
                ("tests", "Tests"),
                *((("oscillation", "Oscillation"),) if flagged else ()),
                ("inputs", "Inputs"),
                *((("campaign", "Campaign beside the paper"),) if with_paper else ()),
                ("pairs", "Speed compensation pairs"),
                ("acceptance", "Acceptance"),
                ("flow", "Flow consumption"),
            )
        )
        + "".join(
            f'<li><a href="#test-{esc(t["slug"])}">Test: {esc(t["run"].get("test_name") or t["slug"])}</a></li>'
            for t in tests
        )
        + "</ul></nav>"
    )
    out.append('<section id="inputs"><h2>Inputs</h2>')
    for f in failures:
        out.append(f'<p class="error">{esc(f["message"])}</p>')
    out.append(
        table(
            ["input", "status"],
            [[i["path"], i["status"]] for i in data["inputs"]],
            [["", "pass" if i["status"] == "reported" else "fail"] for i in data["inputs"]],
        )
    )
    out.append("</section>")
    if with_paper:
        out.append('<section id="campaign"><h2>Campaign beside the paper (section 6)</h2>')
        out.append(
            table(
                ["figure", "paper", "source", "measured", "measured / paper", "test", "segment"],
                [
                    [
                        r["key"],
                        r["paper"],
                        r["paper_source"],
                        r["measured"],
                        r["ratio"],
                        r["test"],
                        r["segment"] if r["segment"] is not None else r["note"],
                    ]
                    for r in data["paper"]
                ],
            )
        )
        out.append("</section>")
    out.append('<section id="pairs"><h2>Speed compensation: pairs</h2>')
    if data["pairs"]:
        out.append(
            "<p>dp reduction factor = dp amplitude without / with compensation; artificial stiffness k_art = "
            "residual force amplitude ±(F - F_c) / displacement amplitude ±x, beside the passive lateral "
            "stiffness k (docs/analysis.md).</p>"
        )
        out.append(
            table(
                [
                    "case",
                    "without (test: segment)",
                    "with (test: segment)",
                    "dp reduction factor",
                    "residual force amplitude off (N)",
                    "residual force amplitude on (N)",
                    "k_art off (N/m)",
                    "k_art on (N/m)",
                    "k (N/m)",
                    "k_art on / k",
                ],
                [
                    [
                        p["case"],
                        f"{p['off']['test']}: {p['off']['segment']}",
                        f"{p['on']['test']}: {p['on']['segment']}",
                        p["figures"]["reduction_factor"],
                        p["figures"]["residual_force_off_N"],
                        p["figures"]["residual_force_on_N"],
                        p["figures"]["artificial_stiffness_off_N_m"],
                        p["figures"]["artificial_stiffness_on_N_m"],
                        p["figures"]["passive_stiffness_N_m"],
                        p["figures"]["stiffness_ratio_on"],
                    ]
                    for p in data["pairs"]
                ],
            )
        )
        out.extend(figure(ff) for ff in pair_figures)
    else:
        out.append('<p class="muted">No disturbance was run both with and without speed compensation.</p>')
    if data["unpaired"]:
        out.append(
            '<p class="muted">Unpaired disturbances: '
            + esc(", ".join(f"{u['test']}: {u['segment']}" for u in data["unpaired"]))
            + "</p>"
        )
    out.append("</section>")
    out.append('<section id="acceptance"><h2>Acceptance</h2>')
    rows = [
        [
            t["slug"],
            v["criterion"],
            v["residual_force_N"],
            v["rms_force_error_N"],
            v["raw_half_peak_to_peak_N"],
            v["hf_rms_N"],
            verdict_cell(v["passed"]),
            v["message"],
        ]
        for t in tests
        for v in t["acceptance"]
    ]
    if rows:
        head = [
            "test",
            "criterion",
            "peak |F - F_c| after settling (N)",
            "rms F - F_c (N)",
            "raw half peak-to-peak (N)",
            "rms above band floor (N)",
        ]
        out.append(table([*head, "result", "message"], rows))
    else:
        out.append('<p class="muted">No procedure in these logs states acceptance limits.</p>')
    out.append("</section>")
    out.append('<section id="flow"><h2>Flow consumption</h2>')
    out.append(figure(flow) if flow is not None else '<p class="muted">No disturbance segment with flow data.</p>')
    out.append("</section>")
    for t in tests:
        out.append(test_section(t, test_figures.get(t["slug"], [])))
    out.extend(["</body>", "</html>", ""])
    return "\n".join(out)
