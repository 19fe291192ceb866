"""A backend that cannot be opened ends `rig run` with exit 5 and its reason, before any log is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.cli import EXIT_BACKEND, main

PROCEDURE = Path(__file__).resolve().parents[1] / "procedures" / "paper" / "fig08_ramp.toml"


@pytest.mark.parametrize("target", ["procedure", "campaign"])
def test_a_can_channel_that_cannot_open_is_exit_5_with_the_reason_and_no_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], target: str
) -> None:
    port = tmp_path / "no-such-adapter"  # an SLCAN adapter's serial port that is not there
    file = PROCEDURE if target == "procedure" else PROCEDURE.with_name("campaign.toml")
    out = tmp_path / "out"
    argv = ["run", str(file), "--backend", "can", "--can-interface", "slcan", "--can-channel", str(port)]
    code = main([*argv, "--out", str(out), "--quiet"])
    captured = capsys.readouterr()
    assert code == EXIT_BACKEND
    assert "backend 'can' cannot be opened" in captured.err
    assert str(port) in captured.err and "cannot open" in captured.err  # the driver's own reason
    assert "TRIPPED" not in captured.out and "ABORTED" not in captured.out  # no test was run
    assert not out.exists()  # no log, no campaign state, not even the directory
