"""The Python API (rig.api): docs/python-api.md's worked example runs as written, on the simulated rig;
a script without a __main__ guard runs several tests in one process; failures come back as the run
engine's statuses and exceptions, never as exit codes."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import pytest

import rig.api
from rig.errors import BackendError, ProcedureError, UsageError
from rig.logs import format as fmt
from rig.session.status import RunStatus

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "python-api.md"
QUICK = ROOT / "procedures" / "examples" / "quick_ramp.toml"


def doc_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", DOC.read_text(encoding="utf-8"), flags=re.S)


def test_the_worked_example_runs_as_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "procedures").symlink_to(ROOT / "procedures")
    monkeypatch.chdir(tmp_path)
    blocks = doc_blocks()
    assert len(blocks) >= 5
    threads = threading.active_count()
    ns: dict[str, object] = {}
    for block in blocks:  # one namespace, one after the other: the cells of a notebook
        exec(compile(block, str(DOC), "exec"), ns)
    assert threading.active_count() == threads  # every run closed its loop, its readers and its writers

    # what the example ran is on disk: one log per test, the campaign's state, the stopped test's log
    stopped = tmp_path / "out" / "stopped" / "quick-compensation.h5"
    with rig.api.open_log(stopped) as log:
        assert log.status == RunStatus.ABORTED.value
        b = log.segment("(b) compensation on")
        assert not b.completed
    campaign = ns["campaign"]
    assert isinstance(campaign, rig.api.CampaignResult)
    second = campaign.results[1].log
    assert second is not None
    with rig.api.open_log(second) as log:  # the campaign's second test has its own time base
        t = log.channels["time"].values
        assert t[0] == 0.0
        offset = log.time_offset_s
        assert offset is not None and offset > 1.0  # where the loop's clock stood after the first test
        status = fmt.decode_status(log.file[fmt.STATUS][0])
        assert status["duration_s"] == pytest.approx(log.duration_s, abs=1e-9)  # /status agrees with rig log info
        assert all(e.time_s >= 0.0 for e in log.events)
        assert log.segments()[0].t_start_s < 1.0


SCRIPT = """
import rig.api
first = rig.api.run({proc!r}, out={out!r})
second = rig.api.run({proc!r}, out={out!r})
print(first.status.value, second.status.value, first.log.name, second.log.name)
print(first.reason, "|", second.reason)
"""


def test_a_script_without_a_main_guard_runs_test_after_test(tmp_path: Path) -> None:
    script = tmp_path / "script.py"
    script.write_text(SCRIPT.format(proc=str(QUICK), out=str(tmp_path / "out")), encoding="utf-8")
    done = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines[0].split() == ["completed", "completed", "quick-ramp.h5", "quick-ramp-attempt2.h5"], lines


def test_a_backend_that_cannot_be_opened_raises_and_writes_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    port = tmp_path / "no-such-adapter"
    from rig.config import load_config

    cfg = load_config().replace(can={"interface": "slcan", "channel": str(port)})
    with pytest.raises(BackendError, match="cannot be opened") as caught:
        rig.api.run(QUICK, backend="can", config=cfg, out=out)
    assert str(port) in str(caught.value)
    assert not out.exists()


def test_refused_input_raises_before_anything_moves(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[procedure]\nname = "bad"\n[[segment]]\nkind = "ramp"\nforce_N = 1e9\nduration_s = 1.0\n')
    with pytest.raises(ProcedureError, match="force_N"):
        rig.api.run(bad, out=tmp_path / "out")
    assert not (tmp_path / "out").exists()
    with pytest.raises(UsageError, match="run_campaign"):
        rig.api.run(ROOT / "procedures" / "examples" / "quick_campaign.toml", out=tmp_path / "out")


def test_a_callback_that_raises_costs_neither_the_run_nor_its_log(tmp_path: Path) -> None:
    calls = []

    def broken(p: rig.api.Progress) -> None:
        calls.append(p.kind)
        if p.kind == "segment":
            raise ValueError("a bug in the notebook's plotting")

    with pytest.warns(UserWarning, match="progress callback raised"):
        run = rig.api.start(QUICK, out=tmp_path / "out", progress=broken)
        result = run.wait().results[0]
    assert result.status is RunStatus.COMPLETED
    assert isinstance(run.callback_error, ValueError)
    assert calls.count("segment") == 1 and "result" not in calls  # not called again after it raised
    with rig.api.open_log(result.log) as log:
        assert log.complete and len(log.segments()) == 3
