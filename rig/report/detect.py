"""Segments recognised from the signals, for logs that neither record segment events nor hold a
procedure the report can read (a Python procedure, a foreign recorder).

Best effort on the decimated commands of a :class:`~rig.report.survey.Survey`, split where speed
compensation switches: a regular oscillation of the position command is a sine disturbance
(its steady cycles only), of the force command a sine force; a run of changing force command
without oscillation is a ramp. What is not recognised is reported as one ``unknown`` span.
"""

from __future__ import annotations

import numpy as np

from rig.report.spans import Span
from rig.report.survey import Survey

MIN_POSITION_AMPLITUDE_M = 0.5e-3
MIN_FORCE_AMPLITUDE_N = 200.0
MIN_RAMP_STEP_N = 1000.0
REGULARITY = 0.05           # crossing intervals within 5 % of their mean: one frequency
STEADY_FRACTION = 0.97      # cycles with at least this share of the largest amplitude are steady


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
    amps = np.array([0.5 * (x[a:b + 1].max() - x[a:b + 1].min()) for a, b in zip(up[:-1], up[1:], strict=True)])
    steady = np.flatnonzero(amps >= STEADY_FRACTION * amps.max())
    i0, i1 = int(steady[0]), int(steady[-1]) + 1
    f = (i1 - i0) / (tc[i1] - tc[i0]) if tc[i1] > tc[i0] else 1.0 / intervals.mean()
    return {"regular": True, "t0": float(tc[i0]), "t1": float(tc[i1]), "frequency_Hz": float(f),
            "amplitude": float(np.median(amps[i0:i1])), "cycles": float(i1 - i0)}


def _ramps(t: np.ndarray, fc: np.ndarray) -> list[tuple[float, float, float]]:
    """(start, end, final force) of each stretch where the force command moves."""
    if t.size < 3 or float(fc.max() - fc.min()) < MIN_RAMP_STEP_N:
        return []
    rate = np.diff(fc) / np.diff(t)
    moving = np.abs(rate) > 0.02 * float(np.abs(rate).max())
    edges = np.flatnonzero(np.diff(np.concatenate([[0], moving.astype(np.int8), [0]])))
    out = []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if abs(fc[b] - fc[a]) >= MIN_RAMP_STEP_N:
            out.append((float(t[a]), float(t[b]), float(fc[b])))
    return out


def detect_spans(s: Survey, log_end_s: float) -> list[Span]:
    """Spans recognised in the survey's signals (source ``signals``)."""
    spans: list[Span] = []

    def add(name: str, kind: str, t0: float, t1: float, params: dict, comp: bool) -> None:
        spans.append(Span(len(spans), name, kind, t0, t1, params, comp, None, "signals"))

    for a, b in _regions(s):
        t = s.t_s[a:b]
        comp = bool(np.mean(s.compensation[a:b]) > 0.5)
        found = False
        dist = _oscillation(t, s.position_command_m[a:b], MIN_POSITION_AMPLITUDE_M)
        if dist and dist["regular"]:
            add(f"disturbance {dist['frequency_Hz']:.3g} Hz (detected)", "sine_disturbance", dist["t0"], dist["t1"],
                {"amplitude_m": dist["amplitude"], "frequency_Hz": dist["frequency_Hz"], "cycles": dist["cycles"],
                 "taper_cycles": 0.0}, comp)
            found = True
        force = _oscillation(t, s.force_command_N[a:b], MIN_FORCE_AMPLITUDE_N)
        if not found and force is not None:
            if force["regular"]:
                add(f"force sine {force['frequency_Hz']:.3g} Hz (detected)", "sine_force", force["t0"], force["t1"],
                    {"amplitude_N": force["amplitude"], "frequency_Hz": force["frequency_Hz"],
                     "cycles": force["cycles"], "taper_cycles": 0.0}, comp)
            else:
                add("force sweep (detected)", "sweep", float(t[0]), float(t[-1]), {}, comp)
            found = True
        if not found:
            for t0, t1, final in _ramps(t, s.force_command_N[a:b]):
                add(f"ramp to {final:.0f} N (detected)", "ramp", t0, min(t1, log_end_s),
                    {"force_N": final, "duration_s": t1 - t0}, comp)
    if not spans and s.t_s.size:
        add("whole run (nothing recognised)", "unknown", float(s.t_s[0]), log_end_s, {},
            bool(np.mean(s.compensation) > 0.5) if s.compensation.size else False)
    spans.sort(key=lambda sp: sp.t_start_s)
    return [Span(i, sp.name, sp.kind, sp.t_start_s, sp.t_end_s, sp.parameters, sp.speed_compensation, None,
                 sp.source) for i, sp in enumerate(spans)]
