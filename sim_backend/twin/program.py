"""A procedure as the batched twin's program: per-cycle setpoints, and where each segment sits.

The segments are the procedure's own (rig.procedure), evaluated as the supervisor's setpoint stream
evaluates them (rig.supervisor.setpoint_stream): a segment of duration d runs round(d / dt) cycles,
its k-th row is ``setpoints(min((k + 1) dt, d), start)``, ``start`` the last setpoint of the segment
before (force 0 and the centred driving actuator at the start), its speed compensation on every
row (NaN where the segment leaves it as it is). A procedure that waits for segment results (a
Python generator using ``send``) gets None for each: the batch runs fixed programs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.config import RigConfig
from rig.errors import ProcedureError
from rig.procedure import Procedure, check, load_procedure
from rig.procedure.protocol import Segment, Setpoint

MAX_CYCLES = 50_000_000  # a program longer than this (about 14 h at 1 kHz) is a mistake for a batch


@dataclass(frozen=True)
class SegmentSpan:
    """One segment of a program: its rows are start .. start + cycles - 1."""

    index: int
    name: str
    kind: str
    start: int
    cycles: int
    duration_s: float
    speed_compensation: bool | None
    segment: Segment


@dataclass(frozen=True)
class Program:
    """A procedure turned into rows: force command target (N), position setpoint (m), compensation."""

    name: str
    source: str
    text: str
    force_N: np.ndarray
    position_m: np.ndarray
    compensation: np.ndarray
    segments: tuple[SegmentSpan, ...]
    rate_Hz: float

    @property
    def cycles(self) -> int:
        return int(self.force_N.shape[0])

    @property
    def duration_s(self) -> float:
        return self.cycles / self.rate_Hz

    @property
    def max_frequency_Hz(self) -> float:
        return max((float(getattr(s.segment, "max_frequency_Hz", 0.0) or 0.0) for s in self.segments), default=0.0)


def _segments(proc: Procedure, cfg: RigConfig) -> list[Segment]:
    out: list[Segment] = []
    gen = proc.open(cfg)
    try:
        seg = next(gen)
        while True:
            if not isinstance(seg, Segment):
                raise ProcedureError(f"{proc.source}: procedure yielded {seg!r}: not a segment")
            out.append(seg)
            seg = gen.send(None)
    except StopIteration:
        pass
    except ProcedureError:
        raise
    except Exception as exc:  # a Python procedure's own code, given None for a segment result
        raise ProcedureError(
            f"{proc.source}: procedure raised {exc!r} (the batched twin runs fixed programs: "
            "a procedure that needs segment results cannot be batched)"
        ) from exc
    return out


def program(proc: Procedure, cfg: RigConfig) -> Program:
    """The rows of ``proc`` at ``cfg``'s control rate."""
    dt = 1.0 / cfg.control.rate_Hz
    fs: list[np.ndarray] = []
    xs: list[np.ndarray] = []
    cs: list[np.ndarray] = []
    spans: list[SegmentSpan] = []
    start = Setpoint(0.0, 0.0)
    k0 = 0
    for i, seg in enumerate(_segments(proc, cfg)):
        d = float(seg.duration_s)
        if not math.isfinite(d) or d < 0:
            raise ProcedureError(f"{proc.source}: segment {seg.name!r}: duration_s = {d!r}: expected >= 0")
        n = int(round(d / dt))
        if k0 + n > MAX_CYCLES:
            raise ProcedureError(f"{proc.source}: longer than {MAX_CYCLES} cycles: too long for the batched twin")
        comp = seg.speed_compensation
        spans.append(SegmentSpan(i, str(seg.name), str(seg.kind), k0, n, d, comp, seg))
        if n == 0:
            continue
        t = np.minimum(np.arange(1, n + 1) * dt, d)
        f, x = seg.setpoints(t, start)
        f = np.broadcast_to(np.asarray(f, dtype=float), t.shape).copy()
        x = np.broadcast_to(np.asarray(x, dtype=float), t.shape).copy()
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(x))):
            raise ProcedureError(f"{proc.source}: segment {seg.name!r}: setpoints() returned a non-finite value")
        fs.append(f)
        xs.append(x)
        cs.append(np.full(n, math.nan if comp is None else (1.0 if comp else 0.0)))
        start = Setpoint(float(f[-1]), float(x[-1]))
        k0 += n
    if not fs:
        raise ProcedureError(f"{proc.source}: no segment with a duration: nothing to run")
    return Program(
        proc.name,
        proc.source,
        proc.text,
        np.concatenate(fs),
        np.concatenate(xs),
        np.concatenate(cs),
        tuple(spans),
        cfg.control.rate_Hz,
    )


def load_program(path: str | Path, cfg: RigConfig) -> Program:
    """A procedure file, checked against the rig's envelope (nothing beyond it is run), as a program."""
    proc = load_procedure(path, cfg)
    check(proc, cfg)
    return program(proc, cfg)
