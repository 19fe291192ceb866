"""Acceptance limits of a procedure, and their evaluation on recorded force and command.

A criterion names a segment (or all of them) and limits on the force error e = F - F_c there:
the peak residual force |e| (the paper quotes it: 1,700 N, 3,500 N, 2,100 N, 3,400 N for Figures
11-14 with speed compensation) and its RMS; and what a scope shows and a cycle average hides
(rig.analysis.oscillation): the raw half peak-to-peak of e, the rms of e above the band floor
max(30 Hz, 5 x the segment's highest commanded frequency), and whether that rms passes the
oscillation threshold. ``settle_s`` leaves out the start of each segment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.analysis.oscillation import OSCILLATION_THRESHOLD_N, Oscillation, band_floor_Hz
from rig.analysis.oscillation_stream import OscillationStream
from rig.analysis.window import AnalysisError
from rig.procedure import schema
from rig.procedure.schema import spec

LIMIT_KEYS = (
    "max_residual_force_N",
    "max_rms_force_error_N",
    "max_raw_half_peak_to_peak_N",
    "max_hf_rms_N",
    "no_oscillation",
)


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
    max_raw_half_peak_to_peak_N: float | None = spec(
        "N",
        "Largest allowed half peak-to-peak of force - force command, noise and all (a scope's reading)",
        0.0,
        lo_open=True,
        default=None,
    )
    max_hf_rms_N: float | None = spec(
        "N",
        "Largest allowed RMS of force - force command above max(30 Hz, 5 x the segment's highest frequency)",
        0.0,
        lo_open=True,
        default=None,
    )
    no_oscillation: bool = spec(
        "", "Fail when that high-frequency RMS passes oscillation_threshold_N (the loop oscillates)", default=False
    )
    oscillation_threshold_N: float = spec(
        "N",
        "High-frequency RMS above which no_oscillation fails",
        0.0,
        lo_open=True,
        default=OSCILLATION_THRESHOLD_N,
    )
    settle_s: float = spec("s", "Time left out at the start of each segment it applies to", 0.0, default=0.0)

    def __post_init__(self) -> None:
        source, prefix = schema.current_location("acceptance")
        schema.validate_fields(self, source, prefix)
        if not any(getattr(self, k) not in (None, False) for k in LIMIT_KEYS):
            raise schema.fail(
                source,
                prefix,
                {"segment": self.segment} if self.segment else {},
                "needs a limit: max_residual_force_N, max_rms_force_error_N, max_raw_half_peak_to_peak_N, "
                "max_hf_rms_N or no_oscillation = true",
            )

    @property
    def needs_high_frequency(self) -> bool:
        """Whether judging it takes the high-frequency rms (a filter over the segment's rows)."""
        return self.max_hf_rms_N is not None or self.no_oscillation

    def describe(self) -> str:
        limits = []
        if self.max_residual_force_N is not None:
            limits.append(f"|F - Fc| <= {self.max_residual_force_N:g} N")
        if self.max_rms_force_error_N is not None:
            limits.append(f"rms(F - Fc) <= {self.max_rms_force_error_N:g} N")
        if self.max_raw_half_peak_to_peak_N is not None:
            limits.append(f"raw half peak-to-peak <= {self.max_raw_half_peak_to_peak_N:g} N")
        if self.max_hf_rms_N is not None:
            limits.append(f"high-frequency rms <= {self.max_hf_rms_N:g} N")
        if self.no_oscillation:
            limits.append(f"no oscillation (high-frequency rms <= {self.oscillation_threshold_N:g} N)")
        where = f"in {self.segment!r}" if self.segment else "in every segment"
        settle = f" after {self.settle_s:g} s" if self.settle_s else ""
        return f"{', '.join(limits)} {where}{settle}"


@dataclass(frozen=True, slots=True)
class Verdict:
    """What one criterion found on one segment (NaN or None: not measured)."""

    criterion: Criterion
    segment: str
    residual_force_N: float
    rms_force_error_N: float
    passed: bool
    message: str
    raw_half_peak_to_peak_N: float = math.nan
    hf_rms_N: float = math.nan
    band_low_Hz: float = math.nan
    oscillating: bool | None = None  # None: the high-frequency rms was not measured
    oscillation_Hz: float | None = None  # the strongest frequency in the band, when oscillating


class SegmentErrors:
    """The force error of one segment, after a criterion's settling time, block by block: peak |e|,
    sum of squares and count, min and max; and, when the criterion needs it, the high-frequency rms
    (rig.analysis.oscillation_stream, memory bounded whatever the segment's length). Non-finite
    samples are left out of the peak and rms, and make the high-frequency rms unmeasurable."""

    def __init__(self, criterion: Criterion, max_frequency_Hz: float | None = None) -> None:
        self.criterion = criterion
        f = max_frequency_Hz if max_frequency_Hz is not None and max_frequency_Hz > 0.0 else None
        self.band_low_Hz = band_floor_Hz(f)
        self.peak = 0.0
        self.sumsq = 0.0
        self.n = 0
        self.lo = math.inf
        self.hi = -math.inf
        self._hf: OscillationStream | None = None
        self._hf_result: Oscillation | None = None
        self.hf_problem = ""
        if criterion.needs_high_frequency:
            self._hf = OscillationStream(None, criterion.oscillation_threshold_N, self.band_low_Hz)

    def add(self, time_s: np.ndarray, error_N: np.ndarray) -> None:
        """Rows already past the settling time, in time order."""
        ok = np.isfinite(error_N)
        e = error_N[ok] if not ok.all() else error_N
        if e.size:
            self.peak = max(self.peak, float(np.max(np.abs(e))))
            self.sumsq += float(e @ e)
            self.n += int(e.size)
            self.lo = min(self.lo, float(e.min()))
            self.hi = max(self.hi, float(e.max()))
        if self._hf is None or self.hf_problem:
            return
        if e.size != error_N.size:
            self.hf_problem = f"{error_N.size - e.size} non-finite samples: no high-frequency rms"
            self._hf = None
            return
        try:
            self._hf.push(time_s, error_N)
        except AnalysisError as exc:
            self.hf_problem = f"high-frequency rms: {exc}"
            self._hf = None

    def finish(self) -> None:
        """Take the high-frequency figures now and free the filter's buffers."""
        if self._hf is None:
            return
        try:
            self._hf_result = self._hf.result()
            if not math.isfinite(self._hf_result.hf_rms):
                self.hf_problem = (
                    f"no band left to measure: {self.band_low_Hz:g} Hz is above 0.9 x the Nyquist frequency"
                )
        except AnalysisError as exc:
            self.hf_problem = f"high-frequency rms: {exc}"
        self._hf = None

    def verdict(self, segment: str) -> Verdict:
        """Judge the criterion on what was added (a criterion that could not be checked fails)."""
        self.finish()
        crit = self.criterion
        if self.n == 0:
            return Verdict(crit, segment, math.nan, math.nan, False, f"{segment}: no samples to judge")
        peak, rms, half = self.peak, math.sqrt(self.sumsq / self.n), 0.5 * (self.hi - self.lo)
        hf = self._hf_result
        hf_rms = hf.hf_rms if hf is not None and not self.hf_problem else math.nan
        oscillating = hf.flagged if hf is not None and not self.hf_problem else None
        freq = hf.frequency_Hz if oscillating and hf is not None else None
        problems = []
        if crit.max_residual_force_N is not None and not peak <= crit.max_residual_force_N:
            problems.append(f"|F - Fc| = {peak:.0f} N > {crit.max_residual_force_N:g} N")
        if crit.max_rms_force_error_N is not None and not rms <= crit.max_rms_force_error_N:
            problems.append(f"rms = {rms:.0f} N > {crit.max_rms_force_error_N:g} N")
        if crit.max_raw_half_peak_to_peak_N is not None and not half <= crit.max_raw_half_peak_to_peak_N:
            problems.append(f"raw half peak-to-peak = {half:.0f} N > {crit.max_raw_half_peak_to_peak_N:g} N")
        if crit.needs_high_frequency and self.hf_problem:
            problems.append(self.hf_problem)
        elif crit.max_hf_rms_N is not None and not hf_rms <= crit.max_hf_rms_N:
            problems.append(f"rms above {self.band_low_Hz:g} Hz = {hf_rms:.0f} N > {crit.max_hf_rms_N:g} N")
        if crit.no_oscillation and oscillating:
            at = f" at {freq:.1f} Hz" if freq is not None else ""
            thr = crit.oscillation_threshold_N
            problems.append(f"oscillates{at}: rms above {self.band_low_Hz:g} Hz = {hf_rms:.0f} N > {thr:g} N")
        if problems:
            msg = "; ".join(problems)
        else:
            msg = f"|F - Fc| = {peak:.0f} N, rms {rms:.0f} N, raw half peak-to-peak {half:.0f} N"
            if math.isfinite(hf_rms):
                msg += f", rms above {self.band_low_Hz:g} Hz {hf_rms:.0f} N"
        return Verdict(
            crit,
            segment,
            peak,
            rms,
            not problems,
            f"{segment}: {msg}",
            raw_half_peak_to_peak_N=half,
            hf_rms_N=hf_rms,
            band_low_Hz=self.band_low_Hz,
            oscillating=oscillating,
            oscillation_Hz=freq,
        )


class AcceptanceTracker:
    """Judges the criteria incrementally, block by block, as rows arrive from the stream.

    Memory does not grow with the length of the test: per (criterion, segment) it keeps the
    largest error, the sum of squares, the count, min and max, and while the segment runs the
    high-frequency filter's bounded buffers (freed when the next segment starts).
    """

    def __init__(self, criteria: tuple[Criterion, ...]) -> None:
        self.criteria = criteria
        self.segment_names: list[str] = []
        self._starts: list[float] = []
        self._frequencies: list[float | None] = []
        self._acc: dict[tuple[int, int], SegmentErrors] = {}  # (criterion, segment)

    def start_segment(self, name: str, time_s: float, max_frequency_Hz: float | None = None) -> int:
        """A segment began at ``time_s`` (its highest commanded frequency sets the high-frequency
        band, as the segment event gives it); returns its index."""
        for acc in self._acc.values():
            acc.finish()  # the segment before is over: its filters are not needed any more
        self.segment_names.append(name)
        self._starts.append(time_s)
        self._frequencies.append(max_frequency_Hz)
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
            keep = t >= self._starts[segment] + crit.settle_s - 1e-9
            if not keep.any():
                continue
            acc = self._acc.get((ci, segment))
            if acc is None:
                acc = self._acc[(ci, segment)] = SegmentErrors(crit, self._frequencies[segment])
            acc.add(t[keep], e[keep])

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
                if acc is None:
                    out.append(Verdict(crit, name, math.nan, math.nan, False, f"{name}: no samples to judge"))
                    continue
                out.append(acc.verdict(name))
        return out


def evaluate(
    criteria: tuple[Criterion, ...],
    segment_names: list[str],
    segment_index: np.ndarray,
    time_s: np.ndarray,
    force_command_N: np.ndarray,
    force_N: np.ndarray,
    segment_frequencies_Hz: list[float | None] | None = None,
) -> list[Verdict]:
    """Judge recorded rows against the criteria (all rows at once, e.g. from a log).

    ``segment_index[k]`` is the index into ``segment_names`` of the segment row k belongs to
    (-1 outside any segment); ``segment_frequencies_Hz[i]`` the highest commanded frequency of
    segment i (None or absent: no test frequency, the band starts at 30 Hz). A criterion whose
    segment never ran fails: a limit that could not be checked is not a pass.
    """
    idx = np.asarray(segment_index)
    t = np.asarray(time_s, dtype=float)
    tracker = AcceptanceTracker(criteria)
    for i, name in enumerate(segment_names):
        rows = np.flatnonzero(idx == i)
        f = segment_frequencies_Hz[i] if segment_frequencies_Hz is not None else None
        tracker.start_segment(name, float(t[rows[0]]) if rows.size else math.inf, f)
        if rows.size:
            tracker.add(i, t[rows], np.asarray(force_command_N)[rows], np.asarray(force_N)[rows])
    return tracker.verdicts()
