"""Where each segment of a run lies in its log, what kind it is, and its parameters.

Sources, in order of trust:

1. ``segment`` and ``segment_end`` events, as the log reader reads them
   (:meth:`rig.logs.reader.Log.segments`, the one place that says where a segment lies).
2. The procedure stored in the log (TOML text, with the run's parameters substituted), which
   gives each segment's parameters; without segment events its segments are timed by counting
   cycles in the ``running`` state (the supervisor advances a procedure one cycle per running
   cycle), or from the start of the log when there is no state channel.
3. The signals (see :mod:`rig.report.detect`), when neither says what ran.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.logs.reader import Segment as LogSegment


@dataclass(frozen=True)
class Span:
    """One segment as it ran: [t_start_s, t_end_s) in run time."""

    index: int
    name: str
    kind: str  # ramp, hold, sine_disturbance, sine_force, sweep, curve, unknown
    t_start_s: float
    t_end_s: float
    parameters: dict[str, Any]  # the segment's table (kind-specific keys, SI units)
    speed_compensation: bool | None  # as the supervisor or procedure declared it
    planned_duration_s: float | None
    source: str  # events | procedure | signals
    segment: Any = field(default=None, compare=False, repr=False)  # rebuilt rig.procedure segment
    max_frequency_Hz: float | None = None  # highest commanded frequency (segment event), None if unknown

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def test_frequency_Hz(self) -> float | None:
        """Highest commanded frequency: the segment event's, else the sine's or the rebuilt segment's."""
        seg_f = getattr(self.segment, "max_frequency_Hz", None)
        for f in (self.max_frequency_Hz, self.parameters.get("frequency_Hz"), seg_f):
            if isinstance(f, (int, float)) and not isinstance(f, bool) and math.isfinite(f):
                return float(f)
        return None

    @property
    def completed(self) -> bool:
        """Ran for its planned duration (to within a cycle or two)."""
        if self.planned_duration_s is None:
            return True
        return self.duration_s >= self.planned_duration_s - 2.5e-3


@dataclass(frozen=True)
class ProcedureInfo:
    """What the stored procedure says: segments (rebuilt objects) and acceptance criteria."""

    name: str
    segments: tuple[Any, ...]
    acceptance: tuple[Any, ...]
    note: str = ""


def config_for_log(config_text: str, config_parsed: Mapping[str, Any]) -> tuple[Any, str]:
    """The run's configuration as a RigConfig, and a note when the demonstrator default stood in."""
    from rig.config import load_config, parse_config
    from rig.errors import RigError

    if config_text:
        try:
            return parse_config(config_text, source="<log config_text>"), ""
        except (RigError, ValueError) as exc:
            return load_config(), f"the log's configuration does not load ({exc}); demonstrator defaults used"
    return load_config(), "no configuration in the log; demonstrator defaults used"


def load_procedure_info(text: str, parameters: Mapping[str, Any], config: Any) -> ProcedureInfo | None:
    """Parse a stored TOML procedure with the run's parameters; None for Python or no procedure."""
    from rig.errors import RigError
    from rig.procedure.loader import procedure_from_data

    if not text.strip():
        return None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return None  # a Python procedure (or not a procedure): nothing to rebuild
    if "segment" not in data:
        return None
    head = data.get("procedure", {}) if isinstance(data.get("procedure", {}), dict) else {}
    declared = head.get("parameters", {}) if isinstance(head.get("parameters", {}), dict) else {}
    params = {k: v for k, v in dict(parameters).items() if k in declared}
    try:
        proc = procedure_from_data(data, "<log procedure_text>", text, config, parameters=params or None)
    except (RigError, ValueError, TypeError) as exc:
        return ProcedureInfo("", (), (), f"stored procedure does not load: {exc}")
    return ProcedureInfo(proc.name, tuple(proc.segments), tuple(proc.acceptance))


def segment_table(seg: Any) -> dict[str, Any]:
    """A rebuilt segment's parameters as a plain dict (its TOML table plus the derived duration)."""
    try:
        table = dict(seg.to_table())
    except AttributeError:
        table = {}
    table.pop("kind", None)
    table.pop("name", None)
    table["duration_s"] = float(seg.duration_s)
    return table


def rebuild_segment(kind: str, parameters: Mapping[str, Any]) -> Any:
    """The rig.procedure segment object for a kind and its table, or None if it does not build."""
    from rig.errors import RigError
    from rig.procedure.segments import KINDS

    cls = KINDS.get(kind)
    if cls is None:
        return None
    try:
        import dataclasses

        names = {f.name for f in dataclasses.fields(cls) if f.init}
        return cls(**{k: v for k, v in parameters.items() if k in names})
    except (RigError, ValueError, TypeError):
        return None


def spans_from_segments(segments: Sequence[LogSegment], procedure: ProcedureInfo | None) -> list[Span]:
    """Spans of the segments the log reader found (:meth:`rig.logs.reader.Log.segments`: the
    ``segment`` and ``segment_end`` events), with the parameters the event carried or, where it
    carried none, the stored procedure's segment of the same index, name and kind."""
    spans: list[Span] = []
    proc_segments = procedure.segments if procedure is not None else ()
    for s in segments:
        seg = None
        params: dict[str, Any] = {}
        if s.parameters:
            params = dict(s.parameters)
            seg = rebuild_segment(s.kind, params)
        elif 0 <= s.index < len(proc_segments):
            cand = proc_segments[s.index]
            if cand.kind == s.kind and cand.name == s.name:
                seg = cand
                params = segment_table(cand)
        planned = s.planned_duration_s
        if planned is None and seg is not None:
            planned = float(seg.duration_s)
        spans.append(
            Span(
                s.index,
                s.name,
                s.kind,
                s.t_start_s,
                s.t_end_s,
                params,
                s.speed_compensation,
                planned,
                "events",
                seg,
                s.max_frequency_Hz,
            )
        )
    return spans


def spans_from_boundaries(
    segments: Sequence[Any], starts_s: Sequence[float], end_s: float, source: str = "procedure"
) -> list[Span]:
    """Spans for procedure segments whose start times were found (by counting running cycles)."""
    spans = []
    for i, t0 in enumerate(starts_s):
        seg = segments[i]
        t1 = starts_s[i + 1] if i + 1 < len(starts_s) else end_s
        spans.append(
            Span(
                i,
                seg.name,
                seg.kind,
                float(t0),
                float(max(t1, t0)),
                segment_table(seg),
                seg.speed_compensation,
                float(seg.duration_s),
                source,
                seg,
                float(getattr(seg, "max_frequency_Hz", 0.0) or 0.0),
            )
        )
    return spans
