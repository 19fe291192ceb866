"""Twin sweeps (sim_backend.twin.spec, .sweep, rig twin sweep): specs are checked before anything runs,
results are the report's figures per case and segment, a rerun resumes, and a Dask cluster gives
the local run's results."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rig.cli import EXIT_INVALID, EXIT_OK, main
from rig.errors import ConfigError
from rig.logs import open_log
from sim_backend.twin.spec import load_spec, parse_spec
from sim_backend.twin.sweep import run_sweep

PROCEDURE = """
[procedure]
name = "short-disturbance"
[[segment]]
kind = "hold"
duration_s = 0.2
[[segment]]
kind = "sine_disturbance"
name = "dist"
amplitude_m = 0.008
frequency_Hz = 4.0
cycles = 5
speed_compensation = true
"""

SPEC = """
[sweep]
name = "small"
procedures = ["short.toml"]
seed = 3
batch_cases = 2
logs = [1]
[[parameter]]
name = "bulk_modulus"
values = [0.9e9, 1.5e9]
[[parameter]]
name = "valve_flow_gain"
values = [0.8, 1.2]
relative = true
"""


@pytest.fixture
def spec_file(tmp_path: Path) -> Path:
    (tmp_path / "short.toml").write_text(PROCEDURE)
    p = tmp_path / "spec.toml"
    p.write_text(SPEC)
    return p


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("values = [0.9e9, 1.5e9]", None),
        ("values = [0.9e9, -1.0]", "hydraulics.bulk_modulus_Pa = -1.0"),
        ('values = "many"', "parameter[0].values = 'many'"),
    ],
)
def test_every_value_is_checked_before_anything_runs(spec_file: Path, change: str, message: str | None) -> None:
    text = SPEC.replace("values = [0.9e9, 1.5e9]", change)
    if message is None:
        assert parse_spec(text, str(spec_file), spec_file.parent).cases == 4
        return
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_spec(text, str(spec_file), spec_file.parent)


def test_spec_errors_name_file_key_and_value(spec_file: Path) -> None:
    bad = {
        '[sweep]\nname = "x"\nprocedures = ["short.toml"]\nmethod = "random"\n': "sweep.method = 'random'",
        '[sweep]\nprocedures = ["short.toml"]\n[[parameter]]\nname = "fixture_stiffness"\nvalues = [-1.0]\n': (
            "rig.fixture_stiffness_N_m = -1.0"
        ),
        '[sweep]\nprocedures = ["short.toml"]\n[[parameter]]\nname = "rig.mode"\nvalues = [1.0]\n': "not a number",
        '[sweep]\nprocedures = ["short.toml"]\nlogs = [9]\n': r"sweep.logs\[0\] = 9",
        '[sweep]\nprocedures = ["short.toml"]\nmethod = "monte_carlo"\ndraws = 5\n[[parameter]]\n'
        'name = "leakage"\ndistribution = "normal"\nmean = 1e-6\n': "parameter\\[0\\].std",
    }
    for text, message in bad.items():
        with pytest.raises(ConfigError, match=message):
            parse_spec(text, str(spec_file), spec_file.parent)


def test_monte_carlo_draws_follow_the_seed(spec_file: Path) -> None:
    text = (
        '[sweep]\nprocedures = ["short.toml"]\nmethod = "monte_carlo"\ndraws = 50\nseed = 9\n'
        '[[parameter]]\nname = "bulk_modulus"\ndistribution = "lognormal"\nmedian = 1.0\nsigma = 0.2\nrelative = true\n'
    )
    a = parse_spec(text, str(spec_file), spec_file.parent)
    b = parse_spec(text, str(spec_file), spec_file.parent)
    assert np.array_equal(a.sets, b.sets) and a.cases == 50
    assert np.median(a.sets[:, 0]) == pytest.approx(1.2e9, rel=0.15)
    assert len({a.case_seed(i) for i in range(50)}) == 50


def test_sweep_writes_figures_per_case_and_segment_and_resumes(spec_file: Path, tmp_path: Path) -> None:
    spec = load_spec(spec_file)
    out = tmp_path / "out"
    seen: list[tuple[int, int]] = []
    first = run_sweep(spec, out, workers=0, progress=lambda d, t: seen.append((d, t)))
    assert (first.cases, first.batches_run, first.tripped) == (4, 2, 0)
    assert seen[0] == (0, 4) and seen[-1] == (4, 4)
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 8 and list(df["case"]) == [0, 0, 1, 1, 2, 2, 3, 3]
    csv = pd.read_csv(out / "results.csv")
    assert list(csv.columns) == list(df.columns)
    num = df.select_dtypes("number").columns
    assert np.allclose(csv[num].to_numpy(float), df[num].to_numpy(float), rtol=1e-12, equal_nan=True)
    dist = df[df["segment_name"] == "dist"].set_index("case")
    # the figures the report gives, per case: a higher bulk modulus and more flow gain change them
    assert dist["residual_force_N"].notna().all() and (dist["residual_force_N"] > 0).all()
    assert dist["servovalve.rated_flow_m3_s"].iloc[1] > dist["servovalve.rated_flow_m3_s"].iloc[0]
    assert dist["residual_force_N"].nunique() == 4
    assert set(dist["oscillating"]) <= {0.0, 1.0} and (dist["force_error_hf_rms_N"] > 0).all()
    log = open_log(out / "logs" / "case-000001.h5")
    assert log.run_info.backend == "twin-batch" and log.status == "completed"
    assert [s.name for s in log.segments()] == ["hold 0.2 s", "dist"]
    assert log.run_info.parameters["hydraulics.bulk_modulus_Pa"] == 0.9e9
    again = run_sweep(spec, out, workers=0)
    assert (again.batches_run, again.batches_resumed) == (0, 2)
    assert pd.read_parquet(out / "results.parquet").equals(df)
    (spec_file.parent / "short.toml").write_text(PROCEDURE.replace("0.008", "0.009"))
    with pytest.raises(Exception, match="another sweep"):
        run_sweep(load_spec(spec_file), out, workers=0)


def test_a_dask_cluster_gives_the_local_results(spec_file: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    spec = load_spec(spec_file)
    local = run_sweep(spec, tmp_path / "local", workers=0)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        code = main(
            ["twin", "sweep", str(spec_file), "--out", str(tmp_path / "dask"), "--scheduler", address, "--quiet"]
        )
    assert code == EXIT_OK
    a = pd.read_parquet(local.results)
    b = pd.read_parquet(tmp_path / "dask" / "results.parquet")
    pd.testing.assert_frame_equal(a, b)


def test_cli_refuses_bad_input_with_exit_2(spec_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nprocedures = ["nowhere.toml"]\n')
    assert main(["twin", "sweep", str(bad), "--out", str(tmp_path / "o")]) == EXIT_INVALID
    assert "nowhere.toml" in capsys.readouterr().err
    assert main(["twin", "sweep", str(spec_file), "--scheduler", "udp://x", "--out", str(tmp_path / "p")]) == 2
