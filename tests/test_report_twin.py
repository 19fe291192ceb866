"""``rig report LOGS --twin OVERLAY.toml``: each test beside the twin's replay of its commands, with the
per-segment differences (issue 15, measured beside simulated)."""

from __future__ import annotations

import json
from pathlib import Path

from rig.cli import EXIT_INVALID, EXIT_OK, main

PROC = (
    '[procedure]\nname = "p"\n[[segment]]\nkind = "ramp"\nforce_N = 5000\nduration_s = 0.3\n'
    '[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.005\nfrequency_Hz = 2.0\ncycles = 3\n'
    '[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = 0.3\n'
)


def _force_rms(report: Path, segment: int) -> float:
    data = json.loads((report / "summary.json").read_text())
    (test,) = data["tests"]
    return next(s["force_N_rms"] for s in test["twin"]["segments"] if s["segment"] == segment)


def test_the_twin_with_the_logs_own_parameters_follows_it_and_a_softer_oil_does_not(tmp_path: Path) -> None:
    (tmp_path / "p.toml").write_text(PROC)
    runs = tmp_path / "runs"
    assert main(["run", str(tmp_path / "p.toml"), "--out", str(runs), "--quiet"]) == EXIT_OK
    same = tmp_path / "same.toml"
    same.write_text("[hydraulics]\nbulk_modulus_Pa = 1.2e9\n")  # the demonstrator's own value
    soft = tmp_path / "soft.toml"
    soft.write_text("[hydraulics]\nbulk_modulus_Pa = 0.6e9\n")
    for name, overlay in (("same", same), ("soft", soft)):
        assert main(["report", str(runs), "--out", str(tmp_path / name), "--twin", str(overlay), "-q"]) == EXIT_OK
    page = (tmp_path / "same" / "report.html").read_text()
    assert "Measured beside the twin" in page and (tmp_path / "same" / "figures" / "p-twin.png").is_file()
    matched, off = _force_rms(tmp_path / "same", 1), _force_rms(tmp_path / "soft", 1)
    assert matched < 100.0  # the transducers' noise: the replay itself is noise-free
    assert off > matched  # the disturbance segment shows the wrong oil


def test_a_bad_overlay_is_refused_before_anything_is_reported(tmp_path: Path) -> None:
    (tmp_path / "p.toml").write_text(PROC)
    runs = tmp_path / "runs"
    assert main(["run", str(tmp_path / "p.toml"), "--out", str(runs), "--quiet"]) == EXIT_OK
    bad = tmp_path / "bad.toml"
    bad.write_text("[hydraulics]\nbulk_modulus_Pa = -1\n")
    assert main(["report", str(runs), "--out", str(tmp_path / "rep"), "--twin", str(bad), "-q"]) == EXIT_INVALID
    assert not (tmp_path / "rep").exists()
