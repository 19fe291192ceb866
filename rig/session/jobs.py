"""A checked plan as the tests to run: one :class:`Job` per test, and each test as the supervisor runs it.

``TestPlan`` is what the supervisor is handed: iterating it opens a fresh plan of the procedure,
each segment checked against the envelope before it starts (a Python procedure may branch on
measurements), with the test's name for the run's events. ``wants_results`` tells the setpoint
stream whether the procedure takes segment results (a Python generator) or can be streamed ahead.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any

from rig.config import RigConfig
from rig.errors import ProcedureError
from rig.procedure import Campaign, CampaignPlan, Envelope, Plan, Procedure
from rig.procedure.envelope import guarded
from rig.procedure.protocol import Segment, SegmentResult


@dataclass(frozen=True)
class Job:
    """One test to run: its number in the campaign (1-based), name, procedure and checked plan."""

    number: int
    name: str
    procedure: Procedure = field(repr=False)
    plan: Plan = field(repr=False)
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def sha256(self) -> str:
        return self.procedure.sha256

    @property
    def duration_s(self) -> float:
        return self.plan.duration_s


def jobs_for(target: Procedure | Campaign, plan: Plan | CampaignPlan) -> list[Job]:
    """The tests of a checked procedure (one job) or campaign (one per test, in order)."""
    if isinstance(target, Campaign):
        assert isinstance(plan, CampaignPlan)
        return [Job(i + 1, t.name, t.procedure, p, dict(t.parameters)) for i, (t, p) in enumerate(plan.tests)]
    assert isinstance(plan, Plan)
    return [Job(1, target.name, target, plan, dict(target.parameters))]


class TestPlan:
    """A job's segments for the supervisor, checked one by one as they are handed over.

    ``interrupted`` is asked before each segment: a stop the supervisor could not act on yet (it
    came between tests, or before the run began) still ends the run before the next segment.
    ``yielded`` collects the segments in the order they were handed over (for the log).
    """

    def __init__(
        self,
        job: Job,
        config: RigConfig,
        envelope: Envelope | None = None,
        interrupted: Callable[[], str] | None = None,
    ) -> None:
        self.job = job
        self.name = job.name
        self.config = config
        self.envelope = envelope
        self.interrupted = interrupted
        self.yielded: list[Segment] = []
        self.wants_results = job.procedure.is_python  # a file's segments do not depend on results

    def __iter__(self) -> Generator[Segment, SegmentResult | None, None]:
        return self._forward()

    def _forward(self) -> Generator[Segment, SegmentResult | None, None]:
        self.yielded.clear()
        segments = guarded(self.job.procedure, self.config, self.job.plan, self.envelope, self.yielded)
        result: SegmentResult | None = None
        while True:
            why = self.interrupted() if self.interrupted is not None else ""
            if why:
                raise ProcedureError(f"{why} before the next segment: stopping")
            try:
                seg = next(segments) if result is None else segments.send(result)
            except StopIteration:
                return
            result = yield seg
