"""Acceptance limits of a procedure, and their evaluation on recorded force and command.

A criterion names a segment (or all of them) and limits on the force error there: the peak
residual force |F - F_c| (the paper quotes it: 1,700 N, 3,500 N, 2,100 N, 3,400 N for Figures
11-14 with speed compensation) and its RMS. ``settle_s`` leaves out the start of each segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rig.procedure import schema
from rig.procedure.schema import spec


@dataclass(frozen=True, slots=True, kw_only=True)
class Criterion:
    """One ``[[acceptance]]`` entry."""

    segment: str | None = spec("", "Name of the segment it applies to (absent: every segment)", default=None)
    max_residual_force_N: float | None = spec("N", "Largest allowed |force - force command|", 0.0,
                                              lo_open=True, default=None)
    max_rms_force_error_N: float | None = spec("N", "Largest allowed RMS of force - force command", 0.0,
                                               lo_open=True, default=None)
    settle_s: float = spec("s", "Time left out at the start of each segment it applies to", 0.0,
                           default=0.0)

    def __post_init__(self) -> None:
        source, prefix = schema.current_location("acceptance")
        schema.validate_fields(self, source, prefix)
        if self.max_residual_force_N is None and self.max_rms_force_error_N is None:
            raise schema.fail(source, prefix, {"segment": self.segment} if self.segment else {},
                              "needs max_residual_force_N or max_rms_force_error_N")

    def describe(self) -> str:
        limits = []
        if self.max_residual_force_N is not None:
            limits.append(f"|F - Fc| <= {self.max_residual_force_N:g} N")
        if self.max_rms_force_error_N is not None:
            limits.append(f"rms(F - Fc) <= {self.max_rms_force_error_N:g} N")
        where = f"in {self.segment!r}" if self.segment else "in every segment"
        settle = f" after {self.settle_s:g} s" if self.settle_s else ""
        return f"{', '.join(limits)} {where}{settle}"


@dataclass(frozen=True, slots=True)
class Verdict:
    """What one criterion found on one segment."""

    criterion: Criterion
    segment: str
    residual_force_N: float
    rms_force_error_N: float
    passed: bool
    message: str


def evaluate(criteria: tuple[Criterion, ...], segment_names: list[str], segment_index: np.ndarray,
             time_s: np.ndarray, force_command_N: np.ndarray, force_N: np.ndarray) -> list[Verdict]:
    """Judge recorded rows against the criteria.

    ``segment_index[k]`` is the index into ``segment_names`` of the segment row k belongs to
    (-1 outside any segment). A criterion whose segment never ran fails: a limit that could
    not be checked is not a pass.
    """
    idx = np.asarray(segment_index)
    t = np.asarray(time_s, dtype=float)
    err = np.asarray(force_N, dtype=float) - np.asarray(force_command_N, dtype=float)
    verdicts: list[Verdict] = []
    for crit in criteria:
        targets = [i for i, n in enumerate(segment_names) if crit.segment is None or n == crit.segment]
        if not targets:
            verdicts.append(Verdict(crit, crit.segment or "", float("nan"), float("nan"), False,
                                    f"segment {crit.segment!r} did not run"))
            continue
        for i in targets:
            rows = np.flatnonzero(idx == i)
            if rows.size:
                rows = rows[t[rows] >= t[rows[0]] + crit.settle_s]
            if rows.size == 0:
                verdicts.append(Verdict(crit, segment_names[i], float("nan"), float("nan"), False,
                                        f"{segment_names[i]}: no samples to judge"))
                continue
            e = err[rows]
            peak = float(np.max(np.abs(e)))
            rms = float(np.sqrt(np.mean(e**2)))
            problems = []
            if crit.max_residual_force_N is not None and not peak <= crit.max_residual_force_N:
                problems.append(f"|F - Fc| = {peak:.0f} N > {crit.max_residual_force_N:g} N")
            if crit.max_rms_force_error_N is not None and not rms <= crit.max_rms_force_error_N:
                problems.append(f"rms = {rms:.0f} N > {crit.max_rms_force_error_N:g} N")
            msg = "; ".join(problems) if problems else f"|F - Fc| = {peak:.0f} N, rms {rms:.0f} N"
            verdicts.append(Verdict(crit, segment_names[i], peak, rms, not problems,
                                    f"{segment_names[i]}: {msg}"))
    return verdicts
