"""RunStatus: how a test ended, the one status type of the run engine, the logs and the front ends.

The supervisor reports its own ending (rig.supervisor.runs.SupervisorStatus); the engine knows
more: whether the operator's program ended the test (Ctrl-C, the UI closed), whether the backend
failed, whether the log was lost. :func:`run_status` maps one into the other; the log's final
status (rig.logs.format.FINAL_STATUSES) is a RunStatus value, and a test checks the two agree.
"""

from __future__ import annotations

from enum import StrEnum

from rig.supervisor.runs import SupervisorStatus


class RunStatus(StrEnum):
    """How a test ended."""

    COMPLETED = "completed"  # the procedure ran to its end
    STOPPED = "stopped"  # a stop limit, a hold timeout or the operator stopped it (safely)
    TRIPPED = "tripped"  # a trip limit, an interlock, an emergency stop, or the backend failed
    ABORTED = "aborted"  # the operator's program ended it (Ctrl-C, SIGTERM, the UI closed), or it never ran
    ERROR = "error"  # the procedure failed (its own code, a refusal at run time): stopped safely
    FAILED = "failed"  # the log was lost (disk full, I/O error): stopped safely, the record is not complete


class Verdict(StrEnum):
    """What a front end shows for a test: its status, or its acceptance verdict when it completed."""

    PASS = "PASS"  # completed, every acceptance criterion met
    FAIL = "FAIL"  # completed, some criterion not met
    NO_CRITERIA = "OK"  # completed, no criteria to judge it by ("ran, no criteria")
    STOPPED = "STOPPED"
    TRIPPED = "TRIPPED"
    ABORTED = "ABORTED"
    ERROR = "ERROR"
    FAILED = "FAILED"
    SKIPPED = "SKIPPED"  # completed in an earlier run of the campaign, checked and not run again


def run_status(supervisor: str, *, interrupted: bool = False, backend_failed: bool = False) -> RunStatus:
    """The test's status from the supervisor's (a SupervisorStatus value) and what the engine saw."""
    s = SupervisorStatus(supervisor)
    if backend_failed:
        return RunStatus.TRIPPED
    if s is SupervisorStatus.COMPLETED:
        return RunStatus.COMPLETED
    if interrupted and s in (SupervisorStatus.STOPPED, SupervisorStatus.ESTOPPED):
        return RunStatus.ABORTED
    if s in (SupervisorStatus.TRIPPED, SupervisorStatus.ESTOPPED):
        return RunStatus.TRIPPED
    if s is SupervisorStatus.STOPPED:
        return RunStatus.STOPPED
    return RunStatus.ERROR


def verdict_for(status: RunStatus, passed: bool | None) -> Verdict:
    """``passed``: the acceptance verdict of a completed test (None: it had no criteria)."""
    if status is RunStatus.COMPLETED:
        if passed is None:
            return Verdict.NO_CRITERIA
        return Verdict.PASS if passed else Verdict.FAIL
    return Verdict(status.value.upper())
