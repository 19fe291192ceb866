"""Segments recognised from the signals, for logs that neither record segment events nor hold a
procedure the report can read (a Python procedure, a foreign recorder).

Best effort on the decimated commands of a :class:`~rig.report.survey.Survey`, split where speed
compensation switches: a regular oscillation of the position command is a sine disturbance
(its steady cycles only); a stretch where the force command moves one way is a ramp, one where
it oscillates a sine force (one frequency) or a sweep (frequency unknown: statistics only).
What is not recognised is reported as one ``unknown`` span.
"""

from __future__ import annotations

import numpy as np

from rig.report.spans import Span
from rig.report.survey import Survey

MIN_POSITION_AMPLITUDE_M = 0.5e-3
MIN_FORCE_AMPLITUDE_N = 200.0
MIN_RAMP_STEP_N = 1000.0
MIN_RATE_N_S = 50.0  # slower than this the force command counts as holding
MERGE_GAP_S = 0.05
REGULARITY = 0.05  # crossing intervals within 5 % of their mean: one frequency
STEADY_FRACTION = 0.97  # cycles with at least this share of the largest amplitude are steady


def _regions(s: Survey) -> list[tuple[int, int]]:
    """Index ranges of the running part of the run, split where compensation switches."""
    if s.t_s.size == 0:
        return []
    if s.running.any():
        on = np.flatnonzero(s.running > 0.5)
        lo, hi = int(on[0]), int(on[-1]) + 1
    else:
        lo, hi = 0, s.t_s.size
    comp = s.compensation[lo:hi] > 0.5
    cuts = [lo, *(lo + 1 + np.flatnonzero(comp[1:] != comp[:-1])).tolist(), hi]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b - a >= 8]


def _oscillation(t: np.ndarray, x: np.ndarray, min_amplitude: float) -> dict | None:
    """Steady cycles of a single-frequency oscillation: start, end, frequency, amplitude, cycles."""
    hi, lo = float(x.max()), float(x.min())
    if (hi - lo) / 2 < min_amplitude:
        return None
    y = x - 0.5 * (hi + lo)
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if up.size < 3:
        return None
    frac = -y[up] / (y[up + 1] - y[up])
    tc = t[up] + frac * (t[up + 1] - t[up])
    intervals = np.diff(tc)
    if intervals.std() > REGULARITY * intervals.mean():
        return {"regular": False}
    amps = np.array([0.5 * (x[a : b + 1].max() - x[a : b + 1].min()) for a, b in zip(up[:-1], up[1:], strict=True)])
    steady = np.flatnonzero(amps >= STEADY_FRACTION * amps.max())
    i0, i1 = int(steady[0]), int(steady[-1]) + 1
    f = (i1 - i0) / (tc[i1] - tc[i0]) if tc[i1] > tc[i0] else 1.0 / intervals.mean()
    return {
        "regular": True,
        "t0": float(tc[i0]),
        "t1": float(tc[i1]),
        "frequency_Hz": float(f),
        "amplitude": float(np.median(amps[i0:i1])),
        "cycles": float(i1 - i0),
    }


def _force_stretches(t: np.ndarray, fc: np.ndarray) -> list[tuple[str, int, int]]:
    """(ramp | oscillation, first index, end index) of each stretch where the force command moves;
    stretches closer than ``MERGE_GAP_S`` are one (an oscillation's derivative passes zero at each peak)."""
    if t.size < 3 or float(fc.max() - fc.min()) < MIN_RAMP_STEP_N:
        return []
    rate = np.diff(fc) / np.diff(t)
    moving = np.abs(rate) > max(MIN_RATE_N_S, 1e-4 * float(np.abs(rate).max()))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(np.int8), [0]])))
    runs = [[int(a), int(b)] for a, b in zip(edges[::2], edges[1::2], strict=True)]
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and t[a] - t[merged[-1][1]] < MERGE_GAP_S:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    out = []
    for a, b in merged:
        r = rate[a:b][moving[a:b]]
        one_way = max(np.mean(r > 0), np.mean(r < 0)) >= 0.95
        if one_way and abs(fc[b] - fc[a]) >= MIN_RAMP_STEP_N:
            out.append(("ramp", a, b))
        elif not one_way:
            out.append(("oscillation", a, b))
    return out


def detect_spans(s: Survey, log_end_s: float) -> list[Span]:
    """Spans recognised in the survey's signals (source ``signals``)."""
    spans: list[Span] = []

    def add(name: str, kind: str, t0: float, t1: float, params: dict, comp: bool) -> None:
        spans.append(Span(len(spans), name, kind, t0, t1, params, comp, None, "signals"))

    for a, b in _regions(s):
        t = s.t_s[a:b]
        comp = bool(np.mean(s.compensation[a:b]) > 0.5)
        dist = _oscillation(t, s.position_command_m[a:b], MIN_POSITION_AMPLITUDE_M)
        if dist and dist["regular"]:
            add(
                f"disturbance {dist['frequency_Hz']:.3g} Hz (detected)",
                "sine_disturbance",
                dist["t0"],
                dist["t1"],
                {
                    "amplitude_m": dist["amplitude"],
                    "frequency_Hz": dist["frequency_Hz"],
                    "cycles": dist["cycles"],
                    "taper_cycles": 0.0,
                },
                comp,
            )
        fc = s.force_command_N[a:b]
        for what, i, j in _force_stretches(t, fc):
            t0, t1 = float(t[i]), float(t[min(j, t.size - 1)])
            if what == "ramp":
                final = float(fc[j])
                add(
                    f"ramp to {final:.0f} N (detected)",
                    "ramp",
                    t0,
                    min(t1, log_end_s),
                    {"force_N": final, "duration_s": t1 - t0},
                    comp,
                )
                continue
            osc = _oscillation(t[i : j + 1], fc[i : j + 1], MIN_FORCE_AMPLITUDE_N)
            if osc and osc["regular"]:
                add(
                    f"force sine {osc['frequency_Hz']:.3g} Hz (detected)",
                    "sine_force",
                    osc["t0"],
                    osc["t1"],
                    {
                        "amplitude_N": osc["amplitude"],
                        "frequency_Hz": osc["frequency_Hz"],
                        "cycles": osc["cycles"],
                        "taper_cycles": 0.0,
                    },
                    comp,
                )
            elif osc is not None:
                add("force sweep (detected)", "sweep", t0, t1, {}, comp)
    if not spans and s.t_s.size:
        add(
            "whole run (nothing recognised)",
            "unknown",
            float(s.t_s[0]),
            log_end_s,
            {},
            bool(np.mean(s.compensation) > 0.5) if s.compensation.size else False,
        )
    spans.sort(key=lambda sp: sp.t_start_s)
    return [
        Span(i, sp.name, sp.kind, sp.t_start_s, sp.t_end_s, sp.parameters, sp.speed_compensation, None, sp.source)
        for i, sp in enumerate(spans)
    ]
