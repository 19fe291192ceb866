"""The report's figures as PNG bytes (matplotlib, Agg backend), every axis labelled with its unit.

Time histories are drawn from min/max envelopes (one column per pixel), never from millions of
points. PNGs carry no software or date metadata, so the same logs give the same bytes.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402  (after the backend is chosen)
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from rig.report.metrics import SpanResult, TestResult  # noqa: E402
from rig.report.pairing import Pair, compensation_on  # noqa: E402

DPI = 100
WIDTH_IN = 12.0
MAX_SPAN_FIGURES = 12  # ramp and Bode figures per test
COLORS = {"command": "#1f77b4", "response": "#d62728", "off": "#7f7f7f", "on": "#2ca02c", "third": "#9467bd"}


@dataclass(frozen=True)
class FigureFile:
    """One figure: file name (under figures/), caption and PNG bytes."""

    name: str
    caption: str
    png: bytes


def render(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def _style(ax: Any, xlabel: str | None, ylabel: str) -> None:
    if xlabel:
        ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)


def _plot_trace(ax: Any, test: TestResult, name: str, scale: float, label: str, color: str) -> bool:
    tr = test.traces.get(name)
    if tr is None:
        return False
    x, y = tr.polyline()
    ax.plot(x, y * scale, lw=0.7, color=color, label=label)
    return True


def _marks(ax: Any, test: TestResult) -> None:
    for sr in test.spans:
        ax.axvline(sr.span.t_start_s, color="0.75", lw=0.6, zorder=0)
    for tr in test.trips:
        if tr["time_s"] is not None:
            ax.axvline(tr["time_s"], color="#d62728", lw=1.0, ls="--", zorder=0)


def time_histories(test: TestResult) -> FigureFile:
    """Force command and feedback, p1 and p2, dp, position and velocity (and flow) against time."""
    panels = [
        (
            "force (kN)",
            [
                ("force_command", 1e-3, "command F_c", COLORS["command"]),
                ("force", 1e-3, "feedback F", COLORS["response"]),
            ],
        ),
        ("line pressure (MPa)", [("p1", 1e-6, "p1", COLORS["command"]), ("p2", 1e-6, "p2", COLORS["response"])]),
        ("pressure differential dp (MPa)", [("dp", 1e-6, "dp = p1 - p2", COLORS["third"])]),
        (
            "position (mm)",
            [
                ("position_command", 1e3, "command", COLORS["command"]),
                ("position", 1e3, "measured", COLORS["response"]),
            ],
        ),
        ("velocity (mm/s)", [("velocity", 1e3, "relative velocity", COLORS["third"])]),
    ]
    if "flow" in test.traces:
        panels.append(("actuator flow (l/min)", [("flow", 60000.0, "flow", COLORS["on"])]))
    fig, axes = plt.subplots(len(panels), 1, figsize=(WIDTH_IN, 1.9 * len(panels) + 0.8), sharex=True)
    for ax, (ylabel, lines) in zip(axes, panels, strict=True):
        drawn = [_plot_trace(ax, test, n, s, lab, col) for n, s, lab, col in lines]
        _marks(ax, test)
        _style(ax, None, ylabel)
        if sum(drawn) > 1:
            ax.legend(loc="upper right", fontsize=8)
        if not any(drawn):
            ax.text(0.5, 0.5, "not recorded", transform=ax.transAxes, ha="center", va="center", color="0.5")
    axes[-1].set_xlabel("time since run start (s)")
    fig.suptitle(f"{test.name}: time histories (grey lines: segment starts; red dashed: trips and limits)", fontsize=11)
    fig.tight_layout()
    return FigureFile(f"{test.slug}-time.png", f"{test.name}: time histories", render(fig))


def _decimate(t: np.ndarray, *ys: np.ndarray, columns: int = 1500) -> tuple[np.ndarray, ...]:
    """Min/max envelope of arrays for plotting (unchanged when short)."""
    if t.size <= 2 * columns:
        return (t, *ys)
    edges = np.linspace(0, t.size, columns + 1).astype(np.int64)[:-1]
    tt = np.repeat(np.add.reduceat(t, edges) / np.diff(np.append(edges, t.size)), 2)
    out = [np.column_stack([np.minimum.reduceat(y, edges), np.maximum.reduceat(y, edges)]).ravel() for y in ys]
    return (tt, *out)


def ramp_figure(test: TestResult, sr: SpanResult) -> FigureFile | None:
    """Figure 8: force command and response to a ramp, with the tracking error."""
    s = sr.series.get("ramp")
    if s is None:
        return None
    t, c, y = s["t_s"], s["command_N"], s["force_N"]
    tt, cc, yy, ee = _decimate(t, c, y, c - y)
    fig, (a1, a2) = plt.subplots(
        2, 1, figsize=(WIDTH_IN * 0.75, 6.0), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    a1.plot(tt, cc * 1e-3, color=COLORS["command"], lw=1.0, label="command F_c")
    a1.plot(tt, yy * 1e-3, color=COLORS["response"], lw=1.0, label="response F")
    f = sr.figures
    for x in (f.get("ramp_start_s"), f.get("ramp_end_s")):
        if x is not None:
            a1.axvline(x, color="0.7", lw=0.6)
            a2.axvline(x, color="0.7", lw=0.6)
    _style(a1, None, "force (kN)")
    a1.legend(loc="lower right", fontsize=8)
    a2.plot(tt, ee * 1e-3, color=COLORS["third"], lw=0.9)
    _style(a2, "time since run start (s)", "tracking error F_c - F (kN)")
    txt = (
        f"max error {_num(f.get('ramp_max_error_N'), 1e-3, 'kN')}, overshoot "
        f"{_num(f.get('ramp_overshoot_pct'), 1.0, '%')}, lag {_num(f.get('ramp_lag_s'), 1e3, 'ms')}, "
        f"2 % settling {_num(f.get('ramp_settling_time_s'), 1.0, 's')}"
    )
    a1.set_title(f"{test.name}: {sr.span.name} (Figure 8 style)\n{txt}", fontsize=10)
    fig.tight_layout()
    return FigureFile(
        f"{test.slug}-ramp-{sr.span.index}.png", f"{test.name}: {sr.span.name}: ramp response", render(fig)
    )


def _num(x: float | None, scale: float, unit: str) -> str:
    return "n/a" if x is None else f"{x * scale:.3g} {unit}"


def bode_figure(test: TestResult, sr: SpanResult) -> FigureFile | None:
    """Frequency response of F to F_c: gain, phase and coherence, with the -3 dB rule drawn and stated."""
    b = sr.series.get("bode")
    if b is None:
        return None
    f, g, ph = b["frequency_Hz"], b["gain"], b["phase_deg"]
    coh = b.get("coherence")
    fig, (a1, a2, a3) = plt.subplots(
        3, 1, figsize=(WIDTH_IN * 0.75, 8.0), sharex=True, gridspec_kw={"height_ratios": [3, 2, 1.3]}
    )
    a1.semilogx(f, 20 * np.log10(g), "o-", color=COLORS["command"], ms=4, label="gain")
    ref = 20 * math.log10(g[0])
    rule = (
        f"-3 dB rule: bandwidth = lowest frequency where the gain falls 3 dB below its value at the lowest "
        f"measured frequency ({ref:+.2f} dB at {f[0]:.3g} Hz), so the line is at {ref - 3.0:+.2f} dB"
    )
    a1.axhline(ref - 3.0, color="0.5", ls="--", lw=0.8, label=f"{ref - 3.0:+.2f} dB (3 dB below {ref:+.2f} dB)")
    bw = b.get("bandwidth_3dB_Hz")
    if bw is not None:
        for ax in (a1, a2, a3):
            ax.axvline(bw, color=COLORS["response"], lw=0.9, ls=":")
        a1.annotate(
            f"-3 dB bandwidth {bw:.3g} Hz",
            (bw, ref - 3.0),
            textcoords="offset points",
            xytext=(6, 6),
            fontsize=9,
            color=COLORS["response"],
        )
    _style(a1, None, "gain |F / F_c| (dB)")
    a1.legend(loc="lower left", fontsize=8)
    a2.semilogx(f, np.unwrap(ph, period=360.0), "o-", color=COLORS["third"], ms=4)
    _style(a2, None, "phase of F about F_c (deg)")
    if coh is not None and np.isfinite(coh).any():
        a3.semilogx(f, coh, "o-", color=COLORS["on"], ms=3)
    else:
        a3.text(0.5, 0.5, "not estimated", transform=a3.transAxes, ha="center", va="center", color="0.5")
    a3.set_ylim(-0.05, 1.05)
    _style(a3, "frequency (Hz)", "coherence (-)")
    p10 = sr.figures.get("phase_10Hz_deg")
    a1.set_title(
        f"{test.name}: {sr.span.name}: frequency response ({b.get('estimator', '')})\n"
        f"-3 dB bandwidth {_num(bw, 1.0, 'Hz')}, phase at 10 Hz {_num(p10, 1.0, 'deg')}",
        fontsize=10,
    )
    fig.text(0.01, 0.005, rule, fontsize=7.5, color="0.3", wrap=True)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return FigureFile(
        f"{test.slug}-frf-{sr.span.index}.png", f"{test.name}: {sr.span.name}: frequency response", render(fig)
    )


def spectrum_figure(test: TestResult) -> FigureFile | None:
    """Force error spectrum: Welch amplitude spectral density of F - F_c over each sine segment's steady cycles."""
    rows = [(sr, sr.series["spectrum"]) for sr in test.spans if "spectrum" in sr.series]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(WIDTH_IN * 0.75, 4.2))
    cmap = plt.get_cmap("tab10")
    for i, (sr, sp) in enumerate(rows):
        f, p = sp["frequency_Hz"][1:], sp["psd_N2_Hz"][1:]
        on = compensation_on(sr)
        comp = "?" if on is None else ("on" if on else "off")
        ax.loglog(f, np.sqrt(np.maximum(p, 1e-30)), lw=0.9, color=cmap(i % 10), label=f"{sr.span.name} (comp. {comp})")
    _style(ax, "frequency (Hz)", "force error spectrum of F - F_c (N/√Hz)")
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{test.name}: force error spectra (Welch, steady cycles of each sine segment)", fontsize=10)
    fig.tight_layout()
    return FigureFile(f"{test.slug}-spectra.png", f"{test.name}: force error spectra", render(fig))


def pair_figure(pair: Pair, number: int) -> FigureFile | None:
    """Figures 11-14 style: one cycle (cycle-averaged) of dp and force error, compensation off and on."""
    so, sn = pair.off[1], pair.on[1]
    wo, wn = so.series.get("waveforms", {}), sn.series.get("waveforms", {})
    if "dp" not in wo or "dp" not in wn:
        return None
    fig, axes = plt.subplots(1, 3, figsize=(WIDTH_IN, 3.8))
    panels = [
        ("dp", 1e-6, "pressure differential dp (MPa)"),
        ("force_error", 1e-3, "force error F - F_c, cycle-averaged (kN)"),
        ("position", 1e3, "position (mm)"),
    ]
    for ax, (name, scale, ylabel) in zip(axes, panels, strict=True):
        for w, label, color in ((wo, "compensation off", COLORS["off"]), (wn, "compensation on", COLORS["on"])):
            if name in w:
                ph = (np.arange(w[name].size) + 0.5) / w[name].size
                ax.plot(ph, w[name] * scale, color=color, lw=1.4, label=label)
        _style(ax, "phase in the disturbance cycle (cycles)", ylabel)
    axes[0].legend(fontsize=8)
    red = pair.figures.get("reduction_factor")
    fig.suptitle(f"{pair.case.label}: cycle-averaged waveforms, dp reduction factor {_num(red, 1.0, '')}", fontsize=11)
    fig.tight_layout()
    return FigureFile(f"pair-{number}.png", f"Pair {number}: {pair.case.label}", render(fig))


def overlay_figure(pair: Pair, number: int) -> FigureFile | None:
    """Off/on overlay in time: the first raw steady cycles of F - F_c and dp, compensation off and on."""
    wo, wn = pair.off[1].series.get("overlay"), pair.on[1].series.get("overlay")
    if not wo or not wn:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(WIDTH_IN, 3.6))
    panels = [("force_error", 1e-3, "force error F - F_c (kN)"), ("dp", 1e-6, "pressure differential dp (MPa)")]
    for ax, (name, scale, ylabel) in zip(axes, panels, strict=True):
        for w, lab, color in ((wo, "compensation off", COLORS["off"]), (wn, "compensation on", COLORS["on"])):
            if name in w:
                tt, yy = _decimate(w["t_s"], w[name])
                ax.plot(tt, yy * scale, color=color, lw=0.9, label=lab)
        _style(ax, "time from the start of the steady cycles (s)", ylabel)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{pair.case.label}: off/on overlay, raw samples of the first steady cycles", fontsize=11)
    fig.tight_layout()
    return FigureFile(
        f"pair-{number}-time.png", f"Pair {number}: {pair.case.label}: off/on overlay in time", render(fig)
    )


def flow_figure(tests: Sequence[TestResult], paper: bool = False) -> FigureFile | None:
    """Mean |flow| of every disturbance segment; with ``paper``, the paper's 6.7 l/min (section 4) beside it."""
    rows = [
        (f"{t.slug}: {sr.span.name}", sr.figures["mean_abs_flow_l_min"])
        for t in tests
        for sr in t.spans
        if sr.span.kind == "sine_disturbance" and sr.figures.get("mean_abs_flow_l_min") is not None
    ]
    if not rows:
        return None
    fig, ax = plt.subplots(figsize=(WIDTH_IN * 0.75, 0.35 * len(rows) + 1.6))
    y = np.arange(len(rows))
    ax.barh(y, [v for _, v in rows], color=COLORS["command"])
    ax.set_yticks(y, [lab for lab, _ in rows], fontsize=8)
    ax.invert_yaxis()
    if paper:
        ax.axvline(6.7, color=COLORS["response"], ls="--", lw=0.9, label="paper: 6.7 l/min at ±20 mm, 0.5 Hz")
        ax.legend(fontsize=8, loc="lower right")
    _style(ax, "mean |actuator flow| over the steady cycles (l/min)", "segment")
    ax.set_title("Flow consumption of the disturbance segments", fontsize=10)
    fig.tight_layout()
    return FigureFile("flow.png", "Flow consumption", render(fig))


def figures_for_test(test: TestResult) -> list[FigureFile]:
    out = [time_histories(test)]
    extra = 0
    for sr in test.spans:
        if extra >= MAX_SPAN_FIGURES:
            break
        for maker in (ramp_figure, bode_figure):
            ff = maker(test, sr)
            if ff is not None:
                out.append(ff)
                extra += 1
    spectra = spectrum_figure(test)
    if spectra is not None:
        out.append(spectra)
    return out
