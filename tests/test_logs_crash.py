"""Crash safety and live reading of HDF5 logs, with real processes.

A child process writes a deterministic signal and reports every flush on a pipe; the test
kills it with SIGKILL and checks that every row up to the last reported flush is there and
exact, that the log is marked incomplete, and that recovery gives a clean copy. A second
test reads a log from another process while this one writes it (SWMR). Synchronisation is by
pipes only; the timeouts are safety nets, never assertions.
"""

from __future__ import annotations

import inspect
import json
import os
import select
import signal
import subprocess
import sys
import threading
from pathlib import Path

import h5py
import numpy as np
import pytest

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.cli import EXIT_FAILED, EXIT_OK, main
from rig.logs import LoggingSettings, LogWriter, RunInfo, open_log, recover_log
from rig.stream import Event, SampleBlock

REPO = Path(__file__).resolve().parents[1]
NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
SAFETY_S = 60.0


def known_rows(start: int, n: int, width: int) -> np.ndarray:
    """Deterministic rows: time i/1000 s in column 0, i*100 + column elsewhere (exact in float64)."""
    i = np.arange(start, start + n, dtype=np.float64)
    rows = i[:, None] * 100.0 + np.arange(width)[None, :]
    rows[:, 0] = i / 1000.0
    return rows


SIGNAL_SRC = "import numpy as np\n" + inspect.getsource(known_rows)  # the same signal in the children

WRITER_CHILD = (
    SIGNAL_SRC
    + """
import sys, time
from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.logs import LoggingSettings, LogWriter, RunInfo
from rig.stream import Event, SampleBlock
NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
settings = LoggingSettings(flush_interval_s=0.02, poll_interval_s=0.005, chunk_rows=256)
info = RunInfo(test_name="killed mid-run", operator="pytest", backend="sim", seed=7, parameters={"n": 1})
w = LogWriter(sys.argv[1], info, channels=CONTROL_CHANNELS, truth_channels=TRUTH_CHANNELS, settings=settings,
              on_flush=lambda rows: print(f"flushed {rows}", flush=True))
w.start()
w.submit(Event(0.0, "state", "running", "run started", {"segment": 0}))
n = 0
while True:                     # runs until killed
    rows = known_rows(n, 37, NC)
    w.submit(SampleBlock(rows, -rows[:, :NT]))
    n += 37
    while w.queued > 64:        # back-pressure so nothing is dropped: the signal must be gap-free
        time.sleep(0.001)
    time.sleep(0.0005)
"""
)

READER_CHILD = (
    SIGNAL_SRC
    + """
import json, sys
import numpy as np
from rig.channels import CONTROL_CHANNELS
from rig.logs import open_log
NC = len(CONTROL_CHANNELS)
def report(log):
    got = np.column_stack([log.channels[c.name].values for c in CONTROL_CHANNELS])
    exact = bool(np.array_equal(got, known_rows(0, log.rows, NC)))
    print(json.dumps({"rows": log.rows, "swmr": log.swmr, "status": log.status, "complete": log.complete,
                      "exact": exact, "events": [e.message for e in log.events]}), flush=True)
log = open_log(sys.argv[1])
report(log)
for line in sys.stdin:
    cmd = line.strip()
    if cmd == "refresh":
        log.refresh()
    elif cmd == "reopen":
        log.close()
        log = open_log(sys.argv[1])
    else:
        break
    report(log)
log.close()
"""
)


def _readline(proc: subprocess.Popen[str]) -> str:
    ready, _, _ = select.select([proc.stdout], [], [], SAFETY_S)
    assert ready, "child process went silent"
    line = proc.stdout.readline()  # type: ignore[union-attr]
    assert line, f"child process ended early (exit {proc.wait()}): {proc.stderr.read()}"  # type: ignore[union-attr]
    return line


def _spawn(code: str, path: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", code, str(path)],
        cwd=REPO,
        text=True,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def _finish(proc: subprocess.Popen[str]) -> None:
    for pipe in (proc.stdin, proc.stdout, proc.stderr):
        if pipe:
            pipe.close()
    proc.wait(SAFETY_S)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_mid_run_keeps_every_flushed_row_and_recovers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "killed.h5"
    proc = _spawn(WRITER_CHILD, path)
    flushed, flushes = 0, 0
    try:
        while flushes < 4 or flushed < 3000:  # several flushes and chunks into the run
            flushed = int(_readline(proc).split()[1])
            flushes += 1
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(SAFETY_S) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
        _finish(proc)

    with open_log(path) as log:
        assert not log.complete and log.status == "running" and log.swmr
        assert "never closed" in log.incomplete_note
        n = log.rows
        assert n >= flushed  # nothing the writer had flushed is lost
        assert log.metadata["rows"] >= flushed  # the status table's counters were live too
        got = np.column_stack([log.channels[c.name].values for c in CONTROL_CHANNELS])
        np.testing.assert_array_equal(got, known_rows(0, n, NC))  # every row present is exact
        truth = np.column_stack([log.truth[c.name].values for c in TRUTH_CHANNELS])
        np.testing.assert_array_equal(truth, -known_rows(0, n, NC)[:, :NT])
        assert log.events[0].message == "run started" and log.events[0].data == {"segment": 0}
        info = log.run_info
    assert info.test_name == "killed mid-run" and info.seed == 7

    assert main(["log", "info", str(path)]) == EXIT_FAILED
    assert "INCOMPLETE" in capsys.readouterr().out

    result = recover_log(path)
    assert result.path == tmp_path / "killed.recovered.h5" and result.rows == n
    with h5py.File(result.path, "r") as f:  # a clean, closed file: plain h5py opens it, no SWMR, no h5clear
        assert f["status"][0]["status"].decode() == "incomplete (recovered)"
        assert f["control/data"].shape == (n, NC)
    with open_log(result.path) as copy:
        assert not copy.swmr and copy.recovered and not copy.complete
        assert copy.status == "incomplete (recovered)" and "killed.h5" in copy.reason
        np.testing.assert_array_equal(
            np.column_stack([copy.channels[c.name].values for c in CONTROL_CHANNELS]), known_rows(0, n, NC)
        )
        assert copy.truth["spool"].values.shape == (n,)
        assert [e.message for e in copy.events] == ["run started"]
        assert copy.run_info == info
        assert copy.metadata["original_status"] == "running"

    out = tmp_path / "via_cli.h5"
    assert main(["log", "recover", str(path), "--out", str(out)]) == EXIT_OK
    assert out.exists() and "rows" in capsys.readouterr().out


def test_second_process_reads_a_running_log_live(tmp_path: Path) -> None:
    path = tmp_path / "live.h5"
    flushed = threading.Condition()
    state = {"rows": 0}

    def on_flush(rows: int) -> None:
        with flushed:
            state["rows"] = rows
            flushed.notify_all()

    def wait_flushed(rows: int) -> None:
        with flushed:
            assert flushed.wait_for(lambda: state["rows"] >= rows, SAFETY_S), "writer never flushed"

    w = LogWriter(
        path,
        RunInfo(test_name="live"),
        settings=LoggingSettings(flush_interval_s=0.02, poll_interval_s=0.005, chunk_rows=128),
        on_flush=on_flush,
    )
    w.start()
    w.submit(SampleBlock(known_rows(0, 500, NC)))
    wait_flushed(500)
    reader = _spawn(READER_CHILD, path)
    try:
        first = json.loads(_readline(reader))
        assert first == {"rows": 500, "swmr": True, "status": "running", "complete": False, "exact": True, "events": []}
        w.submit(SampleBlock(known_rows(500, 700, NC)))
        w.submit(Event(1.1, "limit", "running", "force high"))
        wait_flushed(1200)
        reader.stdin.write("refresh\n")  # type: ignore[union-attr]
        reader.stdin.flush()  # type: ignore[union-attr]
        second = json.loads(_readline(reader))
        assert second["rows"] == 1200 and second["exact"] and second["events"] == ["force high"]
        w.close("completed", "end")  # the reader still has the file open
        reader.stdin.write("refresh\n")  # type: ignore[union-attr]
        reader.stdin.flush()  # type: ignore[union-attr]
        ended = json.loads(_readline(reader))  # the final status reaches a live reader too
        assert ended["status"] == "completed" and ended["complete"] and ended["rows"] == 1200
        reader.stdin.write("reopen\n")  # type: ignore[union-attr]
        reader.stdin.flush()  # type: ignore[union-attr]
        third = json.loads(_readline(reader))
        assert third["status"] == "completed" and third["complete"] and not third["swmr"]
        assert third["rows"] == 1200 and third["exact"]
        reader.stdin.write("quit\n")  # type: ignore[union-attr]
        reader.stdin.flush()  # type: ignore[union-attr]
        assert reader.wait(SAFETY_S) == 0
    finally:
        if reader.poll() is None:
            reader.kill()
        _finish(reader)
        w.close("aborted", "test did not finish")  # no-op when already closed
