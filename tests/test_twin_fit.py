"""Replay and fit (sim_backend.twin.replay, .fit, rig twin fit): a log's commands through the twin give
back the log; twin parameters moved by up to 30 % are fitted back from a noisy log; a parameter its
test cannot show is reported as not identifiable, not given a number."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from rig.cli import EXIT_OK, main
from rig.config import load_config
from rig.errors import ConfigError, LogError
from sim_backend.twin.batch import fast
from sim_backend.twin.caselog import simulate_log
from sim_backend.twin.fit import fit_log
from sim_backend.twin.params import parameter, parameters, with_values
from sim_backend.twin.program import load_program
from sim_backend.twin.replay import read_commands, replay

IDENTIFICATION = Path(__file__).resolve().parents[1] / "procedures" / "identification"
SHORT = """
[procedure]
name = "replayed"
[[segment]]
kind = "ramp"
force_N = 3000.0
duration_s = 0.1
[[segment]]
kind = "sine_disturbance"
amplitude_m = 0.005
frequency_Hz = 5.0
cycles = 3
speed_compensation = false
"""


def test_replaying_a_supervisor_log_gives_back_its_measurements(tmp_path: Path) -> None:
    proc = tmp_path / "replayed.toml"
    proc.write_text(SHORT)
    assert main(["run", str(proc), "--out", str(tmp_path), "--quiet"]) == EXIT_OK
    log = tmp_path / "replayed.h5"
    cmds = read_commands(log)
    twin = replay(log, noise=True)  # the log's own configuration and seed: the same twin, the same run
    for name, got in (
        ("p1", twin.p1_Pa),
        ("p2", twin.p2_Pa),
        ("force", twin.force_N),
        ("velocity", twin.velocity_m_s),
        ("valve_command", twin.valve_command),
        ("position", twin.position_m),
    ):
        assert np.array_equal(got, cmds.measured[name]), name
    quiet = replay(log)  # without noise: close, not equal
    assert 0 < np.max(np.abs(quiet.force_N - cmds.measured["force"])) < 500.0


def test_a_log_that_starts_armed_cannot_be_replayed(tmp_path: Path, cfg) -> None:
    prog = load_program(IDENTIFICATION / "static.toml", cfg)
    path = simulate_log(tmp_path / "s.h5", prog, cfg, seed=1)
    cmds = read_commands(path)
    assert cmds.state[0] == 2.0  # arming
    import h5py

    with h5py.File(path, "r+") as f:  # pretend the log began after arming
        data = f["control/data"]
        from rig.channels import CONTROL_INDEX

        data[0, CONTROL_INDEX["state"]] = 4.0
    with pytest.raises(LogError, match="starts in state 'running'"):
        read_commands(path)


@pytest.fixture(scope="module")
def identification_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, object]:
    cfg = fast(load_config())
    names = parameters("bulk_modulus,valve_flow_gain,valve_bandwidth,leakage")
    moved = dict(zip(names, (1.3, 0.7, 1.2, 0.75), strict=True))
    truth = {p: p.value(cfg) * f for p, f in moved.items()}
    prog = load_program(IDENTIFICATION / "identification.toml", cfg)
    path = simulate_log(tmp_path_factory.mktemp("fit") / "identification.h5", prog, with_values(cfg, truth), seed=11)
    return path, truth, cfg


def test_parameters_moved_30_percent_are_fitted_back_within_3_percent(identification_log) -> None:
    path, truth, cfg = identification_log
    res = fit_log(path, [p.name for p in truth], config=cfg)
    for pf in res.fits:
        assert pf.identifiable, pf.note
        true = truth[pf.parameter]
        assert pf.value == pytest.approx(true, rel=0.03), pf.parameter.name
        lo, hi = pf.ci95
        assert lo < pf.value < hi
    for c in ("p1", "p2", "force"):  # the fitted twin is as far from the log as its noise allows
        assert res.residual_rms[c] < 0.3 * res.residual_rms_start[c]
        assert res.residual_rms[c] < 2.0 * res.noise[c]


def test_friction_from_a_test_that_never_moves_is_not_identifiable(
    tmp_path: Path, cfg, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = fast(cfg)
    prog = load_program(IDENTIFICATION / "static.toml", cfg)
    moved = with_values(cfg, {parameter("viscous_friction"): 2400.0, parameter("valve_flow_gain"): 8.7e-4})
    path = simulate_log(tmp_path / "static.h5", prog, moved, seed=4)
    overlay = tmp_path / "fitted.toml"
    code = main(["twin", "fit", str(path), "--params", "viscous_friction,valve_flow_gain", "--overlay", str(overlay)])
    out = capsys.readouterr().out
    assert code == EXIT_OK
    assert "viscous_friction     not identifiable from this log" in out
    data = tomllib.loads(overlay.read_text())
    assert data == {"servovalve": {"rated_flow_m3_s": pytest.approx(8.7e-4, rel=0.15)}}  # only the fitted key
    fitted = load_config([overlay])
    assert fitted.servovalve.rated_flow_m3_s == data["servovalve"]["rated_flow_m3_s"]
    assert fitted.actuator.viscous_friction_N_s_m == cfg.actuator.viscous_friction_N_s_m


def test_parameters_the_twin_lacks_or_that_are_not_numbers_are_refused() -> None:
    assert parameter("fixture_stiffness").path == "rig.fixture_stiffness_N_m"
    with pytest.raises(ConfigError, match="not a number"):
        parameter("rig.mode")
    with pytest.raises(ConfigError, match="has no key"):
        parameter("hydraulics.bulk")
    with pytest.raises(ConfigError, match="more than once"):
        parameters("bulk_modulus,hydraulics.bulk_modulus_Pa")


def test_a_decimated_log_is_replayed_on_the_control_grid(tmp_path: Path) -> None:
    proc = tmp_path / "decimated.toml"
    text = SHORT.replace('kind = "sine_disturbance"', 'kind = "sine_disturbance"\nacquisition_rate_Hz = 250.0')
    proc.write_text(text.replace('name = "replayed"', 'name = "decimated"'))
    assert main(["run", str(proc), "--out", str(tmp_path), "--quiet"]) == EXIT_OK
    cmds = read_commands(tmp_path / "decimated.h5")
    gaps = np.diff(cmds.rows)
    assert gaps.max() == 4 and gaps.min() == 1  # rows every 4 cycles in the sine, every cycle elsewhere
    assert cmds.cycles == cmds.rows[-1] + 1
    twin = replay(tmp_path / "decimated.h5", noise=True)
    assert twin.force_N.shape == cmds.measured["force"].shape
    # commands between rows are interpolated, so the twin follows the log closely, not exactly
    assert np.sqrt(np.mean((twin.force_N - cmds.measured["force"]) ** 2)) < 100.0
