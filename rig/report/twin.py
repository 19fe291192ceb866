"""Measured beside simulated: a test's force, pressures and velocity drawn over the digital twin's, with
the per-segment differences (``rig report LOGS --twin OVERLAY.toml``).

The report stays a function of its inputs: the command layer replays each log's commands through the
twin (sim_backend.twin.replay) and hands the traces in as :class:`TwinTrace`; nothing here runs a
simulation. Differences are measured minus twin over each segment's rows, in SI units.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from rig.report.figures import COLORS, WIDTH_IN, FigureFile, _decimate, _style, render
from rig.report.spans import Span

# (key, label, unit shown, scale from SI to the unit shown)
CHANNELS: tuple[tuple[str, str, str, float], ...] = (
    ("force_N", "force F", "kN", 1e-3),
    ("p1_Pa", "chamber pressure p1", "MPa", 1e-6),
    ("p2_Pa", "chamber pressure p2", "MPa", 1e-6),
    ("velocity_m_s", "velocity", "mm/s", 1e3),
)


@dataclass(frozen=True)
class TwinTrace:
    """A log's measured channels and the twin's answer to its commands, at the log's row times (SI)."""

    overlay: str  # the configuration the twin ran with (the log's own, with this file over it)
    t_s: np.ndarray
    measured: Mapping[str, np.ndarray]
    twin: Mapping[str, np.ndarray]
    trip_causes: tuple[str, ...] = ()


def segment_differences(trace: TwinTrace, spans: Sequence[Span]) -> list[dict[str, Any]]:
    """Per segment: rms and largest |measured - twin| of each channel over the segment's rows (SI
    units, keys ``<channel>_rms`` / ``<channel>_max``); None where the segment has no rows or the
    twin went non-finite."""
    out: list[dict[str, Any]] = []
    t = trace.t_s
    for sp in spans:
        sel = (t >= sp.t_start_s) & (t < sp.t_end_s)
        row: dict[str, Any] = {"segment": sp.index, "name": sp.name, "rows": int(sel.sum())}
        for key, _label, _unit, _scale in CHANNELS:
            d = trace.measured[key][sel] - trace.twin[key][sel]
            ok = bool(d.size) and bool(np.all(np.isfinite(d)))
            row[f"{key}_rms"] = float(np.sqrt(np.mean(d * d))) if ok else None
            row[f"{key}_max"] = float(np.max(np.abs(d))) if ok else None
        out.append(row)
    return out


def twin_figure(slug: str, name: str, trace: TwinTrace) -> FigureFile:
    """Force, pressures and velocity, measured and twin, over the whole test."""
    fig, axes = plt.subplots(3, 1, figsize=(WIDTH_IN, 7.0), sharex=True)
    panels = [
        (axes[0], ("force_N",), "force F (kN)"),
        (axes[1], ("p1_Pa", "p2_Pa"), "chamber pressures p1, p2 (MPa)"),
        (axes[2], ("velocity_m_s",), "velocity (mm/s)"),
    ]
    units = {key: (label, unit, scale) for key, label, unit, scale in CHANNELS}
    for ax, keys, ylabel in panels:
        for key in keys:
            label, unit, scale = units[key]
            tt, ym = _decimate(trace.t_s, trace.measured[key])
            ax.plot(tt, ym * scale, color=COLORS["response"], lw=0.8, label=f"{label}, measured")
            tt, ys = _decimate(trace.t_s, trace.twin[key])
            ax.plot(tt, ys * scale, color=COLORS["command"], lw=0.8, ls="--", label=f"{label}, twin")
        _style(ax, "time (s)" if ax is axes[2] else "", ylabel)
        ax.legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{name}: measured and the twin ({trace.overlay})", fontsize=10)
    fig.tight_layout()
    return FigureFile(f"{slug}-twin.png", f"{name}: measured beside the twin", render(fig))


def twin_summary(trace: TwinTrace, spans: Sequence[Span]) -> dict[str, Any]:
    """What summary.json says of the comparison for one test."""
    return {
        "overlay": trace.overlay,
        "trip_causes": list(trace.trip_causes),
        "segments": segment_differences(trace, spans),
    }


__all__ = ["CHANNELS", "TwinTrace", "segment_differences", "twin_figure", "twin_summary"]
