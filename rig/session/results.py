"""How a test and a campaign ended, and the one line each is reported in.

A :class:`TestResult` is what `rig run` prints, what the terminal UI shows and what the Python API
returns: the status (rig.session.status.RunStatus), the verdict, why it ended, its log, the
acceptance verdicts, and each segment's figures (also as a pandas DataFrame for a notebook).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from rig.procedure.acceptance import Verdict as Criterion
from rig.procedure.protocol import SegmentResult
from rig.session.status import RunStatus, Verdict

if TYPE_CHECKING:
    import pandas as pd


@dataclass(frozen=True)
class TestResult:
    """One test, ended."""

    __test__ = False  # not a pytest test class, whatever its name

    number: int
    name: str
    status: RunStatus
    verdict: Verdict
    reason: str
    duration_s: float
    log: Path | None
    acceptance: tuple[Criterion, ...] = ()
    segments: tuple[SegmentResult, ...] = ()
    backend_failed: bool = False
    earlier: Verdict | None = None  # skipped: its verdict when it completed in an earlier run

    @property
    def ok(self) -> bool:
        """Completed, and passed its criteria if it had any."""
        return self.verdict in (Verdict.PASS, Verdict.NO_CRITERIA)

    def segments_frame(self) -> pd.DataFrame:
        """Per segment: name, completed, cycles, rms and max |F - F_c| (N), the end setpoint."""
        import pandas as pd

        rows = [
            {
                "segment": i,
                "name": s.name,
                "completed": s.completed,
                "cycles": int(s.metrics.get("cycles", 0)),
                "force_error_rms_N": s.metrics.get("force_error_rms_N", math.nan),
                "force_error_max_N": s.metrics.get("force_error_max_N", math.nan),
                "end_force_N": s.end_setpoint.force_N,
                "end_position_m": s.end_setpoint.position_m,
            }
            for i, s in enumerate(self.segments)
        ]
        return pd.DataFrame(rows).set_index("segment") if rows else pd.DataFrame()


@dataclass(frozen=True)
class CampaignResult:
    """Every test of a campaign (or the one test of a procedure), in order, and where they are."""

    name: str
    out_dir: Path
    results: tuple[TestResult, ...] = ()
    total: int = 0
    interrupted: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def not_run(self) -> int:
        return self.total - len(self.results)

    def count(self, *verdicts: Verdict) -> int:
        return sum(1 for r in self.results if r.verdict in verdicts)

    def summary(self) -> str:
        """``campaign c: 2 passed, 1 failed, 3 ran with no criteria, 1 skipped, 1 not run; logs in DIR``."""
        parts = [
            f"{self.count(Verdict.PASS)} passed",
            f"{self.count(Verdict.FAIL)} failed",
        ]
        if self.count(Verdict.NO_CRITERIA):
            parts.append(f"{self.count(Verdict.NO_CRITERIA)} ran with no criteria")
        parts.append(f"{self.count(Verdict.SKIPPED)} skipped")
        for v in (Verdict.STOPPED, Verdict.TRIPPED, Verdict.ABORTED, Verdict.ERROR, Verdict.FAILED):
            n = self.count(v)
            if n:
                parts.append(f"{n} {v.value.lower()}")
        if self.not_run:
            parts.append(f"{self.not_run} not run")
        return f"campaign {self.name}: {', '.join(parts)}; logs and state in {self.out_dir}"


def verdict_text(v: Criterion) -> str:
    if v.passed:
        lim = v.criterion.max_residual_force_N
        limit = f" <= {lim:g} N" if lim is not None else ""
        return f"{v.segment}: |F - Fc| {v.residual_force_N:.0f} N{limit}"
    return v.message


def result_line(result: TestResult, total: int) -> str:
    """``test 2/9 name: PASS in 12.0 s, <verdicts>; log <path>`` (or how and why it ended early)."""
    head = f"test {result.number}/{total} {result.name}: {result.verdict.value}"
    if result.status is RunStatus.COMPLETED:
        head += f" in {result.duration_s:.1f} s"
        if result.acceptance:
            shown = [v for v in result.acceptance if not v.passed] or list(result.acceptance)
            head += ", " + "; ".join(verdict_text(v) for v in shown)
    else:
        head += f" after {result.duration_s:.1f} s: {result.reason}"
    return f"{head}; log {result.log}" if result.log is not None else head
