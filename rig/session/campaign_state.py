"""A campaign's progress on disk, so that running it again resumes where it stopped.

One JSON file per campaign in the output directory, rewritten atomically (temporary file,
then rename) when a test starts and when it ends. A test whose run completed (whatever its
acceptance verdict) may be skipped next time: the run engine skips it only if its log is there,
opens, is complete, and records the same procedure and configuration (their sha256) as the run
about to start; otherwise it runs it again and says why. A test that was running when the
process died, or that tripped, was aborted or stopped, is run again, into a new log.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rig.errors import LogError, ProcedureError

STATE_FORMAT = "rig-campaign-state"
STATE_VERSION = 1
DONE = "completed"  # the run ran to its end: not run again
MAX_STATE_BYTES = 16 << 20  # a state file larger than this is not one this program wrote


@dataclass
class TestRecord:
    """What the state file knows of one test."""

    name: str
    sha256: str
    config_sha256: str = ""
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
            if not path.is_file():
                raise ValueError("not a regular file")
            if path.stat().st_size > MAX_STATE_BYTES:
                raise ValueError(f"larger than {MAX_STATE_BYTES} bytes")
            data = json.loads(path.read_text(encoding="utf-8"))
            if not isinstance(data, dict):
                raise ValueError(f"holds {type(data).__name__}, not a table")
            if data.get("format") != STATE_FORMAT or data.get("version") != STATE_VERSION:
                raise ValueError("not a campaign state file of this version")
            if data.get("campaign") != campaign:
                raise ValueError(f"belongs to campaign {data.get('campaign')!r}, not {campaign!r}")
            raw = data["tests"]
            if not isinstance(raw, dict) or not all(isinstance(r, dict) for r in raw.values()):
                raise ValueError("'tests' is not a table of tables")
            tests = {str(name): TestRecord(**rec) for name, rec in raw.items()}
        except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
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
        try:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(json.dumps(data, indent=1, sort_keys=True))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            try:
                tmp.unlink()
            except OSError:
                pass
            raise LogError(f"{self.path}: cannot save the campaign state: {exc.strerror or exc}") from exc

    def done(self, name: str, sha256: str) -> TestRecord | None:
        """The record of a test the state file says completed with this procedure, or None (the run
        engine still checks its log before it skips it)."""
        rec = self.tests.get(name)
        if rec is not None and rec.status == DONE and rec.sha256 == sha256:
            return rec
        return None

    def changed(self, name: str, sha256: str) -> bool:
        """True when the test completed before, but with another procedure."""
        rec = self.tests.get(name)
        return rec is not None and rec.status == DONE and rec.sha256 != sha256

    def start(self, name: str, sha256: str, log: Path, config_sha256: str = "") -> TestRecord:
        prev = self.tests.get(name)
        rec = TestRecord(
            name=name,
            sha256=sha256,
            config_sha256=config_sha256,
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
