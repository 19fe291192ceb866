"""What a front end is told while the run engine runs tests: every method a no-op by default.

The engine calls these from its own thread and from the log's reader thread (progress, segments),
so an implementation must be quick and thread-safe; the terminal UI and the command line's progress
bar are two, a notebook's callback another.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.session.campaign_state import TestRecord
    from rig.session.jobs import Job
    from rig.session.results import TestResult


class RunListener:
    """Subclass and override what you need."""

    def campaign_started(self, name: str, jobs: list[Job]) -> None:
        """A campaign (or a single procedure: one job) is about to run."""

    def test_skipped(self, job: Job, record: TestRecord, total: int) -> None:
        """Resume: ``job`` completed in an earlier run, and its log checks; it is not run again."""

    def test_rerun(self, job: Job, why: str, total: int) -> None:
        """Resume: ``job`` is run again although the state file says it completed, because ``why``."""

    def test_started(self, job: Job, total: int, log: str) -> None:
        """``job`` starts; its log is ``log``."""

    def segment_started(self, index: int, name: str, time_s: float) -> None:
        """The running test's segment ``index`` began at ``time_s`` (the test's time)."""

    def progress(self, time_s: float) -> None:
        """The running test has reached ``time_s`` (called per sample block: keep it cheap)."""

    def test_finished(self, result: TestResult, total: int) -> None:
        """A test ended, however it ended."""

    def message(self, text: str) -> None:
        """A note for the operator (a signal received, a rerun and why)."""
