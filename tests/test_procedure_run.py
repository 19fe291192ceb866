"""`rig run` on the simulated rig: logs, results, exit status, Ctrl-C and campaign resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.backend import BACKENDS, Backend, BackendHealth, Command, Sample
from rig.cli import EXIT_ABORTED, EXIT_BACKEND, EXIT_FAILED, EXIT_INVALID, EXIT_OK, EXIT_TRIPPED, main
from rig.commands.progress_bar import Progress
from rig.config import default_config_text
from rig.errors import BackendError
from rig.logs import open_log

REPO = Path(__file__).resolve().parents[1]
SHORT = (
    '[procedure]\nname = "{name}"\n[[segment]]\nkind = "ramp"\nforce_N = 5000\nduration_s = 0.2\n'
    '[[segment]]\nkind = "hold"\nduration_s = {hold}\n[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = 0.2\n'
)


def short(tmp: Path, name: str, hold: float = 0.2, extra: str = "") -> Path:
    p = tmp / f"{name}.toml"
    p.write_text(SHORT.format(name=name, hold=hold) + extra)
    return p


def campaign(tmp: Path, *names: str) -> Path:
    p = tmp / "campaign.toml"
    p.write_text(
        '[campaign]\nname = "c"\noperator = "ana"\n' + "".join(f'[[test]]\nprocedure = "{n}.toml"\n' for n in names)
    )
    return p


def run_rig(*args: str) -> int:
    return main(["run", *args, "--quiet"])


def state_of(out: Path, name: str = "c") -> dict:
    return json.loads((out / f"{name}.campaign-state.json").read_text())["tests"]


def test_run_writes_one_log_with_the_result(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    proc = short(tmp_path, "p", extra='[[acceptance]]\nsegment = "hold 0.2 s"\nmax_residual_force_N = 5000\n')
    out = tmp_path / "out"
    assert run_rig(str(proc), "--out", str(out), "--operator", "bea") == EXIT_OK
    line = capsys.readouterr().out.strip()
    assert line.startswith("test 1/1 p: PASS in ") and line.endswith(f"; log {out / 'p.h5'}")
    assert "hold 0.2 s: |F - Fc|" in line and "<= 5000 N" in line
    log = open_log(out / "p.h5")
    assert (log.status, log.reason) == ("completed", "procedure completed")
    info = log.run_info
    assert (info.test_name, info.operator, info.backend, info.procedure_text) == ("p", "bea", "sim", proc.read_text())
    kinds = [e.kind for e in log.events]
    assert kinds.count("segment") == 3 and kinds[-1] == "result"
    assert log.events[-1].data["verdict"] == "PASS"
    assert log.channels["force_command"].values.max() == pytest.approx(5000.0)


def test_refused_file_moves_nothing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[segment]]\nkind = "ramp"\nforce_N = 90000\nduration_s = 1\n')
    out = tmp_path / "out"
    assert run_rig(str(bad), "--out", str(out)) == EXIT_INVALID
    assert "allowed |force| <= 78000 N" in capsys.readouterr().err
    assert not out.exists()


def test_failed_acceptance_exits_1_and_is_not_rerun(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short(tmp_path, "a")
    short(tmp_path, "b", extra="[[acceptance]]\nmax_residual_force_N = 0.001\n")
    out = tmp_path / "out"
    assert run_rig(str(campaign(tmp_path, "a", "b")), "--out", str(out)) == EXIT_FAILED
    text = capsys.readouterr().out
    assert "test 2/2 b: FAIL in" in text and "|F - Fc| =" in text and "> 0.001 N" in text
    assert "campaign c: 0 passed, 1 failed, 1 ran with no criteria, 0 skipped" in text  # OK is not passed
    assert state_of(out)["b"]["verdict"] == "fail"
    assert run_rig(str(tmp_path / "campaign.toml"), "--out", str(out)) == EXIT_FAILED  # the verdict stands
    text = capsys.readouterr().out
    assert "test 2/2 b: SKIPPED (completed in an earlier run: FAIL" in text


def test_trip_stops_the_campaign_with_exit_3(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "low_trip.toml"
    cfg.write_text(default_config_text().replace("abs_max = 76000.0", "abs_max = 3000.0"))
    short(tmp_path, "a")
    short(tmp_path, "b")
    out = tmp_path / "out"
    assert run_rig(str(campaign(tmp_path, "a", "b")), "--out", str(out), "--config", str(cfg)) == EXIT_TRIPPED
    text = capsys.readouterr().out
    assert "test 1/2 a: TRIPPED after" in text and "force_trip" in text
    assert "1 not run" in text
    log = open_log(out / "01-a.h5")
    assert log.status == "tripped"
    assert log.channels["solenoid"].values[-1] == 0.0
    assert state_of(out)["a"]["status"] == "tripped" and "b" not in state_of(out)


class FailingBackend(Backend):
    """A link that dies a few hundred cycles after arming (found by name in the loop's process, which
    may cycle for a while before the run: only armed cycles count)."""

    name = "failing"

    def __init__(self, config, **_: object) -> None:
        from sim_backend.backend import SimBackend

        self.sim = SimBackend(config)
        self.reads = 0
        self.armed = False

    def open(self) -> None:
        self.sim.open()

    def close(self) -> None:
        self.sim.close()

    def read(self) -> Sample:
        self.reads += self.armed
        if self.reads > 600:
            raise BackendError("failing backend: link lost (test)")
        return self.sim.read()

    def write(self, command: Command) -> None:
        self.sim.write(command)

    def arm(self) -> None:
        self.armed = True
        self.sim.arm()

    def disarm(self) -> None:
        self.sim.disarm()

    def health(self) -> BackendHealth:
        return BackendHealth(ok=self.reads <= 600)


def test_backend_error_exits_5_with_the_log_closed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(BACKENDS, "failing", f"{__name__}:FailingBackend")
    # the loop's process finds it as a site's own backend (rig.backend.ENV_BACKENDS)
    monkeypatch.setenv("RIG_BACKENDS", f"failing={__name__}:FailingBackend")
    here = str(Path(__file__).resolve().parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH", "")) if p))
    proc = short(tmp_path, "p", hold=5.0)
    out = tmp_path / "out"
    assert run_rig(str(proc), "--out", str(out), "--backend", "failing") == EXIT_BACKEND
    assert "link lost" in capsys.readouterr().out
    log = open_log(out / "p.h5")
    assert log.status == "tripped" and "link lost" in log.reason


def test_python_procedure_refused_at_run_time_stops_safely(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The dry run sees no measurements; at run time the generator asks for 90 kN: refused, stopped safely."""
    p = tmp_path / "greedy.py"
    p.write_text(
        "from rig.procedure import Hold, Ramp\n"
        "def procedure(config):\n"
        "    r = yield Ramp(force_N=2000.0, duration_s=0.2)\n"
        "    if r is not None and r.metrics.get('cycles', 0) > 0:\n"
        "        yield Ramp(force_N=90000.0, duration_s=1.0)\n"
        "    yield Hold(duration_s=0.2)\n"
    )
    out = tmp_path / "out"
    assert run_rig(str(p), "--out", str(out)) == EXIT_INVALID
    line = capsys.readouterr().out
    assert "test 1/1 greedy: ERROR after" in line
    assert "segment[1].force_N = 90000.0: force command reaches 90000 N" in line
    log = open_log(out / "greedy.h5")
    assert log.status == "error"
    assert log.channels["force_command"].values.max() <= 2000.0 + 1e-9
    assert log.channels["solenoid"].values[-1] == 0.0


def test_acquisition_rate_decimates_the_segment(tmp_path: Path) -> None:
    p = tmp_path / "slow.toml"
    p.write_text(
        '[[segment]]\nkind = "hold"\nduration_s = 0.5\nacquisition_rate_Hz = 100\n'
        '[[segment]]\nkind = "hold"\nduration_s = 0.1\n'
    )
    out = tmp_path / "out"
    assert run_rig(str(p), "--out", str(out)) == EXIT_OK
    log = open_log(out / "slow.h5")
    t = log.channels["time"].values
    starts = [e.time_s for e in log.events if e.kind == "segment"]
    first = t[(t >= starts[0]) & (t < starts[1])]
    second = t[(t >= starts[1]) & (t < starts[1] + 0.1)]
    np.testing.assert_allclose(np.diff(first), 0.01, atol=1e-9)
    assert len(first) == 50
    np.testing.assert_allclose(np.diff(second), 0.001, atol=1e-9)


# --- Ctrl-C and resume, on a real process ---------------------------------------------------------


def start_rig(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", *args],
        cwd=REPO,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def interrupt_when(proc: subprocess.Popen[str], marker: str, sig: int = signal.SIGINT) -> tuple[str, str]:
    """Wait for ``marker`` on stderr (a progress line), send ``sig``, and collect the output."""
    assert proc.stderr is not None and proc.stdout is not None
    seen: list[str] = []
    for line in proc.stderr:  # blocks until the line is there: no sleeps
        seen.append(line)
        if marker in line:
            proc.send_signal(sig)
            break
    else:
        raise AssertionError("never saw " + marker + ": " + "".join(seen))
    out, err = proc.communicate(timeout=120)
    return out, "".join(seen) + err


def test_ctrl_c_stops_safely_and_closes_the_log_as_aborted(tmp_path: Path) -> None:
    proc_file = short(tmp_path, "long", hold=3600.0)
    out = tmp_path / "out"
    proc = start_rig(str(proc_file), "--out", str(out))
    stdout, stderr = interrupt_when(proc, "segment 2/3 hold 3600 s")
    assert proc.returncode == EXIT_ABORTED, stderr
    assert "test 1/1 long: ABORTED after" in stdout and "SIGINT (Ctrl-C): stopped safely" in stdout
    log = open_log(out / "long.h5")
    assert log.status == "aborted" and log.reason.startswith("SIGINT (Ctrl-C): stopped safely")
    events = [(e.kind, e.message) for e in log.events]
    # the loop records who asked, in order: the request, then the transition it caused
    i_req = events.index(("operator", "SIGINT in rig run stop"))
    i_stop = events.index(("state", "running -> stopping: stop by SIGINT in rig run"))
    assert i_req < i_stop
    after = [m for _, m in events[i_stop:]]
    assert any(m.startswith("SIGINT received: safe stop requested") for _, m in events)
    assert "shutoff valve de-energised" in after
    assert any(m.startswith("stopping -> ready: de-energised: bypass open") for m in after)
    ch = log.channels
    states = ch["state"].values
    stopping = states == 6
    fc = ch["force_command"].values[stopping]
    assert fc[0] > 4000.0 and fc[-1] == 0.0 and np.all(np.diff(fc) <= 0)  # ramped down, not dropped
    # the safe state at the end of the log: ready, force zero, solenoid off, bypass open
    assert (states[-1], ch["force_command"].values[-1], ch["solenoid"].values[-1], ch["bypass_open"].values[-1]) == (
        1.0,
        0.0,
        0.0,
        1.0,
    )


def test_interrupted_campaign_resumes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short(tmp_path, "a")
    short(tmp_path, "b", hold=3600.0)
    short(tmp_path, "c")
    camp = campaign(tmp_path, "a", "b", "c")
    out = tmp_path / "out"
    proc = start_rig(str(camp), "--out", str(out))
    stdout, stderr = interrupt_when(proc, "[test 2/3] b: segment 2/3")
    assert proc.returncode == EXIT_ABORTED, stderr
    assert "test 1/3 a: OK" in stdout and "test 2/3 b: ABORTED" in stdout and "1 not run" in stdout
    st = state_of(out)
    assert (st["a"]["status"], st["b"]["status"]) == ("completed", "aborted") and "c" not in st
    assert open_log(out / "02-b.h5").status == "aborted"

    short(tmp_path, "b", hold=0.2)  # shorten the interrupted test so the rerun is quick
    assert run_rig(str(camp), "--out", str(out)) == EXIT_OK
    text = capsys.readouterr().out
    assert "test 1/3 a: SKIPPED (completed in an earlier run: OK" in text
    assert "test 2/3 b: OK" in text and f"log {out / '02-b-attempt2.h5'}" in text
    assert "test 3/3 c: OK" in text
    st = state_of(out)
    assert st["b"]["attempts"] == 2 and st["b"]["logs"] == [str(out / "02-b.h5"), str(out / "02-b-attempt2.h5")]
    assert all(st[n]["status"] == "completed" for n in "abc")
    assert open_log(out / "02-b.h5").status == "aborted"  # the first attempt's log is kept


def test_killed_run_is_rerun_and_changed_procedure_too(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    short(tmp_path, "a")
    short(tmp_path, "b", hold=3600.0)
    camp = campaign(tmp_path, "a", "b")
    out = tmp_path / "out"
    proc = start_rig(str(camp), "--out", str(out))
    interrupt_when(proc, "[test 2/2] b: segment 2/3", signal.SIGKILL)  # no chance to clean up
    assert state_of(out)["b"]["status"] == "running"
    short(tmp_path, "b", hold=0.2)
    short(tmp_path, "a", hold=0.3)  # a changed since it completed
    assert run_rig(str(camp), "--out", str(out)) == EXIT_OK
    text = capsys.readouterr().out
    assert "test 1/2 a: its procedure changed since it completed: running it again" in text
    assert "test 2/2 b: OK" in text
    assert state_of(out)["a"]["attempts"] == 2


@pytest.mark.slow
def test_paper_campaign_runs_on_the_sim(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The README's demo: the paper's campaign on the simulated rig, every test completed."""
    out = tmp_path / "paper"
    code = run_rig(str(REPO / "procedures/paper/campaign.toml"), "--out", str(out))
    text = capsys.readouterr().out
    assert code == EXIT_OK, text
    import re

    m = re.search(r"campaign paper: (\d+) passed, 0 failed, (\d+) ran with no criteria, 0 skipped", text)
    assert m is not None, text
    assert int(m.group(1)) == sum("PASS in" in line for line in text.splitlines()) >= 5  # those with criteria
    assert int(m.group(1)) + int(m.group(2)) == 11
    assert len(list(out.glob("*.h5"))) == 11


def test_progress_lines_and_bar() -> None:
    import io

    buf = io.StringIO()
    p = Progress(2, [10.0, 0.0], out=buf, tty=False)
    p.test_started(1, "a", 5.0, 2)
    p.segment_started(0, "ramp", 0.0)
    assert buf.getvalue() == "[test 1/2] a: segment 1/2 ramp; about 15 s left\n"
    tty = io.StringIO()
    p = Progress(1, [0.0], out=tty, tty=True)
    p.test_started(1, "a", 4.0, 1)
    p.segment_started(0, "hold", 0.0)
    p.update(2.0)
    p.message("done")
    text = tty.getvalue()
    assert text.startswith("\r[test 1/1] a | segment 1/1 hold | [") and "\r\x1b[Kdone\n" in text
