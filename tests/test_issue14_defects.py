"""Reproducers of issue 14's smaller defects that were still open: each fails on the code before its fix."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from rig.cli import EXIT_ABORTED, EXIT_INVALID, main
from rig.logs import open_log

REPO = Path(__file__).resolve().parents[1]

ONE_SAMPLE_FAILS = '''"""A custom segment whose setpoints() fails when asked for one sample."""
import numpy as np


class Odd:
    name = "odd"
    kind = "custom"
    duration_s = 0.5
    speed_compensation = None

    def setpoints(self, t_s, start):
        t = np.asarray(t_s)
        if t.size == 1:
            raise ValueError("one sample")
        return np.zeros_like(t), np.zeros_like(t)


def procedure(config):
    yield Odd()
'''


def test_a_segment_failing_on_a_one_sample_call_is_refused_not_a_traceback(tmp_path, capsys):
    path = tmp_path / "odd.py"
    path.write_text(ONE_SAMPLE_FAILS)
    assert main(["check", str(path)]) == EXIT_INVALID
    err = capsys.readouterr().err
    assert f"{path}: segment[0] = 'odd': setpoints() raised ValueError: one sample" in err


def test_event_times_never_go_back_around_a_signal(tmp_path):
    proc_file = tmp_path / "long.toml"
    proc_file.write_text('[procedure]\nname = "long"\n[[segment]]\nkind = "hold"\nduration_s = 3600\n')
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", str(proc_file), "--backend", "sim", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    assert proc.stderr is not None
    for line in proc.stderr:  # the progress line of the running segment: no sleeps
        if "hold 3600" in line:
            proc.send_signal(signal.SIGTERM)
            break
    proc.communicate(timeout=120)
    assert proc.returncode == EXIT_ABORTED
    with open_log(out / "long.h5") as log:
        times = [e.time_s for e in log.events]
        kinds = [e.kind for e in log.events]
    assert "operator" in kinds
    assert all(b >= a for a, b in zip(times, times[1:], strict=False)), times
