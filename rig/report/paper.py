"""The campaign beside the paper: each figure of rig.paper.PAPER (section 6, and section 4's flow)
that a reported segment measures, under the same keys as the paper-table benchmark.

A segment measures a key when it runs that case: a +/-12.5 mm disturbance at the key's force
level and frequency (residual force, pressure differential; a compensation pair for the
reduction factor), the 0 -> 55 kN ramp (Figure 8), the +/-5 kN sweep (Figure 9), the +/-20 mm
0.5 Hz disturbance (flow). Figures the logs cannot give (loop margins, real-time factor) are
listed as not measured.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rig.paper import DISTURBANCE_M, PAPER
from rig.report.metrics import SpanResult, TestResult
from rig.report.pairing import Pair, compensation_on, disturbance_case

AMPLITUDE_TOL_M = 0.5e-3
FLOW_AMPLITUDE_M = 0.020
FLOW_FREQUENCY_HZ = 0.5
RAMP_FINAL_N = 55000.0
RAMP_TOL_N = 1000.0
SWEEP_AMPLITUDE_N = 5000.0
SWEEP_TOL_N = 250.0


def force_key(force_N: float) -> str:
    """0N, 33kN ... as in rig.paper's keys (nearest kN; below 500 N counts as zero)."""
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
