"""Per-test figures: find a log's segments, read it once in blocks, and run each segment's analysis.

The pass reads the control channels (and the simulator's flow, if recorded) in blocks of
:data:`CHUNK_ROWS` rows, adds the derived ``force_error`` (F - F_c), hands each analysis the
rows of its windows, and keeps decimated time histories for the figures. Memory stays bounded
whatever the log's length (a ramp or sweep segment is kept whole, up to
:data:`rig.report.analyses.MAX_BUFFER_S`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.procedure.acceptance import Verdict
from rig.report import analyses as an
from rig.report.accumulators import EnvelopeSet, Trace
from rig.report.detect import _oscillation, detect_spans
from rig.report.spans import (
    Span,
    config_for_log,
    load_procedure_info,
    spans_from_boundaries,
    spans_from_segments,
)
from rig.report.survey import Survey, survey

CHUNK_ROWS = 65536
READ_CHANNELS = (
    "time",
    "force_command",
    "force",
    "p1",
    "p2",
    "dp",
    "velocity",
    "position_command",
    "position",
    "speed_compensation",
    "state",
    "supply_pressure",
    "valve_command",
)
PLOT_CHANNELS = (
    "force_command",
    "force",
    "p1",
    "p2",
    "dp",
    "position_command",
    "position",
    "velocity",
    "speed_compensation",
    "flow",
)
TRIP_KINDS = ("limit", "trip", "fault", "estop", "error", "overflow", "procedure")
TRIP_STATES = ("tripped", "estopped")
MAX_EVENTS = 5000
SINE_KINDS = ("sine_disturbance", "sine_force")


@dataclass
class SpanResult:
    span: Span
    figures: dict[str, float | None]
    info: dict[str, str]
    notes: list[str]
    series: dict[str, Any]


@dataclass
class TestResult:
    """Everything the report says about one log."""

    path: Path
    slug: str
    sha256: str
    info: dict[str, Any]
    spans: list[SpanResult]
    acceptance: list[dict[str, Any]]
    events: list[dict[str, Any]]
    events_total: int
    trips: list[dict[str, Any]]
    traces: dict[str, Trace]
    notes: list[str] = field(default_factory=list)
    segment_source: str = ""
    config_parsed: dict[str, Any] = field(default_factory=dict)  # the log's configuration (site, meta, rig)

    @property
    def name(self) -> str:
        return str(self.info.get("test_name") or self.path.stem)


def _config_value(parsed: dict[str, Any], cfg: Any, section: str, key: str) -> float:
    v = parsed.get(section, {}).get(key) if isinstance(parsed.get(section), dict) else None
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return float(v)
    return float(getattr(getattr(cfg, section), key))


def _text(v: Any) -> Any:
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def run_description(log: Any) -> dict[str, Any]:
    """What was run, on what, by whom and how it ended: the log's provenance, without host details."""
    meta = log.metadata
    info = log.run_info
    keys = (
        "software_version",
        "git_commit",
        "git_dirty",
        "start_time_utc",
        "end_time_utc",
        "procedure_sha256",
        "config_sha256",
        "created_by",
        "format_version",
        "host_time_zone",
        "dropped_rows",
        "dropped_blocks",
        "rejected_blocks",
    )
    out: dict[str, Any] = {k: _text(meta.get(k)) for k in keys}
    out.update(
        {
            "test_name": info.test_name,
            "campaign": info.campaign,
            "procedure_name": info.procedure_name,
            "operator": info.operator,
            "backend": info.backend,
            "seed": info.seed,
            "notes": info.notes,
            "parameters": info.parameters,
            "rate_Hz": log.rate_Hz,
            "status": log.status,
            "reason": log.reason,
            "complete": log.complete,
            "incomplete_note": log.incomplete_note,
            "rows": int(log.rows),
            "duration_s": float(log.duration_s),
        }
    )
    libs = meta.get("libraries", {})
    out["libraries"] = {k: _text(v) for k, v in sorted(libs.items())} if isinstance(libs, dict) else {}
    return out


def _first_time(log: Any) -> float:
    if log.rows == 0:
        return 0.0
    if "time" not in [c.name for c in log.channel_info]:
        return 0.0
    for chunk in log.iter_chunks(["time"], rows=1):
        return float(chunk["time"][0])
    return 0.0


def _fill_from_signals(span: Span, s: Survey) -> Span:
    """Frequency and amplitude of a sine segment whose parameters the log does not hold."""
    sel = (s.t_s >= span.t_start_s) & (s.t_s < span.t_end_s)
    if sel.sum() < 8:
        return span
    if span.kind == "sine_disturbance":
        osc, key = _oscillation(s.t_s[sel], s.position_command_m[sel], 1e-4), "amplitude_m"
    else:
        osc, key = _oscillation(s.t_s[sel], s.force_command_N[sel], 50.0), "amplitude_N"
    if not osc or not osc.get("regular"):
        return span
    f = osc["frequency_Hz"]
    # the steady cycles as measured, in the segment's terms: taper before them, cycles up to their end
    taper = max(0.0, (osc["t0"] - span.t_start_s) * f)
    params = {
        key: osc["amplitude"],
        "frequency_Hz": f,
        "cycles": (osc["t1"] - span.t_start_s) * f + taper,
        "taper_cycles": taper,
        "measured_from_signals": True,
    }
    return Span(
        span.index,
        span.name,
        span.kind,
        span.t_start_s,
        span.t_end_s,
        params,
        span.speed_compensation,
        span.planned_duration_s,
        span.source,
        span.segment,
        f,
    )


def plan_spans(log: Any, proc: Any, log_end_s: float) -> tuple[list[Span], str]:
    """The log's segments and where their description came from (see rig.report.spans)."""
    spans = spans_from_segments(log.segments(), proc)
    source = "segment events"
    s: Survey | None = None
    if not spans:
        if proc is not None and proc.segments:
            cycles = [int(round(seg.duration_s * log.rate_Hz)) for seg in proc.segments]
            s = survey(log, [c for c in cycles if c > 0])
            segs = [seg for seg, c in zip(proc.segments, cycles, strict=True) if c > 0]
            end = s.running_end_s if s.running_end_s is not None else log_end_s
            spans = spans_from_boundaries(segs, s.segment_starts_s, min(end, log_end_s))
            source = "procedure, timed by running cycles" if s.has_state else "procedure, timed from the log start"
        else:
            s = survey(log)
            spans = detect_spans(s, log_end_s)
            source = "detected from the signals"
    needs = [i for i, sp in enumerate(spans) if sp.kind in SINE_KINDS and "frequency_Hz" not in sp.parameters]
    if needs:
        s = s if s is not None else survey(log)
        for i in needs:
            spans[i] = _fill_from_signals(spans[i], s)
        source += "; sine parameters measured from the signals"
    return spans, source


def _route(windows: list[an.Window], t: np.ndarray, chunk: dict[str, np.ndarray], half_dt: float) -> None:
    t_lo, t_hi = float(t[0]), float(t[-1])
    for w in windows:
        a, b = w.t_a - half_dt, w.t_b - half_dt
        if b <= t_lo or a > t_hi:
            continue
        i = int(np.searchsorted(t, a, side="left"))
        j = int(np.searchsorted(t, b, side="left"))
        if j > i:
            w.sink({k: v[i:j] for k, v in chunk.items()})


def analyse_log(
    log: Any, path: Path, sha256: str, slug: str, progress: Callable[[int, int], None] | None = None
) -> TestResult:
    """Every figure of one open log (one pass over its rows)."""
    info = log.run_info
    desc = run_description(log)
    notes: list[str] = []
    if not log.complete:
        notes.append(f"incomplete log: {log.incomplete_note}; reported with what it holds")
    cfg, cfg_note = config_for_log(info.config_text, info.config_parsed)
    if cfg_note:
        notes.append(cfg_note)
    stiffness = _config_value(info.config_parsed, cfg, "vehicle", "lateral_stiffness_N_m")
    area = _config_value(info.config_parsed, cfg, "actuator", "area_m2")
    desc["passive_stiffness_N_m"] = stiffness
    desc["actuator_area_m2"] = area
    proc = load_procedure_info(info.procedure_text, info.parameters, cfg)
    if proc is not None and proc.note:
        notes.append(proc.note)
    events = log.events
    rate = float(log.rate_Hz)
    dt = 1.0 / rate
    t_first = _first_time(log)
    log_end = t_first + float(log.duration_s) + dt if log.rows else t_first
    spans, source = plan_spans(log, proc, log_end)
    truth_names = [c.name for c in log.truth_info]
    truth_flow = "actuator_flow" in truth_names

    analyses: list[tuple[int, str, an.Analysis]] = []
    for k, sp in enumerate(spans):
        analyses.append((k, "stats", an.SpanStats(sp, area)))
        p = sp.parameters
        if sp.kind in SINE_KINDS and isinstance(p.get("frequency_Hz"), (int, float)):
            f = float(p["frequency_Hz"])
            cycles = p.get("cycles") if isinstance(p.get("cycles"), (int, float)) else None
            taper = float(p.get("taper_cycles", 1.0) or 0.0)
            win = an.steady_window(sp, f, cycles, taper, log_end)
            if win is not None:
                analyses.append((k, "sine", an.SineAnalysis(sp, f, win, area, truth_flow, rate)))
                analyses.append((k, "oscillation", an.OscillationAnalysis(sp, win[0], win[1], f, f)))
        elif sp.kind == "ramp":
            after = an.RAMP_AFTER_DEFAULT_S
            nxt = spans[k + 1] if k + 1 < len(spans) else None
            if nxt is not None and nxt.kind == "hold" and abs(nxt.t_start_s - sp.t_end_s) < 2 * dt:
                after = min(nxt.duration_s, an.RAMP_AFTER_MAX_S)
            final = p.get("force_N") if isinstance(p.get("force_N"), (int, float)) else None
            analyses.append(
                (
                    k,
                    "ramp",
                    an.RampAnalysis(
                        sp, None if final is None else float(final), min(sp.t_end_s + after, log_end), rate, t_first
                    ),
                )
            )
        elif sp.kind == "sweep":
            analyses.append((k, "sweep", an.SweepAnalysis(sp, rate)))
        if not any(kk == k and what == "oscillation" for kk, what, _ in analyses):
            end = min(sp.t_end_s, log_end)
            analyses.append((k, "oscillation", an.OscillationAnalysis(sp, sp.t_start_s, end, sp.test_frequency_Hz)))
    checks: list[an.CriterionCheck] = []
    not_run: list[dict[str, Any]] = []
    for crit in proc.acceptance if proc is not None else ():
        targets = [sp for sp in spans if crit.segment is None or sp.name == crit.segment]
        if not targets:
            why = f"segment {crit.segment!r} did not run"
            missing = Verdict(crit, crit.segment or "", math.nan, math.nan, False, why)
            not_run.append(an.verdict_dict(missing, None))
        checks.extend(an.CriterionCheck(crit, sp) for sp in targets)

    windows = sorted((w for _, _, a in analyses for w in a.windows()), key=lambda w: w.t_a)
    windows += [w for c in checks for w in c.windows()]
    names = [c.name for c in log.channel_info]
    wanted = [n for n in READ_CHANNELS if n in names]
    env = EnvelopeSet(log.rows, [n for n in PLOT_CHANNELS])
    control = log.iter_chunks(wanted, rows=CHUNK_ROWS)
    truth = log.iter_chunks(["actuator_flow"], rows=CHUNK_ROWS, truth=True) if truth_flow else None
    try:
        _read_pass(log, control, truth, windows, env, t_first, dt, area, progress)
    except BaseException:
        for _, _, a in analyses:
            a.abort()
        raise

    results: list[SpanResult] = []
    for k, sp in enumerate(spans):
        merged = an.Outcome()
        for kk, what, a in analyses:
            if kk != k:
                continue
            o = a.outcome()
            if what == "sine":
                if sp.kind == "sine_disturbance":
                    an.disturbance_figures(o, stiffness)
                else:
                    an.sine_force_figures(o)
            merged.figures.update(o.figures)
            merged.info.update(o.info)
            merged.notes.extend(o.notes)
            merged.series.update(o.series)
        if sp.kind in SINE_KINDS and not any(kk == k and w == "sine" for kk, w, _ in analyses):
            merged.notes.append("fewer than one whole steady cycle (or no frequency): no sine figures")
        if not sp.completed:
            merged.notes.append(f"cut short: ran {sp.duration_s:.3f} s of {sp.planned_duration_s:.3f} s")
        results.append(SpanResult(sp, merged.figures, merged.info, merged.notes, merged.series))

    acceptance = [c.verdict() for c in checks] + not_run
    acceptance.sort(key=lambda v: (v["segment_index"] if v["segment_index"] is not None else 1 << 30, v["criterion"]))
    ev_rows = [event_row(e) for e in events]
    trips = [
        r
        for r in ev_rows
        if r["kind"] in TRIP_KINDS or (r["kind"] == "state" and str(r["data"].get("to", "")) in TRIP_STATES)
    ]
    traces = {n: env.trace(n) for n in PLOT_CHANNELS if env.has(n)}
    return TestResult(
        path,
        slug,
        sha256,
        desc,
        results,
        acceptance,
        ev_rows[:MAX_EVENTS],
        len(ev_rows),
        trips,
        traces,
        notes,
        source,
        dict(info.config_parsed),
    )


def _read_pass(
    log: Any,
    control: Any,
    truth: Any,
    windows: list[an.Window],
    env: EnvelopeSet,
    t_first: float,
    dt: float,
    area: float,
    progress: Callable[[int, int], None] | None,
) -> None:
    """The one pass: blocks of rows, derived channels, envelopes, and each window's rows to its analysis."""
    row0 = 0
    for chunk in control:
        n = next(iter(chunk.values())).shape[0] if chunk else 0
        if n == 0:
            continue
        # contiguous copies: faster to compute on, and the reader's block is freed at once
        c = {k: np.ascontiguousarray(v) for k, v in chunk.items()}
        if "time" not in c:
            c["time"] = (row0 + np.arange(n)) * dt + t_first
        if truth is not None:
            tc = next(truth, None)
            if tc is not None and tc["actuator_flow"].shape[0] == n:
                c["actuator_flow"] = np.ascontiguousarray(tc["actuator_flow"])
        if "force" in c and "force_command" in c:
            c["force_error"] = c["force"] - c["force_command"]
        flow = c.get("actuator_flow")
        c["flow"] = (
            flow
            if flow is not None and np.isfinite(flow).all()
            else (c["velocity"] * area if "velocity" in c else np.full(n, np.nan))
        )
        env.push(row0, c["time"], c)
        _route(windows, c["time"], c, 0.5 * dt)
        row0 += n
        if progress is not None:
            progress(row0, log.rows)


def event_row(e: Any) -> dict[str, Any]:
    t = e.time_s
    return {
        "time_s": t if isinstance(t, float) and math.isfinite(t) else None,
        "kind": e.kind,
        "state": e.state,
        "message": e.message,
        "data": e.data,
    }
