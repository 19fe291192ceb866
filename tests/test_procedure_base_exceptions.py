"""SystemExit, KeyboardInterrupt and any BaseException in a user's procedure are that procedure's error.

`rig check` refuses it (exit 2, naming the file and line), `rig run` stops the rig safely, closes the
log as `error` and exits 2 with the message; the operator's own Ctrl-C during start-up ends `rig run`
with a message and exit 4, never a traceback (issue 14).
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import EXIT_ABORTED, EXIT_INVALID, main
from rig.logs import open_log

REPO = Path(__file__).resolve().parents[1]

EXITS_THEN_90_KN = '''"""Exits, then commands 90 kN: the check must not stop at the exit and call it fine."""
import sys
from rig.procedure.segments import Ramp


def procedure(config):
    yield Ramp(force_N=1000.0, duration_s=0.2)
    sys.exit()
    yield Ramp(force_N=90000.0, duration_s=1.0)
'''

RAISES = '''"""Raises {what} after its first segment."""
from rig.procedure.segments import Ramp


class Odd(BaseException):
    pass


def procedure(config):
    yield Ramp(force_N=1000.0, duration_s=0.2)
    raise {what}
'''

SEGMENT_EXITS = '''"""A custom segment whose setpoints() calls sys.exit()."""
import sys
from rig.procedure.segments import Ramp


class Exits:
    name = "exits"
    kind = "custom"
    duration_s = 0.5
    speed_compensation = None

    def setpoints(self, t_s, start):
        sys.exit(1)


def procedure(config):
    yield Ramp(force_N=1000.0, duration_s=0.2)
    yield Exits()
'''

AT_RUN_TIME = '''"""Raises SystemExit only on a measured result, so the dry run passes and the run meets it."""
from rig.procedure.segments import Hold, Ramp


def procedure(config):
    result = yield Ramp(force_N=2000.0, duration_s=0.2)
    if result.metrics:
        raise {what}
    yield Hold(duration_s=0.2)
'''


def _write(tmp: Path, name: str, text: str) -> Path:
    p = tmp / f"{name}.py"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("name", "text", "shown"),
    [
        ("exits", EXITS_THEN_90_KN, "line 8 = 'sys.exit()': the procedure raised: SystemExit"),
        ("interrupts", RAISES.format(what="KeyboardInterrupt"), "KeyboardInterrupt"),
        ("odd", RAISES.format(what="Odd()"), "Odd"),
        ("segment_exits", SEGMENT_EXITS, "setpoints() raised SystemExit"),
    ],
)
def test_rig_check_refuses_a_procedure_that_exits_or_interrupts(tmp_path, capsys, name, text, shown):
    path = _write(tmp_path, name, text)
    assert main(["check", str(path)]) == EXIT_INVALID
    err = capsys.readouterr().err
    assert err.startswith("rig: error: ") and str(path) in err and shown in err


@pytest.mark.parametrize("what", ["SystemExit(3)", "KeyboardInterrupt"])
def test_rig_run_ends_a_procedure_that_exits_as_its_error(tmp_path, capsys, what):
    path = _write(tmp_path, "late", AT_RUN_TIME.format(what=what))
    out = tmp_path / "out"
    assert main(["check", str(path)]) == 0  # the dry run has no measurements: it never gets there
    code = main(["run", str(path), "--backend", "sim", "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == EXIT_INVALID
    assert "test 1/1 late: ERROR" in captured.out and what.split("(")[0] in captured.out
    log = open_log(out / "late.h5")
    assert log.status == "error" and what.split("(")[0] in log.reason
    state = log.channels["state"].values
    assert state[-1] == 1  # ended ready: the safe stop ran and the tail recorded it


IMPORT_WAITS = '''"""Says it is loading, then takes its time (a slow import): Ctrl-C arrives during start-up."""
import sys
import time

print("LOADING", file=sys.stderr, flush=True)
time.sleep(60)


def procedure(config):
    return []
'''


def test_ctrl_c_during_start_up_exits_with_a_message_and_no_traceback(tmp_path):
    path = _write(tmp_path, "slow", IMPORT_WAITS)
    # As from a terminal: Ctrl-C raises KeyboardInterrupt (a test run in the background inherits SIGINT ignored)
    start = "import signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); from rig.cli import main"
    argv = ["run", str(path), "--backend", "sim", "--out", str(tmp_path / "out")]
    proc = subprocess.Popen(
        [sys.executable, "-c", f"{start}; sys.exit(main({argv!r}))"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    assert proc.stderr is not None
    for line in proc.stderr:  # blocks until the procedure is being loaded: no sleeps
        if "LOADING" in line:
            proc.send_signal(signal.SIGINT)
            break
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_ABORTED
    assert "rig: interrupted" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").glob("*.h5"))  # nothing ran


def test_a_signal_just_before_a_test_starts_still_stops_it(tmp_path):
    """Ctrl-C after the engine's look for interrupts but before the run starts: the stop it sent found
    the rig ready (nothing to stop); the test it then starts is stopped and ends aborted (exit 4), not
    as a procedure error (exit 2)."""
    from rig.backend import make_backend
    from rig.config import load_config
    from rig.procedure import Envelope, check, load
    from rig.session.engine import RunEngine
    from rig.session.jobs import jobs_for
    from rig.session.status import RunStatus
    from rig.supervisor import Supervisor

    proc = tmp_path / "long.toml"
    proc.write_text('[procedure]\nname = "long"\n[[segment]]\nkind = "hold"\nduration_s = 3600\n')
    config = load_config()
    target = load(proc, config)
    env = Envelope.from_config(config)
    jobs = jobs_for(target, check(target, config, env))
    sup = Supervisor(config, make_backend("sim", config))
    try:
        engine = RunEngine(sup, config, out_dir=tmp_path / "out", backend_name="sim", envelope=env)
        (tmp_path / "out").mkdir()
        engine.interrupt("SIGINT")  # the rig is ready: this stop finds no run
        result = engine.run_test(jobs[0])
    finally:
        sup.close()
    assert result.status is RunStatus.ABORTED and result.duration_s < 60.0


def test_ctrl_c_while_the_commands_load_exits_with_a_message(monkeypatch, capsys):
    """The subcommands' modules take a second to import (numpy, scipy): a Ctrl-C then is no traceback."""
    import rig.cli

    def interrupted(name: str, *args: object) -> object:
        raise KeyboardInterrupt  # what the default SIGINT handler raises in the middle of an import

    monkeypatch.setattr(rig.cli.importlib, "import_module", interrupted)
    assert main(["check", "anything.toml"]) == EXIT_ABORTED
    assert capsys.readouterr().err == "rig: interrupted\n"
