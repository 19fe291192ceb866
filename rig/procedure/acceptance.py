"""Acceptance limits of a procedure, and their evaluation on recorded force and command.

A criterion names a segment (or all of them) and limits on the force error there: the peak
residual force |F - F_c| (the paper quotes it: 1,700 N, 3,500 N, 2,100 N, 3,400 N for Figures
11-14 with speed compensation) and its RMS. ``settle_s`` leaves out the start of each segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.procedure import schema
from rig.procedure.schema import spec


@dataclass(frozen=True, slots=True, kw_only=True)
class Criterion:
    """One ``[[acceptance]]`` entry."""

    segment: str | None = spec("", "Name of the segment it applies to (absent: every segment)", default=None)
    max_residual_force_N: float | None = spec(
        "N", "Largest allowed |force - force command|", 0.0, lo_open=True, default=None
    )
    max_rms_force_error_N: float | None = spec(
        "N", "Largest allowed RMS of force - force command", 0.0, lo_open=True, default=None
    )
    settle_s: float = spec("s", "Time left out at the start of each segment it applies to", 0.0, default=0.0)

    def __post_init__(self) -> None:
        source, prefix = schema.current_location("acceptance")
        schema.validate_fields(self, source, prefix)
        if self.max_residual_force_N is None and self.max_rms_force_error_N is None:
            raise schema.fail(
                source,
                prefix,
                {"segment": self.segment} if self.segment else {},
                "needs max_residual_force_N or max_rms_force_error_N",
            )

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


class AcceptanceTracker:
    """Judges the criteria incrementally, block by block, as rows arrive from the stream.

    Memory does not grow with the length of the test: per (criterion, segment) it keeps the
    largest error, the sum of squares and the count.
    """

    def __init__(self, criteria: tuple[Criterion, ...]) -> None:
        self.criteria = criteria
        self.segment_names: list[str] = []
        self._starts: list[float] = []
        self._acc: dict[tuple[int, int], list[float]] = {}  # (criterion, segment) -> [max, sumsq, n]

    def start_segment(self, name: str, time_s: float) -> int:
        """A segment began at ``time_s``; returns its index."""
        self.segment_names.append(name)
        self._starts.append(time_s)
        return len(self.segment_names) - 1

    def add(self, segment: int, time_s: np.ndarray, force_command_N: np.ndarray, force_N: np.ndarray) -> None:
        """Rows of one segment (index from :meth:`start_segment`)."""
        if segment < 0 or not self.criteria:
            return
        name = self.segment_names[segment]
        t = np.asarray(time_s, dtype=float)
        e = np.asarray(force_N, dtype=float) - np.asarray(force_command_N, dtype=float)
        for ci, crit in enumerate(self.criteria):
            if crit.segment is not None and crit.segment != name:
                continue
            keep = (t >= self._starts[segment] + crit.settle_s - 1e-9) & np.isfinite(e)
            if not keep.any():
                continue
            ek = e[keep]
            acc = self._acc.setdefault((ci, segment), [0.0, 0.0, 0.0])
            acc[0] = max(acc[0], float(np.max(np.abs(ek))))
            acc[1] += float(np.sum(ek**2))
            acc[2] += float(ek.size)

    def verdicts(self) -> list[Verdict]:
        """One verdict per criterion and segment it applies to; a segment that never ran fails."""
        out: list[Verdict] = []
        for ci, crit in enumerate(self.criteria):
            targets = [i for i, n in enumerate(self.segment_names) if crit.segment is None or n == crit.segment]
            if not targets:
                out.append(
                    Verdict(
                        crit,
                        crit.segment or "",
                        math.nan,
                        math.nan,
                        False,
                        f"segment {crit.segment!r} did not run" if crit.segment else "no segment ran",
                    )
                )
                continue
            for i in targets:
                name = self.segment_names[i]
                acc = self._acc.get((ci, i))
                if acc is None or acc[2] == 0:
                    out.append(Verdict(crit, name, math.nan, math.nan, False, f"{name}: no samples to judge"))
                    continue
                peak, rms = acc[0], math.sqrt(acc[1] / acc[2])
                problems = []
                if crit.max_residual_force_N is not None and not peak <= crit.max_residual_force_N:
                    problems.append(f"|F - Fc| = {peak:.0f} N > {crit.max_residual_force_N:g} N")
                if crit.max_rms_force_error_N is not None and not rms <= crit.max_rms_force_error_N:
                    problems.append(f"rms = {rms:.0f} N > {crit.max_rms_force_error_N:g} N")
                msg = "; ".join(problems) if problems else f"|F - Fc| = {peak:.0f} N, rms {rms:.0f} N"
                out.append(Verdict(crit, name, peak, rms, not problems, f"{name}: {msg}"))
        return out


def evaluate(
    criteria: tuple[Criterion, ...],
    segment_names: list[str],
    segment_index: np.ndarray,
    time_s: np.ndarray,
    force_command_N: np.ndarray,
    force_N: np.ndarray,
) -> list[Verdict]:
    """Judge recorded rows against the criteria (all rows at once, e.g. from a log).

    ``segment_index[k]`` is the index into ``segment_names`` of the segment row k belongs to
    (-1 outside any segment). A criterion whose segment never ran fails: a limit that could
    not be checked is not a pass.
    """
    idx = np.asarray(segment_index)
    t = np.asarray(time_s, dtype=float)
    tracker = AcceptanceTracker(criteria)
    for i, name in enumerate(segment_names):
        rows = np.flatnonzero(idx == i)
        tracker.start_segment(name, float(t[rows[0]]) if rows.size else math.inf)
        if rows.size:
            tracker.add(i, t[rows], np.asarray(force_command_N)[rows], np.asarray(force_N)[rows])
    return tracker.verdicts()
