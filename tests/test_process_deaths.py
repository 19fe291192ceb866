"""Death on either side is safe: the loop's process, the recorder's and the front end killed with SIGKILL
mid-run (issue 12). Each test asserts what is detected and what the log says, never how fast."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from rig.config import RigConfig
from rig.errors import RigError
from rig.logs import open_log
from rig.procedure import Envelope, check, load
from rig.procedure.segments import Hold, Ramp
from rig.recorder.client import recorder_for
from rig.session.engine import RunEngine
from rig.session.jobs import jobs_for
from rig.session.status import RunStatus
from rig.supervisor import Supervisor
from rig.supervisor.lifecycle import State

REPO = Path(__file__).resolve().parents[1]
LONG = (
    '[procedure]\nname = "long"\n[[segment]]\nkind = "ramp"\nforce_N = 5000\nduration_s = 0.2\n'
    '[[segment]]\nkind = "hold"\nduration_s = 3600\n[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = 0.2\n'
)
WAIT_S = 60.0  # generous bounds for what must happen; no test asserts a time


def _until(what: str, cond, timeout_s: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.01)


def _start_test(cfg: RigConfig, tmp_path: Path, pacing: str = "paced"):
    sup = Supervisor(cfg, "sim", pacing=pacing, timing_limits="indicate")  # a busy machine is no fault here
    sup.open()
    engine = RunEngine(sup, cfg, out_dir=tmp_path, operator="t", backend_name="sim", source="test")
    (tmp_path / "long.toml").write_text(LONG)
    target = load(tmp_path / "long.toml", cfg)
    (job,) = jobs_for(target, check(target, cfg, Envelope.from_config(cfg)))
    out = tmp_path / "out"
    out.mkdir()
    engine.out_dir = out
    result: dict = {}

    def run() -> None:
        try:
            result["test"] = engine.run_test(job)
        except BaseException as exc:  # noqa: BLE001 - the test inspects it
            result["error"] = exc

    t = threading.Thread(target=run, daemon=True)
    t.start()
    _until("the run is in its hold", lambda: sup.state is State.RUNNING or not t.is_alive())
    _until("rows of the run reached the disk", lambda: _rows_on_disk(out / "long.h5") > 0 or not t.is_alive())
    assert t.is_alive(), (result, sup.last_result)
    return sup, t, result


def _rows_on_disk(path: Path) -> int:
    try:
        with open_log(path) as log:
            return int(log.channels["time"].values.shape[0])
    except (OSError, RigError):
        return 0


@pytest.mark.parametrize("pacing", ["paced", "lockstep"])
def test_a_killed_recorder_stops_the_rig_and_the_test_fails_with_the_log_kept(cfg, tmp_path, pacing):
    sup, t, result = _start_test(cfg, tmp_path, pacing)
    try:
        rec = recorder_for(sup)
        assert rec.pid != os.getpid()  # the recorder has a process of its own
        os.kill(rec.pid, signal.SIGKILL)
        t.join(WAIT_S)
        assert not t.is_alive()
        test = result["test"]
        assert test.status is RunStatus.FAILED
        assert "recorder" in test.reason and "log lost" in test.reason
        assert sup.state in (State.READY, State.TRIPPED, State.ESTOPPED)  # the loop stopped the rig
    finally:
        sup.close()
    log = open_log(tmp_path / "out" / "long.h5")
    assert not log.complete  # never called complete: its closing status was never written
    assert log.channels["time"].values.shape[0] > 0  # the rows up to the last flush are there


def test_a_killed_loop_is_detected_and_the_log_says_so(cfg, tmp_path):
    sup, t, result = _start_test(cfg, tmp_path)
    try:
        assert sup._proc is not None
        os.kill(sup._proc.pid, signal.SIGKILL)
        t.join(WAIT_S)
        assert not t.is_alive()
        test = result.get("test")
        assert test is not None, result
        assert test.status is RunStatus.ERROR
        assert "loop process ended" in test.reason
    finally:
        sup.close()
    log = open_log(tmp_path / "out" / "long.h5")
    assert log.status == "error" and "loop process ended" in log.reason
    assert log.channels["time"].values.shape[0] > 0


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def test_a_killed_front_end_leaves_the_rig_safe_and_the_log_closed_as_aborted(tmp_path):
    (tmp_path / "long.toml").write_text(LONG)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", str(tmp_path / "long.toml"), "--out", str(out)],
        cwd=REPO,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
        text=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    assert proc.stderr is not None
    for line in proc.stderr:  # blocks until the progress line is there
        if "segment 2/3 hold 3600 s" in line:
            break
    _until("the loop's process and the recorder's run", lambda: len(_children(proc.pid)) == 2)
    peers = _children(proc.pid)
    _until("rows of the run reached the disk", lambda: _rows_on_disk(out / "long.h5") > 0)
    proc.kill()
    proc.wait(WAIT_S)
    proc.stderr.close()
    _until("the loop and the recorder end on their own", lambda: not any(_alive(p) for p in peers))
    log = open_log(out / "long.h5")
    assert log.complete and log.status == "aborted"
    assert "front end is gone" in log.reason
    ch = log.channels
    assert ch["solenoid"].values[-1] == 0.0  # the loop de-energised the shutoff valve
    assert ch["force_command"].values[-1] == 0.0
    assert int(ch["state"].values[-1]) == State.READY.code


def test_a_run_the_loop_ended_keeps_its_own_result_whoever_sees_the_loop_go_first(cfg):
    """The loop stops the run safely and ends (as the front end's shutdown asks) while the front end's
    pump is stalled: the thread waiting for the run sees the process gone before the run's end was
    delivered. The run keeps the loop's own result, not "the loop process ended"."""
    sup = Supervisor(cfg, "sim", pacing="paced", timing_limits="indicate")
    sup.open()
    try:
        pending = sup.start_run([Ramp(force_N=5000.0, duration_s=0.2), Hold(duration_s=3600.0)], name="long")
        _until("the run is in its hold", lambda: sup.state is State.RUNNING)
        sup._pump_iteration = lambda: False  # type: ignore[method-assign]  # the pump thread stalls from here on
        sup._send("shutdown", {"source": "supervisor shutting down"})
        assert sup._proc is not None
        _until("the loop's process ended", lambda: sup._proc.poll() is not None)
        result = pending.wait()
        assert result.status == "stopped", (result.status, result.reason)
        assert "loop process ended" not in result.reason and "shutting down" in result.reason
    finally:
        sup.close()
