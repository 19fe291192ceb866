"""The run engine: a checked procedure or campaign turned into one recorded run per test.

  engine.py          RunEngine: sequencing (arm, run, next test), resume, interrupts, one log per test
  jobs.py            a checked plan as the list of tests to run, each as the supervisor runs it
  recording.py       one test's HDF5 log: its name, provenance, and the reader feeding it
  campaign_state.py  a campaign's progress on disk, so that running it again resumes it
  results.py         how a test and a campaign ended (TestResult, CampaignResult), and their one-line words
  status.py          RunStatus, the one status type of a test; the supervisor's results map into it
  listener.py        what a front end is told while tests run (progress, results)
  outdir.py          an output directory locked by one run; logs created exclusively, never through links

`rig run`, `rig tui` and the Python API (rig.api) are thin front ends over :class:`RunEngine`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.session.engine import RunEngine
    from rig.session.jobs import Job
    from rig.session.results import CampaignResult, TestResult
    from rig.session.status import RunStatus

__all__ = ["CampaignResult", "Job", "RunEngine", "RunStatus", "TestResult"]

_WHERE = {
    "RunEngine": "rig.session.engine",
    "Job": "rig.session.jobs",
    "CampaignResult": "rig.session.results",
    "TestResult": "rig.session.results",
    "RunStatus": "rig.session.status",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        import importlib

        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'rig.session' has no attribute {name!r}")
