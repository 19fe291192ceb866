"""The campaign beside the paper: the figures the paper states (section 6, and section 4's flow), and
each figure a reported segment measures, under the same keys as the paper-table benchmark.

``PAPER`` holds the paper's figures with where they come from. A segment measures a key when it runs
that case: a +/-12.5 mm disturbance at the key's force level and frequency (residual force, pressure
differential; a compensation pair for the reduction factor), the 0 -> 55 kN ramp (Figure 8), the
+/-5 kN sweep (Figure 9), the +/-20 mm 0.5 Hz disturbance (flow). Figures the logs cannot give (loop
margins, real-time factor) are listed as not measured; :func:`design_figures` gives the margins from
the linearised loop (rig.control.design), and bench/paper_table.py the real-time factor of its runs.

    rows = comparison(tests, pairs)          # the report's analysis of the logs (rig.report.build)
    figures, extra = measured(rows)          # key -> value: the paper's keys, and the others
    print(format_table(figures))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.report.metrics import SpanResult, TestResult
from rig.report.pairing import Pair, compensation_on, disturbance_case

if TYPE_CHECKING:
    from rig.config import RigConfig


@dataclass(frozen=True)
class PaperFigure:
    """A figure as the paper states it (None: shown in a plot only, or not in the paper), and where."""

    value: float | None
    source: str


PAPER: dict[str, PaperFigure] = {
    "reduction_factor_0N_0.5Hz": PaperFigure(8.3, "section 6, Figure 11"),
    "reduction_factor_0N_2Hz": PaperFigure(7.0, "section 6, Figure 12"),
    "residual_N_0N_0.5Hz_comp": PaperFigure(1700.0, "section 6, Figure 11"),
    "residual_N_0N_0.5Hz_nocomp": PaperFigure(8.3 * 1700.0, "derived: 8.3 x 1,700 N (Figure 11)"),
    "residual_N_0N_2Hz_comp": PaperFigure(3500.0, "section 6, Figure 12"),
    "residual_N_0N_2Hz_nocomp": PaperFigure(7.0 * 3500.0, "derived: 7.0 x 3,500 N (Figure 12)"),
    "dp_MPa_33kN_0.5Hz_comp": PaperFigure(0.75, "section 6, Figure 13"),
    "residual_N_33kN_0.5Hz_comp": PaperFigure(2100.0, "section 6, Figure 13"),
    "dp_MPa_33kN_1Hz_comp": PaperFigure(1.2, "section 6, Figure 14"),
    "residual_N_33kN_1Hz_comp": PaperFigure(3400.0, "section 6, Figure 14"),
    "ramp_55kN_max_error_N": PaperFigure(None, "Figure 8 (plot only)"),
    "ramp_55kN_overshoot_pct": PaperFigure(None, "Figure 8 (plot only)"),
    "bandwidth_5kN_Hz": PaperFigure(None, "Figure 9 (plot only)"),
    "phase_10Hz_deg": PaperFigure(None, "Figure 9 (plot only)"),
    "flow_lpm_20mm_0.5Hz": PaperFigure(6.7, "section 4"),
    "gain_margin_dB": PaperFigure(8.0, "section 5: at least 8 dB (external loop, worst 0-55 kN, both valve sides)"),
    "phase_margin_deg": PaperFigure(
        60.0, "section 5: about 60 degrees (external loop, worst 0-55 kN, both valve sides)"
    ),
    "realtime_factor": PaperFigure(None, "not in the paper"),
}

DISTURBANCE_M = 0.0125  # +/- 12.5 mm, section 6
AMPLITUDE_TOL_M = 0.5e-3
FLOW_AMPLITUDE_M = 0.020
FLOW_FREQUENCY_HZ = 0.5
RAMP_FINAL_N = 55000.0
RAMP_TOL_N = 1000.0
SWEEP_AMPLITUDE_N = 5000.0
SWEEP_TOL_N = 250.0


def force_key(force_N: float) -> str:
    """0N, 33kN ... as in PAPER's keys (nearest kN; below 500 N counts as zero)."""
    return "0N" if abs(force_N) < 500.0 else f"{round(force_N / 1000.0):g}kN"


def frequency_key(f_Hz: float) -> str:
    return f"{float(f'{f_Hz:.3g}'):g}Hz"


def span_measures(sr: SpanResult) -> list[tuple[str, float | None]]:
    """(paper key, measured value) for what one segment measures."""
    fig, p, kind = sr.figures, sr.span.parameters, sr.span.kind
    out: list[tuple[str, float | None]] = []
    if kind == "sine_disturbance":
        case = disturbance_case(sr)
        if case is None:
            return out
        fk, qk = force_key(case.force_N), frequency_key(case.frequency_Hz)
        comp = compensation_on(sr)
        if abs(case.amplitude_m - DISTURBANCE_M) <= AMPLITUDE_TOL_M and comp is not None:
            out.append((f"residual_N_{fk}_{qk}_{'comp' if comp else 'nocomp'}", fig.get("residual_force_N")))
            if comp:
                dp = fig.get("dp_amplitude_Pa")
                out.append((f"dp_MPa_{fk}_{qk}_comp", None if dp is None else dp / 1e6))
        if (
            abs(case.amplitude_m - FLOW_AMPLITUDE_M) <= AMPLITUDE_TOL_M
            and abs(case.frequency_Hz - FLOW_FREQUENCY_HZ) < 1e-3
        ):
            out.append(("flow_lpm_20mm_0.5Hz", fig.get("mean_abs_flow_l_min")))
    elif kind == "ramp":
        final, height = fig.get("ramp_final_N"), fig.get("ramp_step_height_N")
        if (
            final is not None
            and height is not None
            and abs(final - RAMP_FINAL_N) <= RAMP_TOL_N
            and abs(height - RAMP_FINAL_N) <= 2 * RAMP_TOL_N
        ):
            out += [
                ("ramp_55kN_max_error_N", fig.get("ramp_max_error_N")),
                ("ramp_55kN_overshoot_pct", fig.get("ramp_overshoot_pct")),
            ]
    elif kind == "sweep":
        amp = p.get("amplitude_N")
        if isinstance(amp, (int, float)) and abs(amp - SWEEP_AMPLITUDE_N) <= SWEEP_TOL_N:
            out += [("bandwidth_5kN_Hz", fig.get("bandwidth_3dB_Hz")), ("phase_10Hz_deg", fig.get("phase_10Hz_deg"))]
    return out


def comparison(tests: Sequence[TestResult], pairs: Sequence[Pair]) -> list[dict[str, Any]]:
    """Rows of the campaign table: every paper key, with each measurement of it (or none)."""
    found: dict[str, list[dict[str, Any]]] = {}
    for t in tests:
        for sr in t.spans:
            for key, value in span_measures(sr):
                found.setdefault(key, []).append(
                    {"measured": value, "test": t.slug, "segment": sr.span.name, "segment_index": sr.span.index}
                )
    for pr in pairs:
        if abs(pr.case.amplitude_m - DISTURBANCE_M) > AMPLITUDE_TOL_M:
            continue
        key = f"reduction_factor_{force_key(pr.case.force_N)}_{frequency_key(pr.case.frequency_Hz)}"
        (to, so), (tn, sn) = pr.off, pr.on
        where = f"{so.span.name} / {sn.span.name}" if to is tn else f"{so.span.name} / {tn.slug}: {sn.span.name}"
        found.setdefault(key, []).append(
            {
                "measured": pr.figures.get("reduction_factor"),
                "test": to.slug,
                "segment": where,
                "segment_index": so.span.index,
            }
        )
    rows: list[dict[str, Any]] = []
    keys = list(PAPER) + sorted(k for k in found if k not in PAPER)
    for key in keys:
        ref = PAPER.get(key)
        paper_value = None if ref is None else ref.value
        source = "" if ref is None else ref.source
        for m in found.get(key, [None]):
            measured = None if m is None else m["measured"]
            ratio = measured / paper_value if measured is not None and paper_value else None
            rows.append(
                {
                    "key": key,
                    "paper": paper_value,
                    "paper_source": source,
                    "measured": measured,
                    "ratio": ratio,
                    "test": None if m is None else m["test"],
                    "segment": None if m is None else m["segment"],
                    "note": "" if m is not None else "not measured by these logs",
                }
            )
    return rows


def measured(rows: Iterable[Mapping[str, Any]]) -> tuple[dict[str, float], dict[str, float]]:
    """The comparison's rows as figures: (PAPER's keys in its order, every other key measured). A key
    measured more than once takes its first measurement (the campaign's order); one not measured is NaN."""
    first: dict[str, float] = {}
    for row in rows:
        value = row.get("measured")
        if row["key"] not in first and isinstance(value, (int, float)):
            first[row["key"]] = float(value)
    figures = {key: first.get(key, math.nan) for key in PAPER}
    extra = {key: value for key, value in first.items() if key not in PAPER}
    return figures, extra


def figures_from_logs(paths: Sequence[str | Path]) -> tuple[dict[str, float], dict[str, float]]:
    """:func:`measured` of the logs named or found under ``paths``, analysed as `rig report` analyses them."""
    from rig.report.collect import expand_inputs, file_sha256, iter_logs
    from rig.report.metrics import analyse_log
    from rig.report.pairing import find_pairs

    files, failures = expand_inputs(list(paths))
    if failures:
        _raise_first(failures)
    tests: list[TestResult] = []
    taken: set[str] = set()
    for path, log, failure in iter_logs(files):
        if failure is not None:
            _raise_first([failure])
        opened: Any = log
        with opened:
            tests.append(analyse_log(opened, path, file_sha256(path), _slug(path, taken)))
    pairs, _unpaired = find_pairs(tests)
    return measured(comparison(tests, pairs))


def _raise_first(failures: Sequence[Any]) -> None:
    """A log that cannot be analysed: LogError naming it (the figures would silently miss its keys)."""
    from rig.errors import LogError

    raise LogError("; ".join(f.message for f in failures))


def _slug(path: Path, taken: set[str]) -> str:
    from rig.report.build import slug_for

    return slug_for(path, taken)


def design_figures(cfg: RigConfig) -> tuple[dict[str, float], dict[str, float]]:
    """The loop margins section 5 states, from the linearised loop (rig.control.design): the external
    loop's, worst over 0 to 55 kN on both metering sides of the valve; and, per force level, the
    margins and the linear bandwidth holding the force."""
    from rig.control.design import PAPER_FORCES_N, range_report

    rep = range_report(cfg, forces_N=PAPER_FORCES_N, compensation=(True,))
    ext = rep.worst(("external",))
    figures = {"gain_margin_dB": ext.gain_margin.value, "phase_margin_deg": ext.phase_margin.value}
    extra: dict[str, float] = {}
    for force in PAPER_FORCES_N:
        at = rep.select((force,))
        w = at.worst(("external",))
        tag = f"{force / 1000:g}kN"
        extra[f"phase_margin_deg_{tag}"] = w.phase_margin.value
        extra[f"gain_margin_dB_{tag}"] = w.gain_margin.value
        # the linear bandwidth holding the force: the metering side, the law's first state (holding)
        hold = next(r for r in at.reports if r.side in ("metering", "spool +"))
        extra[f"linear_bandwidth_Hz_{tag}"] = math.nan if hold.bandwidth_Hz is None else hold.bandwidth_Hz
    return figures, extra


def format_table(figures: Mapping[str, float], measured_on: str = "twin") -> str:
    """The figures beside the paper's, as a text table (a figure not measured: "-")."""
    lines = [f"{'figure':32s} {measured_on:>12s} {'paper':>10s}  source"]
    for key, value in figures.items():
        ref = PAPER.get(key)
        pv = "" if ref is None or ref.value is None else f"{ref.value:10.4g}"
        src = "" if ref is None else ref.source
        shown = "-" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:12.4g}"
        lines.append(f"{key:32s} {shown:>12s} {pv:>10s}  {src}")
    return "\n".join(lines)
