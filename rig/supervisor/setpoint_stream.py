"""A procedure turned into the setpoint stream the cycle reads: rows written ahead into a ring.

The stream pulls one segment at a time from the procedure (a list, an iterator, or a generator that
takes each segment's :class:`~rig.procedure.protocol.SegmentResult` through ``send``), evaluates its
setpoints in chunks of cycles (vectorised: a 60 s sine costs a few numpy calls) and writes one row
per cycle (rig.supervisor.outputs SP_*): segment index, force command, position setpoint,
compensation, flags. The last row of a segment is flagged, so the cycle reports that segment's
figures as soon as it has applied it; a generator that wants results gets them then, and only then
is its next segment pulled. A procedure that fails (its own code raising, a yield that is no
segment) leaves an error row at the place it failed, so the cycle stops there and not before. The
stream runs in the front end: it never touches the rig, and the cycle never waits for it in a
paced run (it holds the last setpoint if the stream falls behind).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from rig.errors import ProcedureError
from rig.procedure.protocol import (
    Segment,
    SegmentResult,
    Setpoint,
    acquisition_rate_Hz_of,
    max_frequency_Hz_of,
    own_taper_s_of,
    raised_by_procedure,
    setpoint_parts_of,
)
from rig.supervisor.hold_taper import TaperLimits, hold_taper_s
from rig.supervisor.outputs import (
    SP_COMP,
    SP_FC,
    SP_FC_MOVING,
    SP_FLAGS,
    SP_RUN,
    SP_SEG,
    SP_TAPER,
    SP_WIDTH,
    SP_XC,
    SP_XC_MOVING,
    SPF_END,
    SPF_ERROR,
    SPF_LAST,
)

CHUNK_CYCLES = 1000
MAX_EMPTY_SEGMENTS = 10_000  # zero-length segments in a row before a procedure counts as runaway


@dataclass(frozen=True, slots=True)
class SegmentInfo:
    """What the log's segment event says about a segment (the cycle knows it by index only)."""

    index: int
    name: str
    kind: str
    duration_s: float
    speed_compensation: bool | None
    max_frequency_Hz: float
    parameters: dict[str, Any]
    cycles: int
    acquisition_rate_Hz: float | None = None  # the log's sample rate in the segment (None: the control rate)


def _parameters(seg: Segment) -> dict[str, Any]:
    to_table = getattr(seg, "to_table", None)
    if to_table is None:
        return {}
    try:
        table = to_table()
    except BaseException as exc:  # noqa: BLE001 - a custom segment's own method: its parameters are not essential
        if not raised_by_procedure(exc):
            raise
        return {}
    return {str(k): v for k, v in table.items() if isinstance(v, (bool, int, float, str))}


class SetpointRing(Protocol):
    """Where the rows go: the setpoint ring's writing side (rig.supervisor.rings.SetpointWriter)."""

    @property
    def room(self) -> int: ...

    def write(self, rows: np.ndarray) -> int: ...


class SetpointStream:
    """One run's procedure as setpoint rows; ``fill`` writes what fits, ``segment_ended`` takes results."""

    def __init__(
        self,
        procedure: Iterable[Segment],
        rate_Hz: float,
        start: Setpoint,
        run: int,
        wants_results: bool | None = None,
        on_segment: Callable[[SegmentInfo], None] | None = None,
        on_error: Callable[[str], None] | None = None,
        taper_limits: TaperLimits | None = None,
    ) -> None:
        """``on_segment`` is told of each segment before its first row is written, ``on_error`` of a
        procedure's failure before its error row is (the cycle names both from what it was told).
        ``taper_limits``: the driving actuator's velocity and acceleration a hold's taper stays within
        (rig.supervisor.hold_taper; None: only half a cycle and the segment's own taper)."""
        try:
            self._it: Iterator[Segment] = iter(procedure)
        except TypeError as exc:
            raise ProcedureError(f"procedure {procedure!r}: not an iterable of segments") from exc
        self._send = getattr(self._it, "send", None)
        declared = getattr(procedure, "wants_results", None)
        if wants_results is None:
            wants_results = bool(declared) if declared is not None else self._send is not None
        self.wants_results = wants_results and self._send is not None
        self.dt = 1.0 / rate_Hz
        self.run = float(run)
        self._on_segment = on_segment
        self._on_error = on_error
        self.setpoint = start  # the last setpoint written
        self.segments: list[Segment] = []  # by index, as pulled
        self.info: list[SegmentInfo] = []
        self.results: list[SegmentResult] = []
        self.finished = False  # the end row (or an error row) is written
        self.error: ProcedureError | None = None
        self._seg: Segment | None = None
        self._n = 0
        self._k = 0
        self._start = start
        self._taper_limits = taper_limits or TaperLimits(math.inf, math.inf)
        self._chunk_f = np.empty(0)
        self._chunk_fo = np.empty(0)
        self._chunk_x = np.empty(0)
        self._chunk_xo = np.empty(0)
        self._chunk_k0 = 0
        self._taper_s = 0.0  # the running segment's hold taper (the longest any of its chunks needed)
        self._awaiting: int | None = None  # index of the segment whose result must come before the next pull
        self._ended_segment = -1
        self._ends: list[Setpoint] = []  # each segment's last setpoint, by index
        self._result: SegmentResult | None = None  # the awaited result, for the next pull
        self._buf = np.zeros((CHUNK_CYCLES, SP_WIDTH))
        self._one = np.zeros((1, SP_WIDTH))

    # -- results -------------------------------------------------------------------------------
    def segment_ended(
        self, index: int, cycles: int, rms_N: float, max_N: float, completed: bool = True
    ) -> SegmentResult:
        """The cycle applied segment ``index``'s last setpoint (or the run ended in it): its result."""
        seg = self.segments[index]
        end = self._ends[index] if index < len(self._ends) else self.setpoint
        metrics = {"cycles": float(cycles), "force_error_rms_N": rms_N, "force_error_max_N": max_N}
        result = SegmentResult(seg.name, completed, end, metrics)
        if index > self._ended_segment:
            self.results.append(result)
            self._ended_segment = index
        if self._awaiting == index:
            self._awaiting = None
            self._result = result
        return result

    # -- rows ----------------------------------------------------------------------------------
    def fill(self, ring: SetpointRing, max_rows: int | None = None) -> int:
        """Write rows until the ring is full, ``max_rows`` are written, or a result is awaited."""
        written = 0
        limit = ring.room if max_rows is None else min(max_rows, ring.room)
        while written < limit and not self.finished:
            if self._seg is None or self._k >= self._n:
                if self._awaiting is not None:
                    break
                if not self._next_segment(ring):
                    break
                continue
            j = self._k - self._chunk_k0
            if j >= self._chunk_f.shape[0]:
                if not self._evaluate_chunk(ring):
                    break
                j = 0
            m = min(self._chunk_f.shape[0] - j, limit - written)
            buf = self._buf[:m]
            buf[:, SP_SEG] = len(self.segments) - 1
            buf[:, SP_FC] = self._chunk_f[j : j + m]
            buf[:, SP_FC_MOVING] = self._chunk_fo[j : j + m]
            buf[:, SP_XC] = self._chunk_x[j : j + m]
            buf[:, SP_XC_MOVING] = self._chunk_xo[j : j + m]
            buf[:, SP_TAPER] = self._taper_s
            comp = self._seg.speed_compensation if self._seg is not None else None
            buf[:, SP_COMP] = math.nan if comp is None else (1.0 if comp else 0.0)
            buf[:, SP_FLAGS] = 0.0
            buf[:, SP_RUN] = self.run
            last = self._k + m >= self._n
            if last:
                buf[m - 1, SP_FLAGS] = SPF_LAST
            n = ring.write(buf)
            assert n == m
            self._k += m
            written += m
            last_row = buf[m - 1]
            self.setpoint = Setpoint(
                float(last_row[SP_FC] + last_row[SP_FC_MOVING]), float(last_row[SP_XC] + last_row[SP_XC_MOVING])
            )
            if last:
                self._ends.append(self.setpoint)
                if self.wants_results:
                    self._awaiting = len(self.segments) - 1
        return written

    def _marker(self, ring: SetpointRing, flags: int) -> bool:
        row = self._one
        row[0, :] = 0.0
        row[0, SP_SEG] = len(self.segments) - 1
        row[0, SP_FC] = self.setpoint.force_N
        row[0, SP_XC] = self.setpoint.position_m
        row[0, SP_COMP] = math.nan
        row[0, SP_FLAGS] = flags
        row[0, SP_RUN] = self.run
        if ring.write(row) != 1:
            return False
        self.finished = True
        return True

    def _fail(self, ring: SetpointRing, exc: ProcedureError) -> bool:
        self.error = exc
        self._seg = None
        self._close()
        if self._on_error is not None:
            self._on_error(str(exc))
        return self._marker(ring, SPF_ERROR)

    def _next_segment(self, ring: SetpointRing) -> bool:
        if ring.room < 1:
            return False
        empty = 0
        while True:
            try:
                seg = self._pull()
            except ProcedureError as exc:
                return self._fail(ring, exc)
            if seg is None:
                self._seg = None
                return self._marker(ring, SPF_END)
            n = int(round(seg.duration_s / self.dt))
            if n > 0:
                self._start_segment(seg, n)
                return True
            # A zero-length segment: no rows; a generator still gets its result.
            self.segments.append(seg)
            self.info.append(self._info(seg, 0))
            if self._on_segment is not None:
                self._on_segment(self.info[-1])
            self._ends.append(self.setpoint)
            self.segment_ended(len(self.segments) - 1, 0, math.nan, math.nan)
            empty += 1
            if empty > MAX_EMPTY_SEGMENTS:
                runaway = f"procedure yielded more than {MAX_EMPTY_SEGMENTS} zero-length segments in a row"
                return self._fail(ring, ProcedureError(runaway))

    def _pull(self) -> Segment | None:
        result, self._result = self._result, None
        try:
            if self.segments and self._send is not None:
                seg = self._send(result)  # None when the procedure does not wait for results
            else:
                seg = next(self._it)
        except StopIteration:
            return None
        except ProcedureError:
            raise
        except BaseException as exc:  # its own code failed (sys.exit() too): the cycle stops safely there
            if not raised_by_procedure(exc):
                raise
            raise ProcedureError(f"procedure raised {exc!r}") from exc
        if not isinstance(seg, Segment):
            raise ProcedureError(
                f"procedure yielded {seg!r}: not a segment (needs name, kind, duration_s, "
                "speed_compensation and setpoints(t_s, start))"
            )
        d = seg.duration_s
        if not isinstance(d, (int, float)) or not math.isfinite(d) or d < 0:
            raise ProcedureError(f"segment {seg.name!r}: duration_s = {d!r}: expected a finite number >= 0")
        return seg

    def _info(self, seg: Segment, n: int) -> SegmentInfo:
        return SegmentInfo(
            len(self.segments) - 1,
            str(seg.name),
            str(seg.kind),
            float(seg.duration_s),
            seg.speed_compensation,
            float(getattr(seg, "max_frequency_Hz", 0.0) or 0.0),
            _parameters(seg),
            n,
            acquisition_rate_Hz_of(seg),
        )

    def _start_segment(self, seg: Segment, n: int) -> None:
        self.segments.append(seg)
        self.info.append(self._info(seg, n))
        if self._on_segment is not None:
            self._on_segment(self.info[-1])
        self._seg = seg
        self._n = n
        self._k = 0
        self._chunk_k0 = 0
        self._chunk_f = np.empty(0)
        self._chunk_fo = np.empty(0)
        self._chunk_x = np.empty(0)
        self._chunk_xo = np.empty(0)
        self._taper_s = 0.0
        self._start = self.setpoint

    def _evaluate_chunk(self, ring: SetpointRing) -> bool:
        seg = self._seg
        assert seg is not None
        k0 = self._k
        m = min(CHUNK_CYCLES, self._n - k0)
        t = np.minimum(np.arange(k0 + 1, k0 + m + 1) * self.dt, seg.duration_s)
        try:
            parts = setpoint_parts_of(seg, t, self._start)
            f, fo, x, xo = (np.broadcast_to(np.asarray(p, dtype=float), t.shape) for p in parts)
            least = own_taper_s_of(seg)
            freq = max_frequency_Hz_of(seg)
        except ProcedureError as exc:
            return self._fail(ring, exc) and False
        except BaseException as exc:  # a procedure's bug (sys.exit() too) must not escape as a crash of the loop
            if not raised_by_procedure(exc):
                raise
            return self._fail(ring, ProcedureError(f"segment {seg.name!r}: setpoints() failed: {exc!r}")) and False
        finite = np.isfinite(f) & np.isfinite(fo) & np.isfinite(x) & np.isfinite(xo)
        if not np.all(finite):
            bad = float(t[int(np.argmax(~finite))])
            err = ProcedureError(f"segment {seg.name!r}: setpoints() returned a non-finite value at t = {bad:.4f} s")
            return self._fail(ring, err) and False
        if freq > 0.0:
            least = max(least, 0.5 / freq)  # at least half a cycle
        self._taper_s = max(self._taper_s, hold_taper_s(x, xo, self.dt, least, self._taper_limits))
        self._chunk_k0 = k0
        self._chunk_f = f
        self._chunk_fo = fo
        self._chunk_x = x
        self._chunk_xo = xo
        return True

    # -- the end ---------------------------------------------------------------------------------
    def _close(self) -> None:
        close = getattr(self._it, "close", None)
        if close is not None:
            try:
                close()
            except BaseException as exc:  # noqa: BLE001 - a procedure failing to close must not stop the safe stop
                if not raised_by_procedure(exc):
                    raise

    def as_dict(self, info: SegmentInfo) -> dict[str, Any]:
        """A segment's info as the loop is told it."""
        return {
            "index": info.index,
            "name": info.name,
            "kind": info.kind,
            "duration_s": info.duration_s,
            "speed_compensation": info.speed_compensation,
            "max_frequency_Hz": info.max_frequency_Hz,
            "parameters": info.parameters,
            "cycles": info.cycles,
            "acquisition_rate_Hz": info.acquisition_rate_Hz,
        }

    def abort(self) -> None:
        """The run ended early: no more rows; a generator is closed."""
        self.finished = True
        self._seg = None
        self._close()
