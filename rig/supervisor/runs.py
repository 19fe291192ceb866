"""A run of a procedure as the supervisor sees it: how it is ending, and how it ended.

The supervisor's own statuses (:class:`SupervisorStatus`): completed, stopped, tripped, estopped,
error. A more severe ending overrides a milder one that was recorded first (a stop that trips on its
way down ends as tripped). The run engine (rig.session) maps these into its own run status, which
also knows what only it can see (the operator's program interrupted, the log lost).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from rig.procedure.protocol import SegmentResult
from rig.stream import Event
from rig.supervisor.limits import Firing


class SupervisorStatus(StrEnum):
    """How a run ended, by the supervisor's account, in rising severity."""

    COMPLETED = "completed"
    STOPPED = "stopped"
    ERROR = "error"
    TRIPPED = "tripped"
    ESTOPPED = "estopped"

    @property
    def rank(self) -> int:
        return _RANK[self]


_RANK = {s: i for i, s in enumerate(SupervisorStatus)}
RUN_STATUSES: tuple[str, ...] = tuple(s.value for s in SupervisorStatus)


@dataclass(frozen=True)
class RunResult:
    """How a run ended, and what happened in it."""

    status: str  # a SupervisorStatus value
    reason: str
    start_time_s: float
    end_time_s: float
    cycles: int
    segments: tuple[SegmentResult, ...] = ()
    limits: tuple[Firing, ...] = ()
    events: tuple[Event, ...] = ()
    error: BaseException | None = field(default=None, compare=False)

    @property
    def ok(self) -> bool:
        return self.status == SupervisorStatus.COMPLETED.value

    @property
    def duration_s(self) -> float:
        return self.end_time_s - self.start_time_s


@dataclass
class RunRecord:
    """A run in progress: when it began, and the ending recorded so far."""

    start_time_s: float
    start_cycle: int
    procedure: Any
    auto_run: bool
    name: str = ""
    status: str = ""
    reason: str = ""
    error: BaseException | None = None
    limits: list[Firing] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)

    def end_as(self, status: SupervisorStatus | str, reason: str, error: BaseException | None = None) -> None:
        """Record why the run is ending; a more severe ending overrides a milder one."""
        new = SupervisorStatus(status)
        if not self.status or new.rank > SupervisorStatus(self.status).rank:
            self.status, self.reason = new.value, reason
            if error is not None:
                self.error = error
