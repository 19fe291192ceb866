"""A log whose disk fills or fails: the writer says so at once, the rig stops, the test ends failed (exit 6)
and every reader says the log was lost (issue 14, "a full disk leaves a log marked completed").

The disk is a real small filesystem: a 1 MB tmpfs mounted in the test's directory (skipped, with the
reason, where mounting is not permitted), or a file size limit (RLIMIT_FSIZE) on a `rig run` process,
which makes its writes fail with EFBIG through the same path and needs no privilege.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.cli import EXIT_FAILED, EXIT_LOG, main
from rig.config import load_config
from rig.errors import LogError
from rig.logs import LoggingSettings, LogWriter, RunInfo, open_log, recover_log
from rig.logs import format as fmt
from rig.stream import Event, SampleBlock

REPO = Path(__file__).resolve().parents[1]
NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
SMALL = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=256)
HOLD_S = 600.0  # far longer than the disk lasts: a run that was not stopped would show it
PLANNED_S = 0.5 + HOLD_S + 0.5
PROCEDURE = (
    '[procedure]\nname = "{name}"\n[[segment]]\nkind = "ramp"\nforce_N = 5000\nduration_s = 0.5\n'
    '[[segment]]\nkind = "hold"\nduration_s = {hold}\n[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = 0.5\n'
)


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    """A real 1 MB filesystem (tmpfs) at tmp_path/small; skipped where mounting is not permitted."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if shutil.which("mount") is None:
        pytest.skip("no mount command here; the RLIMIT_FSIZE test covers the same path")
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(
            f"cannot mount a small tmpfs here ({done.stderr.strip() or 'not permitted'}); RLIMIT_FSIZE covers it"
        )
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, check=False)


def rows(start: int, n: int, width: int = NC) -> np.ndarray:
    """Rows that do not compress away (noise), time i/1000 s in column 0."""
    out = np.random.default_rng(start).normal(size=(n, width)) * 1e3
    out[:, 0] = np.arange(start, start + n) / 1000.0
    return out


def fill(w: LogWriter, limit_rows: int = 2_000_000) -> np.ndarray:
    """Feed the writer until it reports its log lost (or ``limit_rows``); the rows handed over."""
    import time

    sent = []
    n = 0
    while w.failure is None and n < limit_rows:
        block = rows(n, 100)
        sent.append(block)
        w.submit(SampleBlock(block, block[:, :NT]))
        n += 100
        time.sleep(0.0005)  # let the writer thread run; nothing here depends on how long it takes
    return np.concatenate(sent)


def info(path: Path, *extra: str) -> tuple[int, str]:
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["log", "info", *extra, str(path)])
    return code, out.getvalue()


def test_a_full_disk_ends_the_writer_at_once_and_the_log_says_failed(small_fs: Path, tmp_path: Path) -> None:
    path = small_fs / "full.h5"
    told: list[str] = []
    w = LogWriter(
        path, RunInfo(test_name="disk full"), truth_channels=TRUTH_CHANNELS, settings=SMALL, on_error=told.append
    )
    w.start()
    sent = fill(w)
    assert w.failure is not None and w.failure.startswith("log lost (No space left on device")
    assert told == [w.failure]  # said once, at once, to whoever must stop the rig
    assert w.submit(SampleBlock(rows(0, 10), rows(0, 10)[:, :NT])) is False  # nothing more is accepted
    assert w.submit(Event(0.0, "info", "", "after the loss")) is False
    w.close("failed", w.failure)  # acknowledged: no error
    with open_log(path) as log:
        assert (log.status, log.reason) == ("failed", w.failure)
        assert not log.complete and log.closed and log.lost == w.failure and log.condition == "lost"
        assert log.problems == []  # what reached the disk is intact and checks
        assert 0 < log.rows < len(sent)
        got = np.column_stack([log.channels[c.name].values for c in CONTROL_CHANNELS])
        np.testing.assert_array_equal(got, sent[: log.rows])
        assert "only its first" in log.incomplete_note
    code, out = info(path)
    assert code == EXIT_LOG and f"status     failed: {w.failure}" in out and "LOST:" in out
    code, out = info(path, "--json")
    md = json.loads(out)
    assert code == EXIT_LOG and md["condition"] == "lost" and md["complete"] is False and md["lost"] == w.failure
    copy = recover_log(path, tmp_path / "copy.h5").path  # left open by its writer: a clean copy can be made
    with open_log(copy) as log:
        assert log.recovered and log.problems == [] and log.rows == len(sent[: log.rows]) > 0
        assert "'failed'" in log.reason


def test_closing_a_lost_log_with_any_other_status_raises(small_fs: Path) -> None:
    path = small_fs / "full.h5"
    w = LogWriter(path, RunInfo(test_name="disk full"), settings=SMALL)
    w.start()
    fill(w)
    with pytest.raises(LogError, match=r"full\.h5: log lost \(No space left on device"):
        w.close("completed", "procedure completed")
    with open_log(path) as log:
        assert log.status == "failed" and not log.complete


def test_a_log_nothing_more_can_reach_stays_running_and_is_never_called_complete(tmp_path: Path) -> None:
    """The worst case: even the final status cannot be written (the descriptor now writes to /dev/full),
    so the file keeps what its last flush wrote: status running, no checksum."""
    path = tmp_path / "dead.h5"
    told: list[str] = []
    w = LogWriter(path, RunInfo(test_name="dead disk"), settings=SMALL, on_error=told.append)
    w.start()
    w.submit(SampleBlock(rows(0, 600)))
    while w.rows_flushed < 600:  # the rows and a flush reach the disk
        w.submit(Event(0.0, "info", "", "wait"))
        w._stop.wait(0.01)
    full = os.open("/dev/full", os.O_RDWR)
    os.dup2(full, w._file.id.get_vfd_handle())  # every later write fails with ENOSPC, reads see zeros
    os.close(full)
    fill(w)
    w.close("failed", w.failure or "")
    assert told and told[0].startswith("log lost (")
    # HDF5 keeps a file it failed to close open in this process, and would hand that (dead) file to a
    # reader here: read a copy, as another process (rig log info) reads the file on disk
    path = Path(shutil.copy(path, tmp_path / "copy.h5"))
    with open_log(path) as log:
        assert log.status == fmt.STATUS_RUNNING and not log.complete and not log.closed
        assert log.rows == 600 and log.condition == "incomplete"
    code, out = info(path)
    assert code == EXIT_FAILED and "completed" not in out and "INCOMPLETE" in out


def procedure(tmp: Path, name: str = "hold") -> Path:
    p = tmp / f"{name}.toml"
    p.write_text(PROCEDURE.format(name=name, hold=HOLD_S))
    return p


RESULT = re.compile(r"^test 1/\d+ (\S+): FAILED after ([0-9.]+) s: (log lost \(.*\)): (rig .*); log (\S+)$", re.M)


def check_lost_run(out_text: str, tmp: Path, cause: str) -> Path:
    """The run's result line says FAILED with the loss and that the loss stopped the rig (not a run on,
    unrecorded, to its end), and every reader says the log was lost.

    How much run time passes between the last row on disk and the stop is not asserted: a lockstep
    simulator outruns the writer thread (the GIL), so the writer meets the full disk late in run time,
    if promptly in wall-clock time."""
    m = RESULT.search(out_text)
    assert m, out_text
    duration, reason, how, log_path = float(m[2]), m[3], m[4], Path(m[5])
    assert cause in reason
    assert how == "rig stopped (stop by log lost)" and duration < PLANNED_S
    with open_log(log_path) as log:
        assert (log.status, log.reason) == ("failed", reason)
        assert not log.complete and log.condition == "lost" and log.problems == []
        assert log.duration_s < duration
    code, text = info(log_path)
    assert code == EXIT_LOG and "failed: log lost" in text
    report = subprocess.run(
        [sys.executable, "-m", "rig.cli", "report", str(log_path), "--out", str(tmp / "report"), "--quiet"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert report.returncode == EXIT_LOG, report.stderr
    assert f"{log_path}: lost: log lost" in report.stderr and "Traceback" not in report.stderr
    return log_path


def test_rig_run_on_a_full_disk_stops_the_rig_and_exits_6(
    small_fs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", str(procedure(tmp_path)), "--out", str(small_fs / "out"), "--quiet"])
    out = capsys.readouterr().out
    assert code == EXIT_LOG
    check_lost_run(out, tmp_path, "No space left on device")


# RLIMIT_FSIZE bounds shared memory too (a ring is a file in /dev/shm): the limit is set once the
# supervisor's rings exist, in the process that writes the logs.
LIMITED_RUN = """
import resource, signal, sys
from rig import cli
from rig.supervisor import frontend

opened = frontend.Supervisor.open

def open_then_limit(self):
    opened(self)
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))

frontend.Supervisor.open = open_then_limit
sys.exit(cli.main(sys.argv[1:]))
"""


def test_rig_run_with_a_file_size_limit_stops_and_exits_6(tmp_path: Path) -> None:
    """RLIMIT_FSIZE makes a write past 1 MB fail with EFBIG (SIGXFSZ ignored): no privilege needed."""
    done = subprocess.run(
        [sys.executable, "-c", LIMITED_RUN, "run", str(procedure(tmp_path)), "--out", str(tmp_path / "out"), "--quiet"],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert done.returncode == EXIT_LOG, done.stderr
    assert "Traceback" not in done.stderr
    check_lost_run(done.stdout, tmp_path, "File too large")


@pytest.mark.parametrize(
    ("action", "supervisor"),
    [("stop", ("stopped", "stop by log lost")), ("trip", ("estopped", "emergency stop (log lost)"))],
)
def test_the_engine_stops_the_rig_as_on_failure_says(
    small_fs: Path, tmp_path: Path, action: str, supervisor: tuple[str, str]
) -> None:
    from rig.backend import make_backend
    from rig.procedure import Envelope, check, load
    from rig.session.engine import RunEngine
    from rig.session.jobs import jobs_for
    from rig.session.status import RunStatus, Verdict
    from rig.supervisor import Supervisor

    config = load_config().replace(logging={"on_failure": action})
    target = load(procedure(tmp_path), config)
    env = Envelope.from_config(config)
    jobs = jobs_for(target, check(target, config, env))
    sup = Supervisor(config, make_backend("sim", config))
    try:
        engine = RunEngine(sup, config, out_dir=small_fs / "out", backend_name="sim", envelope=env)
        result = engine.run_jobs(jobs, name="hold", campaign=False).results[0]
        assert (sup.last_result.status, sup.last_result.reason) == supervisor
    finally:
        sup.close()
    assert result.status is RunStatus.FAILED and result.verdict is Verdict.FAILED
    assert result.reason.startswith("log lost (No space left on device") and result.duration_s < PLANNED_S
    assert result.reason.endswith(f": rig {supervisor[0]} ({supervisor[1]})")


def test_on_failure_indicate_runs_on_to_the_end_and_the_test_still_fails(
    small_fs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    short = tmp_path / "short.toml"
    short.write_text(PROCEDURE.format(name="short", hold=8.0))  # ~3 MB of log: three times the disk
    overlay = tmp_path / "indicate.toml"
    overlay.write_text('[logging]\non_failure = "indicate"\n')
    code = main(["run", str(short), "--config", str(overlay), "--out", str(small_fs / "out"), "--quiet"])
    out = capsys.readouterr().out
    m = RESULT.search(out)
    assert code == EXIT_LOG and m, out
    assert m[4] == "rig completed (procedure completed)" and float(m[2]) >= 9.0 - 0.1  # ran on, unrecorded
    # (a lockstep simulator may finish before the writer meets the full disk: "(found as the log was closed)")
    with open_log(Path(m[5])) as log:
        assert log.status == "failed" and log.duration_s < 8.0


def test_a_campaign_on_a_full_disk_ends_with_a_log_error_not_a_traceback(
    small_fs: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    procedure(tmp_path, "a")
    procedure(tmp_path, "b")
    camp = tmp_path / "c.toml"
    camp.write_text('[campaign]\nname = "c"\n[[test]]\nprocedure = "a.toml"\n[[test]]\nprocedure = "b.toml"\n')
    out = small_fs / "out"
    code = main(["run", str(camp), "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == EXIT_LOG
    assert RESULT.search(captured.out) and "test 2/2" not in captured.out  # the campaign stops after a lost log
    assert not list(out.glob("*.tmp")) and not list(out.glob("02-*"))
    state = out / "c.campaign-state.json"
    saved = json.loads(state.read_text())["tests"]["a"]["status"] if state.exists() else None
    # the state is saved (there was room for it), or saving it failed with a message naming it
    assert saved == "failed" or f"rig: log error: {state}: cannot save the campaign state" in captured.err


def test_a_campaign_runs_again_a_completed_test_whose_log_is_damaged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Resuming skips a completed test only if its log checks: a damaged log is no record of it."""
    (tmp_path / "a.toml").write_text(PROCEDURE.format(name="a", hold=0.2))
    camp = tmp_path / "c.toml"
    camp.write_text('[campaign]\nname = "c"\n[[test]]\nprocedure = "a.toml"\n')
    out = tmp_path / "out"
    assert main(["run", str(camp), "--out", str(out), "--quiet"]) == 0
    log = out / "01-a.h5"
    raw = bytearray(log.read_bytes())
    at = raw.index(b"procedure completed")
    raw[at] ^= 1  # the reason of the final status, which only the metadata checksum guards
    log.write_bytes(bytes(raw))
    capsys.readouterr()
    assert main(["run", str(camp), "--out", str(out), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert f"its log {log} is not a complete record (the file is damaged: /status: checksum does not match" in text
    assert "test 1/1 a: OK" in text and "attempt2" in text
