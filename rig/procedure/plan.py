"""A checked plan: what each segment will command, its peaks, and the flow it needs.

Built by :mod:`rig.procedure.envelope`; printed by ``rig check``. Values are SI; the table
shows mm, mm/s and l/min because that is how the rig's people read them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from rig.procedure.protocol import Segment, Setpoint

if TYPE_CHECKING:
    from rig.procedure.loader import Campaign, Procedure, Test

M3_S_TO_L_MIN = 60_000.0


@dataclass(frozen=True, slots=True)
class SegmentPlan:
    """One segment as checked: its times, peaks and the valve flows at its worst instant."""

    index: int
    name: str
    kind: str
    parameters: str
    start_s: float
    duration_s: float
    speed_compensation: bool | None
    acquisition_rate_Hz: float
    peak_force_N: float  # signed value of the largest |force command|
    peak_position_m: float  # signed value of the largest |position setpoint|
    peak_velocity_m_s: float  # largest |position setpoint rate|
    flow_needed_m3_s: float  # force-actuator servovalve, at the worst instant
    flow_available_m3_s: float
    mean_flow_m3_s: float  # A |v| averaged over the segment (paper: 6.7 l/min at +/-20 mm 0.5 Hz)
    drive_flow_needed_m3_s: float  # driving-actuator servovalve, at its worst instant
    drive_flow_available_m3_s: float
    end: Setpoint


@dataclass(frozen=True)
class Plan:
    """A procedure that passed the envelope check, segment by segment."""

    procedure: Procedure
    segments: tuple[SegmentPlan, ...]
    warnings: tuple[str, ...]
    dry_run: bool = False  # a Python procedure, planned with empty measured results
    segment_objects: tuple[Segment, ...] = field(default=(), repr=False)  # what was checked, in order

    @property
    def duration_s(self) -> float:
        return sum(s.duration_s for s in self.segments)

    @property
    def peak_force_N(self) -> float:
        return max((s.peak_force_N for s in self.segments), key=abs, default=0.0)

    @property
    def peak_position_m(self) -> float:
        return max((s.peak_position_m for s in self.segments), key=abs, default=0.0)

    @property
    def peak_velocity_m_s(self) -> float:
        return max((s.peak_velocity_m_s for s in self.segments), default=0.0)

    @property
    def worst_flow(self) -> SegmentPlan | None:
        """The segment that comes closest to the force servovalve's capacity."""
        moving = [s for s in self.segments if s.flow_needed_m3_s > 0]
        return max(moving, key=lambda s: s.flow_needed_m3_s / max(s.flow_available_m3_s, 1e-30), default=None)

    def table(self) -> str:
        p = self.procedure
        head = f"{p.source}: {p.name}" + (f" - {p.description}" if p.description else "")
        rows = [
            (
                "#",
                "segment",
                "kind",
                "parameters",
                "time s",
                "force N",
                "pos mm",
                "vel mm/s",
                "flow l/min",
                "comp",
                "log Hz",
            )
        ]
        for s in self.segments:
            rows.append(
                (
                    str(s.index),
                    s.name,
                    s.kind,
                    s.parameters,
                    f"{s.duration_s:.2f}",
                    f"{s.peak_force_N:.0f}",
                    f"{s.peak_position_m * 1e3:.1f}",
                    f"{s.peak_velocity_m_s * 1e3:.1f}",
                    _flow(s),
                    _comp(s.speed_compensation),
                    f"{s.acquisition_rate_Hz:g}",
                )
            )
        lines = [head, *_columns(rows, right={0, 4, 5, 6, 7, 10})]
        note = " (dry run of a Python procedure: measured results taken as empty)" if self.dry_run else ""
        lines.append(
            f"estimated duration: {_duration(self.duration_s)} in {len(self.segments)} segment(s), "
            f"plus arming and the safe stop{note}"
        )
        lines.extend(f"warning: {w}" for w in self.warnings)
        return "\n".join(lines)


@dataclass(frozen=True)
class CampaignPlan:
    campaign: Campaign
    tests: tuple[tuple[Test, Plan], ...]

    @property
    def duration_s(self) -> float:
        return sum(plan.duration_s for _, plan in self.tests)

    @property
    def warnings(self) -> tuple[str, ...]:
        return tuple(w for _, plan in self.tests for w in plan.warnings)

    def table(self, segments: bool = False) -> str:
        c = self.campaign
        head = f"{c.source}: campaign {c.name}" + (f" (operator {c.operator})" if c.operator else "")
        if c.description:
            head += f" - {c.description}"
        rows = [("#", "test", "procedure", "segs", "time s", "force N", "pos mm", "vel mm/s", "flow l/min")]
        for i, (test, plan) in enumerate(self.tests):
            worst = plan.worst_flow
            rows.append(
                (
                    str(i + 1),
                    test.name,
                    test.origin,
                    str(len(plan.segments)),
                    f"{plan.duration_s:.1f}",
                    f"{plan.peak_force_N:.0f}",
                    f"{plan.peak_position_m * 1e3:.1f}",
                    f"{plan.peak_velocity_m_s * 1e3:.1f}",
                    _flow(worst) if worst else "-",
                )
            )
        lines = [head, *_columns(rows, right={0, 3, 4, 5, 6, 7})]
        lines.append(
            f"estimated duration: {_duration(self.duration_s)} in {len(self.tests)} test(s), "
            "plus arming and the safe stop of each"
        )
        if segments:
            for i, (test, plan) in enumerate(self.tests):
                lines.append("")
                lines.append(f"test {i + 1} of {len(self.tests)}: {test.name}")
                lines.append(plan.table())
        else:
            lines.extend(f"warning: {w}" for w in self.warnings)
        return "\n".join(lines)


def _flow(s: SegmentPlan) -> str:
    if s.flow_needed_m3_s <= 0.0:
        return f"0 / {s.flow_available_m3_s * M3_S_TO_L_MIN:.0f}"
    return f"{s.flow_needed_m3_s * M3_S_TO_L_MIN:.1f} / {s.flow_available_m3_s * M3_S_TO_L_MIN:.0f}"


def _comp(value: bool | None) -> str:
    return "-" if value is None else ("on" if value else "off")


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.1f} s"
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h:d} h {m:02d} min {s:02d} s" if h else f"{m:d} min {s:02d} s"


def _columns(rows: Sequence[tuple[str, ...]], right: set[int]) -> list[str]:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    out = []
    for r in rows:
        cells = [c.rjust(w) if i in right else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))]
        out.append("  ".join(cells).rstrip())
    return out
