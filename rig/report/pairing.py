"""Sine disturbances run with and without speed compensation, paired (paper section 6).

Two segments pair when they drive the same disturbance (amplitude, frequency) at the same force
level, one with speed compensation off and one on, whether in one log (the figure procedures run
both halves) or in two (a campaign grid). From each pair: the reduction factor of the pressure
differential oscillation (off / on), the residual force with and without compensation, and the
artificial stiffness, residual force amplitude / displacement amplitude, against the passive
lateral stiffness k of the configuration's [vehicle] table (232,000 N/m for the demonstrator).
Amplitudes are the cycle-averaged half peak-to-peak readings.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from rig.report.metrics import SpanResult, TestResult


@dataclass(frozen=True)
class DisturbanceCase:
    """What makes two disturbance segments comparable."""

    force_N: float  # mean force command, rounded to 100 N
    amplitude_m: float  # disturbance amplitude, rounded to 0.1 mm
    frequency_Hz: float  # rounded to 4 significant digits

    @property
    def label(self) -> str:
        return f"{self.force_N:g} N, ±{self.amplitude_m * 1e3:g} mm, {self.frequency_Hz:g} Hz"


def _round_sig(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}")


def compensation_on(sr: SpanResult) -> bool | None:
    """Speed compensation during the segment: the recorded channel if any, else as declared."""
    frac = sr.figures.get("compensation_fraction")
    if frac is not None:
        return frac > 0.5
    return sr.span.speed_compensation


def disturbance_case(sr: SpanResult) -> DisturbanceCase | None:
    fig = sr.figures
    if sr.span.kind != "sine_disturbance" or fig.get("dp_amplitude_Pa") is None:
        return None
    amp = sr.span.parameters.get("amplitude_m")
    if not isinstance(amp, (int, float)):
        amp = fig.get("displacement_amplitude_m")
    f, force = fig.get("frequency_Hz"), fig.get("mean_force_command_N")
    if amp is None or f is None or force is None:
        return None
    return DisturbanceCase(round(force / 100.0) * 100.0 + 0.0, round(float(amp) * 1e4) / 1e4, _round_sig(float(f)))


def _ratio(a: float | None, b: float | None) -> float | None:
    if a is None or b is None or b == 0:
        return None
    r = a / b
    return r if math.isfinite(r) else None


def pair_figures(off: SpanResult, on: SpanResult) -> dict[str, float | None]:
    fo, fn = off.figures, on.figures
    return {
        "reduction_factor": _ratio(fo.get("dp_amplitude_Pa"), fn.get("dp_amplitude_Pa")),
        "dp_amplitude_off_Pa": fo.get("dp_amplitude_Pa"),
        "dp_amplitude_on_Pa": fn.get("dp_amplitude_Pa"),
        "residual_force_off_N": fo.get("residual_force_N"),
        "residual_force_on_N": fn.get("residual_force_N"),
        "residual_reduction_factor": _ratio(fo.get("residual_force_N"), fn.get("residual_force_N")),
        "displacement_amplitude_off_m": fo.get("displacement_amplitude_m"),
        "displacement_amplitude_on_m": fn.get("displacement_amplitude_m"),
        "artificial_stiffness_off_N_m": fo.get("artificial_stiffness_N_m"),
        "artificial_stiffness_on_N_m": fn.get("artificial_stiffness_N_m"),
        "passive_stiffness_N_m": fn.get("passive_stiffness_N_m"),
        "stiffness_ratio_off": fo.get("stiffness_ratio"),
        "stiffness_ratio_on": fn.get("stiffness_ratio"),
    }


@dataclass
class Pair:
    case: DisturbanceCase
    off: tuple[TestResult, SpanResult]
    on: tuple[TestResult, SpanResult]
    figures: dict[str, float | None]

    def as_dict(self) -> dict[str, Any]:
        (to, so), (tn, sn) = self.off, self.on
        return {
            "case": self.case.label,
            "force_N": self.case.force_N,
            "amplitude_m": self.case.amplitude_m,
            "frequency_Hz": self.case.frequency_Hz,
            "off": {"test": to.slug, "segment": so.span.name, "segment_index": so.span.index},
            "on": {"test": tn.slug, "segment": sn.span.name, "segment_index": sn.span.index},
            "figures": dict(self.figures),
        }


def find_pairs(tests: Sequence[TestResult]) -> tuple[list[Pair], list[tuple[TestResult, SpanResult]]]:
    """Pairs (same log first, then across logs in report order) and the disturbances left unpaired."""
    groups: dict[DisturbanceCase, dict[bool, list[tuple[int, TestResult, SpanResult]]]] = {}
    for ti, t in enumerate(tests):
        for sr in t.spans:
            case = disturbance_case(sr)
            comp = compensation_on(sr)
            if case is None or comp is None:
                continue
            groups.setdefault(case, {False: [], True: []})[comp].append((ti, t, sr))
    pairs: list[Pair] = []
    unpaired: list[tuple[TestResult, SpanResult]] = []
    for case in sorted(groups, key=lambda c: (c.force_N, c.amplitude_m, c.frequency_Hz)):
        offs, ons = list(groups[case][False]), list(groups[case][True])
        matched: list[tuple[tuple, tuple]] = []
        for same_log in (True, False):
            for o in list(offs):
                cand = [n for n in ons if (n[0] == o[0]) == same_log]
                if cand:
                    n = cand[0]
                    offs.remove(o)
                    ons.remove(n)
                    matched.append((o, n))
        matched.sort(key=lambda p: (p[0][0], p[0][2].span.index))
        for o, n in matched:
            pairs.append(Pair(case, (o[1], o[2]), (n[1], n[2]), pair_figures(o[2], n[2])))
        unpaired.extend((x[1], x[2]) for x in sorted(offs + ons, key=lambda x: (x[0], x[2].span.index)))
    return pairs, unpaired
