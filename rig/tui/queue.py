"""The procedure or campaign queue the UI runs: checked tests, their status, progress and time left.

A procedure file is a queue of one test; a campaign file one test per campaign test. Loading a
file is loading *and* checking it with the same functions as ``rig check`` (``rig.procedure.load``
and ``rig.procedure.check``), so nothing runs that the envelope check refused. The supervisor is
given each test as a :class:`QueuedRun`, an iterable of segments carrying the test's name, each
segment checked again as it starts (as ``rig run`` does: a Python procedure may branch).
"""

from __future__ import annotations

import math
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rig.config import RigConfig
from rig.procedure import Campaign, CampaignPlan, Plan, Procedure, check, load, loads
from rig.procedure.envelope import guarded
from rig.procedure.protocol import Segment, SegmentResult
from rig.session.jobs import Job

PENDING = "pending"


@dataclass(frozen=True)
class QueuedRun:
    """One test as the supervisor runs it: iterating opens a fresh plan of the procedure, each
    segment checked against the envelope before it starts; ``yielded`` collects them (for the log)."""

    name: str
    procedure: Procedure = field(repr=False)
    config: RigConfig = field(repr=False)
    plan: Plan = field(repr=False)
    yielded: list[Segment] = field(default_factory=list, repr=False)

    def __iter__(self) -> Generator[Segment, SegmentResult | None, None]:
        self.yielded.clear()
        return guarded(self.procedure, self.config, self.plan, None, self.yielded)


@dataclass
class QueueItem:
    name: str
    origin: str  # procedure file, or "inline" in a campaign
    plan: Plan
    status: str = PENDING  # pending | running | completed | stopped | tripped | estopped | error
    reason: str = ""
    parameters: dict[str, Any] = field(default_factory=dict)  # the campaign's grid values (logged)

    @property
    def duration_s(self) -> float:
        return self.plan.duration_s


@dataclass(frozen=True)
class QueueView:
    """The queue as shown: the current test, its segment, progress and time left."""

    title: str
    items: tuple[tuple[str, str, float], ...]  # (name, status, duration_s)
    current: int  # index of the test running or next to run; -1: empty
    segment: str  # "2/4 hold 55 kN (hold)", or ""
    progress: float  # of the current test, 0..1 (nan: nothing loaded)
    time_left_s: float  # of the current test
    queue_left_s: float  # of this and the remaining tests


EMPTY_QUEUE = QueueView("no procedure loaded", (), -1, "", math.nan, math.nan, math.nan)


class RunQueue:
    """Tests loaded from one file, in order, with a cursor on the one to run next."""

    def __init__(
        self, source: str, title: str, items: list[QueueItem], plan_text: str, *, campaign: str = "", operator: str = ""
    ) -> None:
        self.source = source
        self.title = title
        self.items = items
        self.plan_text = plan_text  # the same table 'rig check' prints
        self.campaign = campaign  # the campaign's name ("" for a lone procedure)
        self.operator = operator  # the campaign's operator, if it names one
        self.cursor = 0

    @classmethod
    def load(cls, path: str | Path, config: RigConfig) -> RunQueue:
        """Load and check a procedure or campaign file; ProcedureError if refused (file, key, value, range)."""
        return cls._checked(load(path, config), str(path), config)

    @classmethod
    def from_text(cls, text: str, source: str, config: RigConfig) -> RunQueue:
        """The queue of a procedure's TOML text (as a log stores it), checked the same way."""
        return cls._checked(loads(text, source=source, config=config), source, config)

    @classmethod
    def _checked(cls, target: Procedure | Campaign, path: str, config: RigConfig) -> RunQueue:
        plan = check(target, config)
        if isinstance(plan, CampaignPlan):
            items = [QueueItem(t.name, t.origin, p, parameters=dict(t.parameters)) for t, p in plan.tests]
            c = plan.campaign
            return cls(
                str(path), f"campaign {c.name}", items, plan.table(segments=False), campaign=c.name, operator=c.operator
            )
        assert isinstance(plan, Plan)
        proc = plan.procedure
        return cls(
            str(path),
            proc.name,
            [QueueItem(proc.name, str(path), plan, parameters=dict(proc.parameters))],
            plan.table(),
        )

    @property
    def current(self) -> QueueItem | None:
        return self.items[self.cursor] if 0 <= self.cursor < len(self.items) else None

    @property
    def finished(self) -> bool:
        return self.cursor >= len(self.items)

    def next_run(self, config: RigConfig) -> QueuedRun | None:
        item = self.current
        if item is None:
            return None
        return QueuedRun(item.name, item.plan.procedure, config, item.plan)

    def jobs_from_cursor(self) -> list[Job]:
        """The tests still to run, from the current one on, as the run engine's jobs."""
        return [
            Job(i + 1, item.name, item.plan.procedure, item.plan, dict(item.parameters))
            for i, item in enumerate(self.items)
            if i >= self.cursor
        ]

    def started(self) -> None:
        item = self.current
        if item is not None:
            item.status, item.reason = "running", ""

    def ended(self, status: str, reason: str) -> bool:
        """Record how the current test ended; a completed test moves the cursor on. True if it did."""
        item = self.current
        if item is None:
            return False
        item.status, item.reason = status, reason
        if status == "completed":
            self.cursor += 1
            return True
        return False

    def view(self, running_s: float, segment: str, active: bool) -> QueueView:
        item = self.current
        items = tuple((i.name, i.status, i.duration_s) for i in self.items)
        if item is None:
            return QueueView(self.title, items, self.cursor, "", 1.0, 0.0, 0.0)
        done = running_s if item.status != PENDING else 0.0  # an ended test shows how far it got
        d = item.duration_s
        progress = min(1.0, done / d) if d > 0 else (1.0 if active else 0.0)
        left = max(0.0, d - done)
        rest = sum(i.duration_s for i in self.items[self.cursor + 1 :])
        return QueueView(self.title, items, self.cursor, segment if active else "", progress, left, left + rest)
