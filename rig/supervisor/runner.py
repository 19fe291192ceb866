"""Turns a procedure (an iterable or generator of segments) into one setpoint pair per cycle.

The runner pulls one segment at a time, evaluates its setpoints in chunks of cycles (vectorised,
so a 60 s sine costs a few numpy calls), and when a segment ends hands its
:class:`~rig.procedure.protocol.SegmentResult` back to a generator procedure through ``send``. It never
touches the rig: the supervisor decides whether a setpoint is applied, frozen or ramped away.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from rig.errors import ProcedureError
from rig.procedure.protocol import Segment, SegmentResult, Setpoint

CHUNK_CYCLES = 1000
MAX_EMPTY_SEGMENTS = 10_000  # zero-length segments in a row before a procedure counts as runaway


class ProcedureRunner:
    """One procedure's progress: the current segment, its cycle count and its measured errors."""

    def __init__(self, procedure: Iterable[Segment], rate_Hz: float, start: Setpoint) -> None:
        try:
            self._it: Iterator[Segment] = iter(procedure)
        except TypeError as exc:
            raise ProcedureError(f"procedure {procedure!r}: not an iterable of segments") from exc
        self._send = getattr(self._it, "send", None)
        self.dt = 1.0 / rate_Hz
        self.setpoint = start
        self.segment: Segment | None = None
        self.index = -1
        self.results: list[SegmentResult] = []
        self.finished = False
        self.started_segment: Segment | None = None  # set on the step a new segment began
        self._n = 0
        self._k = 0
        self._chunk_k0 = 0
        self._chunk_f = np.empty(0)
        self._chunk_x = np.empty(0)
        self._seg_start = start
        self._err_sq = 0.0
        self._err_max = 0.0
        self._err_n = 0

    # -- per cycle ---------------------------------------------------------------------------------
    def step(self) -> tuple[float, float] | None:
        """The (force N, position m) setpoint for this cycle, or None when the procedure has ended."""
        self.started_segment = None
        if self.finished:
            return None
        if self.segment is None or self._k >= self._n:
            if not self._next_segment():
                return None
        j = self._k - self._chunk_k0
        if j >= self._chunk_f.shape[0]:
            self._evaluate_chunk()
            j = 0
        self._k += 1
        f, x = float(self._chunk_f[j]), float(self._chunk_x[j])
        self.setpoint = Setpoint(f, x)
        return f, x

    def record(self, force_command_N: float, force_N: float) -> None:
        """Accumulate the cycle's force error for the segment's result metrics."""
        e = force_N - force_command_N
        if math.isfinite(e):
            self._err_sq += e * e
            self._err_n += 1
            ae = abs(e)
            if ae > self._err_max:
                self._err_max = ae

    @property
    def segment_time_s(self) -> float:
        return self._k * self.dt

    # -- segments ----------------------------------------------------------------------------------
    def _next_segment(self) -> bool:
        empty = 0
        while True:
            if self.segment is not None:
                result = self._finish_segment(completed=True)
                nxt = self._pull(result)
            else:
                nxt = self._pull(None)
            if nxt is None:
                self.finished = True
                self.segment = None
                return False
            self._start_segment(nxt)
            if self._n > 0:
                self.started_segment = nxt
                return True
            empty += 1
            if empty > MAX_EMPTY_SEGMENTS:
                raise ProcedureError(f"procedure yielded more than {MAX_EMPTY_SEGMENTS} zero-length segments in a row")

    def _pull(self, result: SegmentResult | None) -> Segment | None:
        try:
            if result is not None and self._send is not None:
                seg = self._send(result)
            else:
                seg = next(self._it)
        except StopIteration:
            return None
        except ProcedureError:
            raise
        except Exception as exc:  # the procedure's own code failed: the supervisor stops safely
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

    def _start_segment(self, seg: Segment) -> None:
        self.segment = seg
        self.index += 1
        self._n = int(round(seg.duration_s / self.dt))
        self._k = 0
        self._chunk_k0 = 0
        self._chunk_f = np.empty(0)
        self._chunk_x = np.empty(0)
        self._seg_start = self.setpoint
        self._err_sq = 0.0
        self._err_max = 0.0
        self._err_n = 0

    def _evaluate_chunk(self) -> None:
        seg = self.segment
        assert seg is not None
        k0 = self._k
        m = min(CHUNK_CYCLES, self._n - k0)
        t = np.minimum(np.arange(k0 + 1, k0 + m + 1) * self.dt, seg.duration_s)
        try:
            f, x = seg.setpoints(t, self._seg_start)
            f = np.broadcast_to(np.asarray(f, dtype=float), t.shape)
            x = np.broadcast_to(np.asarray(x, dtype=float), t.shape)
        except ProcedureError:
            raise
        except Exception as exc:  # a procedure's bug must not escape as a crash of the loop
            raise ProcedureError(f"segment {seg.name!r}: setpoints() failed: {exc!r}") from exc
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(x))):
            bad = float(t[int(np.argmax(~(np.isfinite(f) & np.isfinite(x))))])
            raise ProcedureError(f"segment {seg.name!r}: setpoints() returned a non-finite value at t = {bad:.4f} s")
        self._chunk_k0 = k0
        self._chunk_f = f
        self._chunk_x = x

    def _finish_segment(self, completed: bool) -> SegmentResult:
        seg = self.segment
        assert seg is not None
        n = self._err_n
        metrics: dict[str, Any] = {
            "cycles": float(self._k),
            "force_error_rms_N": math.sqrt(self._err_sq / n) if n else math.nan,
            "force_error_max_N": self._err_max if n else math.nan,
        }
        result = SegmentResult(seg.name, completed, self.setpoint, metrics)
        self.results.append(result)
        return result

    def abort(self) -> None:
        """End the procedure early: the current segment counts as not completed; a generator is closed."""
        if self.segment is not None and not self.finished:
            self._finish_segment(completed=self._k >= self._n)
        self.segment = None
        self.finished = True
        close = getattr(self._it, "close", None)
        if close is not None:
            try:
                close()
            except Exception:  # noqa: BLE001 - a procedure failing to close must not stop the safe stop
                pass
