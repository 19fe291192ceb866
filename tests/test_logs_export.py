"""rig log export: each format read back with its own library equals the log's rows for the segment,
time range and decimation asked; the segment column; `| head`; unwritable outputs; damaged events."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from asammdf import MDF
from scipy.io import loadmat
from test_logs_segments import RATE_HZ, ROWS, SEGMENT_ROWS, expected_codes, write_segmented_log

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS, Channel
from rig.cli import EXIT_INVALID, EXIT_LOG, EXIT_OK, main
from rig.logs import LogWriter, RunInfo, open_log
from rig.logs import format as fmt
from rig.stream import SampleBlock

REPO = Path(__file__).resolve().parents[1]
NAMES = [c.name for c in CONTROL_CHANNELS]
UNITS = {c.name: c.unit for c in CONTROL_CHANNELS}
DESCRIPTIONS = {c.name: c.description for c in CONTROL_CHANNELS}


@pytest.fixture(scope="module")
def seglog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_segmented_log(tmp_path_factory.mktemp("export") / "segmented.h5")


def h5_rows(path: Path, group: str = "control") -> np.ndarray:
    """The log's rows with plain h5py: what every export must reproduce."""
    with h5py.File(path, "r") as f:
        return f[f"{group}/data"][()]


# (CLI arguments, the rows they select, by row number)
SELECTIONS = {
    "segment by index": (["--segment", "1"], np.arange(*SEGMENT_ROWS[1])),
    "segment by name, decimated": (["--segment", "sine 5 Hz", "--decimate", "7"], np.arange(*SEGMENT_ROWS[2])[::7]),
    "time range": (["--from", "0.2", "--to", "0.45"], np.arange(200, 450)),
    "range within a segment": (["--segment", "2", "--from", "0.55", "--to", "0.7"], np.arange(600, 700)),
    "all, decimated": (["--decimate", "10"], np.arange(ROWS)[::10]),
}


def read_back(fmt_name: str, path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Columns and units of an export, read with the format's own library only."""
    if fmt_name == "csv":
        df = pd.read_csv(path)
        cols = {h.split(" [")[0]: df[h].to_numpy() for h in df.columns}
        return cols, {h.split(" [")[0]: h.split(" [")[1].rstrip("]") for h in df.columns}
    if fmt_name == "parquet":
        table = pq.read_table(path)
        units = {f.name: f.metadata[b"unit"].decode() for f in table.schema}
        return {n: table.column(n).to_numpy() for n in table.column_names}, units
    if fmt_name == "mat":
        m = loadmat(path, squeeze_me=True, simplify_cells=True)
        cols = {m["rig"]["channel_names"][k]: np.atleast_1d(m[k]) for k in m["rig"]["channel_names"]}
        return cols, {m["rig"]["channel_names"][k]: u for k, u in m["rig"]["units"].items()}
    with MDF(path) as mdf:
        cols, units = {}, {}
        for ch in mdf.groups[0].channels:  # the first is the master: time
            sig = mdf.get(ch.name)
            cols[ch.name], units[ch.name] = sig.samples, sig.unit
            assert sig.comment == DESCRIPTIONS.get(ch.name, sig.comment)
            np.testing.assert_array_equal(sig.timestamps, cols["time"])
        return cols, units


@pytest.mark.parametrize("fmt_name", ["csv", "parquet", "mat", "mdf4"])
@pytest.mark.parametrize("what", list(SELECTIONS))
def test_each_format_reads_back_as_the_logs_rows(tmp_path: Path, seglog: Path, fmt_name: str, what: str) -> None:
    args, rows = SELECTIONS[what]
    out = tmp_path / f"out.{fmt_name}"
    digits = ["--digits", "17"] if fmt_name == "csv" else []
    assert main(["log", "export", str(seglog), "--format", fmt_name, "--out", str(out), *args, *digits]) == EXIT_OK
    cols, units = read_back(fmt_name, out)
    want = h5_rows(seglog)[rows]
    assert list(cols)[:3] == ["time", "segment", "seq"]
    assert set(cols) == {"segment", *NAMES}
    for i, name in enumerate(NAMES):
        np.testing.assert_array_equal(cols[name], want[:, i], err_msg=f"{fmt_name} {what}: {name}")
        assert units[name] == UNITS[name]
    np.testing.assert_array_equal(cols["segment"], expected_codes()[rows])
    assert not out.with_name(out.name + ".partial").exists()


def test_csv_floats_have_nine_significant_digits_by_default(tmp_path: Path) -> None:
    log = tmp_path / "noisy.h5"
    rng = np.random.default_rng(7)
    rows = np.column_stack([np.arange(500) / RATE_HZ, rng.normal(0.0, 1.0, (500, 3)) * [1e5, 1.0, 3e-6]])
    channels = (*CONTROL_CHANNELS[:1], Channel("p1", "Pa", "a"), Channel("V_I", "1", "b"), Channel("x", "m", "c"))
    with LogWriter(log, RunInfo(test_name="noisy"), channels=channels) as w:
        w.start()
        w.submit(SampleBlock(rows))
    out = tmp_path / "noisy.csv"
    assert main(["log", "export", str(log), "--out", str(out)]) == EXIT_OK
    lines = out.read_text().splitlines()
    assert lines[0] == "time [s],segment [1],p1 [Pa],V_I [1],x [m]"
    assert lines[1].startswith("0,-1,") and lines[124].startswith("0.123,-1,")  # whole numbers print whole
    values = [v for line in lines[1:] for v in line.split(",")[2:]]
    mantissas = [v.lstrip("-").split("e")[0].replace(".", "").lstrip("0") for v in values]
    assert max(len(m) for m in mantissas) == 9  # not 17 digits of noise
    got = pd.read_csv(out).to_numpy()[:, 2:]
    np.testing.assert_allclose(got, rows[:, 1:], rtol=5e-9, atol=0)  # %.9g rounds to within half a unit
    assert np.any(got != rows[:, 1:])
    assert main(["log", "export", str(log), "--out", str(out), "--digits", "17"]) == EXIT_OK
    np.testing.assert_array_equal(pd.read_csv(out).to_numpy()[:, 2:], rows[:, 1:])  # 17 digits: exact


def test_parquet_and_mdf4_carry_provenance_and_the_segment_table(tmp_path: Path, seglog: Path) -> None:
    pq_path, mf_path, mat_path = tmp_path / "a.parquet", tmp_path / "a.mf4", tmp_path / "a.mat"
    for p in (pq_path, mf_path, mat_path):
        assert main(["log", "export", str(seglog), "--out", str(p), "--segment", "2"]) == EXIT_OK  # format by suffix
    meta = json.loads(pq.read_schema(pq_path).metadata[b"rig.provenance"])
    assert meta["source_log"] == str(seglog) and meta["test_name"] == "segmented" and meta["operator"] == "ana"
    assert meta["selection"]["segment"] == 2 and meta["rate_Hz"] == RATE_HZ
    assert [s["name"] for s in meta["segments"]] == ["hold before", "ramp to 5 kN", "sine 5 Hz"]
    assert meta["segments"][2]["parameters"]["frequency_Hz"] == 5.0
    assert pq.read_schema(pq_path).field("force").metadata[b"description"] == DESCRIPTIONS["force"].encode()
    with MDF(mf_path) as mdf:
        assert len(mdf.groups) == 1 and mdf.header.subject == "segmented" and mdf.header.author == "ana"
        segs = json.loads(bytes(mdf.extract_attachment(0)[0]))
        assert [s["index"] for s in segs] == [0, 1, 2] and segs[1]["t_start_s"] == 0.35
        assert "source_log" in mdf.header.comment
    m = loadmat(mat_path, squeeze_me=True, simplify_cells=True)
    assert list(m["rig"]["segments"]["name"]) == ["hold before", "ramp to 5 kN", "sine 5 Hz"]
    np.testing.assert_array_equal(m["rig"]["segments"]["t_start_s"], [0.1, 0.35, 0.6])
    assert json.loads(m["rig"]["segments"]["parameters_json"][1])["force_N"] == 5000.0
    assert m["rig"]["test_name"] == "segmented" and m["rig"]["descriptions"]["V_I"] == DESCRIPTIONS["V_I"]


def test_truth_channels_export_with_the_control_time(tmp_path: Path, seglog: Path) -> None:
    out = tmp_path / "truth.parquet"
    assert main(["log", "export", str(seglog), "--truth", "--out", str(out), "--segment", "0"]) == EXIT_OK
    t = pq.read_table(out)
    assert t.column_names == ["time", "segment", *[c.name for c in TRUTH_CHANNELS]]
    rows = np.arange(*SEGMENT_ROWS[0])
    np.testing.assert_array_equal(t.column("spool").to_numpy(), h5_rows(seglog, "truth")[rows, 7])
    np.testing.assert_array_equal(t.column("time").to_numpy(), rows / RATE_HZ)


def test_out_directory_takes_the_logs_name(tmp_path: Path, seglog: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["log", "export", str(seglog), "--format", "mat", "--out", str(tmp_path)]) == EXIT_OK
    assert (tmp_path / "segmented.mat").is_file()
    assert f"{tmp_path / 'segmented.mat'}: {ROWS} rows x {len(NAMES) + 1} columns (mat)" in capsys.readouterr().out


def test_head_closing_the_pipe_ends_the_export_quietly(tmp_path: Path) -> None:
    """Real processes and a real pipe: the export outlives head and meets a closed pipe, without a traceback."""
    log = write_segmented_log(tmp_path / "long.h5", rows=20000, block=1000)  # about 4 MB of CSV: > a pipe buffer
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    export = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "log", "export", str(log), "--out", "-"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    head = subprocess.Popen(["head", "-n", "3"], stdin=export.stdout, stdout=subprocess.PIPE)
    assert export.stdout is not None and export.stderr is not None
    export.stdout.close()  # head holds the only read end: when it exits the pipe is closed
    shown, _ = head.communicate(timeout=120)
    with export.stderr:
        err = export.stderr.read().decode()
    assert export.wait(timeout=120) == EXIT_OK, err
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err
    lines = shown.decode().splitlines()
    assert len(lines) == 3 and lines[0].startswith("time [s],segment [1],seq [1]")


def test_stdout_is_for_csv_only(seglog: Path, capsys: pytest.CaptureFixture) -> None:
    for f in ("parquet", "mat", "mdf4"):
        assert main(["log", "export", str(seglog), "--format", f, "--out", "-"]) == EXIT_INVALID
        assert "binary format" in capsys.readouterr().err
    assert main(["log", "export", str(seglog), "--out", "-", "--segment", "1", "--channels", "force"]) == EXIT_OK
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "time [s],segment [1],force [N]" and len(lines) == 1 + 250
    assert lines[1] == "0.35,1,35003"


@pytest.fixture
def read_only_dir(tmp_path: Path) -> Path:
    """A directory this process cannot create files in (root writes through mode bits: use sysfs then)."""
    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    for candidate in (d, Path("/sys")):
        probe = candidate / "probe.tmp"
        try:
            probe.write_bytes(b"")
        except OSError:
            return candidate
        probe.unlink()
    pytest.skip("no read-only directory available to this user")


def incomplete_copy(src: Path, dst: Path) -> Path:
    """A copy of a log whose status says its writer never closed it (what recover works on)."""
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        f[fmt.STATUS][0:1] = fmt.status_record(status=fmt.STATUS_RUNNING)
    return dst


@pytest.mark.parametrize("command", ["export", "recover"])
def test_unwritable_outputs_are_log_errors_without_a_traceback(
    tmp_path: Path, seglog: Path, read_only_dir: Path, command: str, capsys: pytest.CaptureFixture
) -> None:
    log = incomplete_copy(seglog, tmp_path / "open.h5") if command == "recover" else seglog
    for out, why in (
        (read_only_dir / "x.out", ("read-only", "Permission denied", "permission denied")),
        (log / "x.out", ("is not a directory",)),
        (tmp_path / "missing" / "x.out", ("does not exist",)),
    ):
        assert main(["log", command, str(log), "--out", str(out)]) == EXIT_LOG
        err = capsys.readouterr().err
        assert err.startswith("rig: log error: ") and str(out) in err and any(w in err for w in why), err
        assert not out.exists() and not Path(str(out) + ".partial").exists()


def test_the_log_itself_is_never_the_output(tmp_path: Path, seglog: Path, capsys: pytest.CaptureFixture) -> None:
    copy = tmp_path / "copy.h5"
    copy.write_bytes(seglog.read_bytes())
    assert main(["log", "export", str(copy), "--format", "csv", "--out", str(copy)]) == EXIT_LOG
    assert "is the log itself" in capsys.readouterr().err
    assert h5py.is_hdf5(copy)


def test_invalid_selections_exit_2_and_unknown_names_exit_6(seglog: Path, capsys: pytest.CaptureFixture) -> None:
    base = ["log", "export", str(seglog), "--out", "-"]
    assert main([*base, "--from", "0.5", "--to", "0.2"]) == EXIT_INVALID
    assert "empty time range" in capsys.readouterr().err
    assert main([*base, "--from", "30"]) == EXIT_INVALID
    assert "no rows in the selection" in capsys.readouterr().err
    for bad in (["--decimate", "0"], ["--decimate", "x"], ["--digits", "18"], ["--from", "nan"], ["--format", "xls"]):
        with pytest.raises(SystemExit) as exc:
            main([*base, *bad])
        assert exc.value.code == EXIT_INVALID
    capsys.readouterr()
    assert main([*base, "--segment", "9"]) == EXIT_LOG
    assert "no segment 9 in this log (segments: 0 'hold before'" in capsys.readouterr().err
    assert main([*base, "--channels", "time,forse"]) == EXIT_LOG
    assert "no channel(s) forse" in capsys.readouterr().err


def test_decimating_below_twice_the_commanded_frequency_warns(seglog: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["log", "export", str(seglog), "--out", "-", "--segment", "2", "--decimate", "150"]) == EXIT_OK
    err = capsys.readouterr().err
    assert "decimated rate 6.66667 Hz is below twice the 5 Hz that segment 2 (sine 5 Hz) commands" in err
    assert main(["log", "export", str(seglog), "--out", "-", "--segment", "2", "--decimate", "50"]) == EXIT_OK
    assert "warning" not in capsys.readouterr().err


def damage_events(path: Path) -> None:
    with h5py.File(path, "r") as f:
        info = f[fmt.EVENTS].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\x00" * info.size)


def test_a_log_with_damaged_events_still_exports_its_rows(
    tmp_path: Path, seglog: Path, capsys: pytest.CaptureFixture
) -> None:
    log = tmp_path / "no_events.h5"
    log.write_bytes(seglog.read_bytes())
    damage_events(log)
    out = tmp_path / "rows.parquet"
    assert main(["log", "export", str(log), "--out", str(out), "--from", "0.3", "--to", "0.4"]) == EXIT_OK
    err = capsys.readouterr().err
    assert "warning: events unreadable" in err and "segment -1 throughout" in err
    t = pq.read_table(out)
    np.testing.assert_array_equal(t.column("force").to_numpy(), h5_rows(seglog)[300:400, 3])
    assert set(t.column("segment").to_numpy().tolist()) == {-1}
    assert main(["log", "export", str(log), "--out", str(out), "--segment", "1"]) == EXIT_LOG
    err = capsys.readouterr().err
    assert "cannot read /events" in err and "segment 1 cannot be exported" in err


def test_an_incomplete_log_exports_what_it_holds_and_says_so(
    tmp_path: Path, seglog: Path, capsys: pytest.CaptureFixture
) -> None:
    log = incomplete_copy(seglog, tmp_path / "open.h5")
    out = tmp_path / "open.mf4"
    assert main(["log", "export", str(log), "--out", str(out)]) == EXIT_OK
    assert "incomplete log (running)" in capsys.readouterr().err
    with MDF(out) as mdf:
        assert len(mdf.get("force").samples) == ROWS


def test_a_real_supervisor_run_exports_each_segment(tmp_path: Path) -> None:
    """A short run of the simulated rig: every segment's export holds its planned duration of rows."""
    proc = tmp_path / "seg.toml"
    proc.write_text(
        '[procedure]\nname = "seg"\n[[segment]]\nkind = "ramp"\nforce_N = 5000\nduration_s = 0.2\n'
        '[[segment]]\nkind = "hold"\nduration_s = 0.3\n'
        '[[segment]]\nkind = "sine_force"\nname = "sine"\namplitude_N = 2000\nfrequency_Hz = 5\ncycles = 2\n'
    )
    assert main(["run", str(proc), "--backend", "sim", "--out", str(tmp_path / "runs"), "--quiet"]) == EXIT_OK
    log = tmp_path / "runs" / "seg.h5"
    planned = {0: 0.2, 1: 0.3, 2: 0.4}
    for index, duration in planned.items():
        out = tmp_path / f"seg{index}.mf4"
        assert main(["log", "export", str(log), "--segment", str(index), "--out", str(out)]) == EXIT_OK
        with MDF(out) as mdf:
            seg = mdf.get("segment").samples
            fc = mdf.get("force_command").samples
        assert len(seg) == round(duration * RATE_HZ) and set(seg.tolist()) == {index}
        with open_log(log) as lg:  # the supervisor counted the segment's cycles: one row each
            assert lg.segment(index).results["cycles"] == len(seg) and lg.segment(index).ended_by == "segment_end"
        if index == 1:  # the hold after the ramp holds the ramp's end
            np.testing.assert_array_equal(fc, 5000.0)
    out = tmp_path / "sine.parquet"
    assert main(["log", "export", str(log), "--segment", "sine", "--out", str(out)]) == EXIT_OK
    sine = pd.read_parquet(out)
    with open_log(log) as lg:  # the rows from the segment's event to the run leaving 'running', by numpy
        start = next(e.time_s for e in lg.events if e.kind == "segment" and e.data["name"] == "sine")
        stop = next(e.time_s for e in lg.events if e.kind == "state" and e.data.get("from") == "running")
        t, fc = lg.channels["time"].values, lg.channels["force_command"].values
    rows = np.flatnonzero((t > start - 0.5e-3) & (t < stop - 0.5e-3))
    np.testing.assert_array_equal(sine["time"].to_numpy(), t[rows])
    np.testing.assert_array_equal(sine["force_command"].to_numpy(), fc[rows])
    assert 3000.0 - 1e-6 <= sine["force_command"].min() < 5000.0 < sine["force_command"].max() <= 7000.0 + 1e-6


@pytest.mark.skipif(shutil.which("octave-cli") is None, reason="GNU Octave (a MATLAB load stand-in) not installed")
def test_mat_loads_in_octave_as_matlab_would(tmp_path: Path, seglog: Path) -> None:
    """MATLAB's load is not here; GNU Octave's reads MAT v5 the same way: variables, int32, structs, cells."""
    out = tmp_path / "run.mat"
    assert main(["log", "export", str(seglog), "--segment", "1", "--decimate", "50", "--out", str(out)]) == EXIT_OK
    script = (
        f"load('{out}'); printf('%s|%s|%d|%s|%s|%.17g|%s\\n', class(force), class(segment), numel(force), "
        "rig.units.p1, rig.segments.name{2}, time(2), rig.test_name);"
        "printf('%.17g\\n', force); t = rig.segments.t_start_s; printf('%.17g\\n', t);"
    )
    run = subprocess.run(["octave-cli", "--no-gui", "--eval", script], capture_output=True, text=True, timeout=120)
    lines = run.stdout.splitlines()
    assert lines[0] == "double|int32|5|Pa|ramp to 5 kN|0.40000000000000002|segmented", run.stderr
    rows = np.arange(350, 600)[::50]
    np.testing.assert_array_equal([float(v) for v in lines[1:6]], h5_rows(seglog)[rows, 3])
    assert [float(v) for v in lines[6:9]] == [0.1, 0.35, 0.6]
