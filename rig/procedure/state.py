"""A campaign's progress on disk, so that running it again resumes where it stopped.

One JSON file per campaign in the output directory, rewritten atomically (temporary file,
then rename) when a test starts and when it ends. A test whose run completed (whatever its
acceptance verdict) is skipped next time, unless its procedure changed (its sha256 differs);
a test that was running when the process died, or that tripped, was aborted or stopped, is
run again, into a new log.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rig.errors import ProcedureError

STATE_FORMAT = "rig-campaign-state"
STATE_VERSION = 1
DONE = "completed"  # the run ran to its end: not run again


def safe_name(name: str) -> str:
    """A test or campaign name as a file name: letters, digits, '.', '-' and '_' only."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return s[:80] or "test"


@dataclass
class TestRecord:
    """What the state file knows of one test."""

    name: str
    sha256: str
    status: str = "running"  # running | completed | stopped | tripped | aborted | error
    verdict: str = ""  # pass | fail | "" (no limits, or did not complete)
    reason: str = ""
    log: str = ""
    attempts: int = 0
    logs: list[str] = field(default_factory=list)


@dataclass
class CampaignState:
    path: Path
    campaign: str
    source: str
    tests: dict[str, TestRecord] = field(default_factory=dict)

    @classmethod
    def load(cls, path: Path, campaign: str, source: str) -> CampaignState:
        """The state in ``path``, or a fresh one if there is none."""
        if not path.exists():
            return cls(path, campaign, source)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("format") != STATE_FORMAT or data.get("version") != STATE_VERSION:
                raise ValueError("not a campaign state file of this version")
            if data.get("campaign") != campaign:
                raise ValueError(f"belongs to campaign {data.get('campaign')!r}, not {campaign!r}")
            tests = {name: TestRecord(**rec) for name, rec in data["tests"].items()}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise ProcedureError(
                f"{path}: campaign state = '...': cannot be used to resume ({exc}); move it away or run with --restart"
            ) from exc
        return cls(path, campaign, source, tests)

    def save(self) -> None:
        data: dict[str, Any] = {
            "format": STATE_FORMAT,
            "version": STATE_VERSION,
            "campaign": self.campaign,
            "source": self.source,
            "tests": {n: asdict(r) for n, r in self.tests.items()},
        }
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True), encoding="utf-8")
        os.replace(tmp, self.path)

    def done(self, name: str, sha256: str) -> TestRecord | None:
        """The record of a test that need not run again, or None."""
        rec = self.tests.get(name)
        if rec is not None and rec.status == DONE and rec.sha256 == sha256:
            return rec
        return None

    def changed(self, name: str, sha256: str) -> bool:
        """True when the test completed before, but with another procedure."""
        rec = self.tests.get(name)
        return rec is not None and rec.status == DONE and rec.sha256 != sha256

    def start(self, name: str, sha256: str, log: Path) -> TestRecord:
        prev = self.tests.get(name)
        rec = TestRecord(
            name=name,
            sha256=sha256,
            status="running",
            log=str(log),
            attempts=(prev.attempts if prev else 0) + 1,
            logs=[*(prev.logs if prev else []), str(log)],
        )
        self.tests[name] = rec
        self.save()
        return rec

    def finish(self, name: str, status: str, verdict: str, reason: str) -> None:
        rec = self.tests[name]
        rec.status, rec.verdict, rec.reason = status, verdict, reason
        self.save()


def log_path(out_dir: Path, index: int | None, name: str) -> Path:
    """A new log file name: ``NN-name.h5``, then ``NN-name-attempt2.h5`` ... if taken."""
    stem = (f"{index:02d}-" if index is not None else "") + safe_name(name)
    path = out_dir / f"{stem}.h5"
    n = 2
    while path.exists():
        path = out_dir / f"{stem}-attempt{n}.h5"
        n += 1
    return path
