"""`rig check`: prints the plan, or the refusal and exit status 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import EXIT_INVALID, EXIT_OK, main


def test_check_prints_the_campaign_plan(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", "procedures/paper/campaign.toml"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "campaign paper" in out.splitlines()[0]
    assert "disturbance-33000N-2Hz-comp-on" in out
    assert "estimated duration: 2 min 37 s in 11 test(s)" in out
    assert main(["check", "procedures/paper/campaign.toml", "--segments"]) == EXIT_OK
    out = capsys.readouterr().out
    assert "test 11 of 11: disturbance-33000N-2Hz-comp-on" in out
    assert "(a) compensation on" in out


def test_check_refuses_with_the_message_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[[segment]]\nkind = "ramp"\nforce_N = 80000\nduration_s = 2\n')
    assert main(["check", str(bad)]) == EXIT_INVALID
    err = capsys.readouterr().err
    assert err == (
        f"rig: error: {bad}: segment[0].force_N = 80000: force command reaches 80000 N: allowed "
        "|force| <= 78000 N (actuator.max_force_N)\n"
    )


def test_check_uses_the_given_config(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rig.config import default_config_text

    weak = tmp_path / "weak.toml"
    weak.write_text(default_config_text().replace("max_force_N = 78000.0", "max_force_N = 30000.0"))
    assert main(["check", "procedures/paper/fig13_33kN_0p5Hz.toml", "--config", str(weak)]) == EXIT_INVALID
    assert "allowed |force| <= 30000 N" in capsys.readouterr().err


def test_exit_status_from_a_real_process(tmp_path: Path) -> None:
    bad = tmp_path / "nan.toml"
    bad.write_text('[[segment]]\nkind = "hold"\nduration_s = nan\n')
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "check", str(bad)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"rig: error: {bad}: segment[0].duration_s = nan: expected a finite number (> 0 s)"
    assert proc.stdout == ""
