"""`rig config show|schema`, the CAN options, and configurations refused by the real commands (exit 2)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import EXIT_INVALID, EXIT_OK, build_parser, main
from rig.config import DEFAULT_SOURCE, ConfigSelection, load_config, parse_config, schema_keys

PROC = "procedures/paper/fig08_ramp.toml"


def _file(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_show_prints_the_merged_configuration_with_sources(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lab = _file(tmp_path, "lab.toml", '[can]\ninterface = "kvaser"\nchannel = "0"\n')
    # the command-line options win over every file, wherever --config stands
    assert main(["config", "show", "--can-channel", "1", "--config", str(lab), "--can-bitrate", "500000"]) == EXIT_OK
    out = capsys.readouterr().out
    shown = parse_config(out, "shown")
    assert shown == load_config(ConfigSelection([str(lab)], {"can": {"channel": "1", "bitrate_bit_s": 500000}}))
    assert (shown.can.interface, shown.can.channel, shown.can.bitrate_bit_s) == ("kvaser", "1", 500000)
    lines = out.splitlines()
    opts = "command line (--can-channel, --can-bitrate)"
    assert any(line.startswith('channel = "1"') and line.endswith(f"# {opts}") for line in lines)
    assert any(line.startswith('interface = "kvaser"') and line.endswith(f"# {lab}") for line in lines)
    assert any(line.startswith("area_m2 = 0.0028") and line.endswith(f"# {DEFAULT_SOURCE}") for line in lines)
    assert "# [can] bitrate_bit_s on kvaser: passed to python-can" in out


def test_show_json_gives_every_key_and_its_source(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lab = _file(tmp_path, "lab.toml", "[control]\ndead_band_N = 100.0\n")
    assert main(["config", "show", "--config", str(lab), "--json"]) == EXIT_OK
    doc = json.loads(capsys.readouterr().out)
    assert [layer["source"] for layer in doc["layers"]] == [DEFAULT_SOURCE, str(lab)]
    assert doc["values"]["control"]["dead_band_N"] == 100.0
    assert doc["sources"]["control.dead_band_N"] == str(lab)
    assert doc["sources"]["control.rate_Hz"] == DEFAULT_SOURCE
    assert doc["sources"]["supervisor.block_rows"] == DEFAULT_SOURCE
    first = doc["values"]["limits"]["detector"][0]["name"]
    assert doc["sources"][f"limits.detector[{first}].action"] == DEFAULT_SOURCE
    keys = {k.path for k in schema_keys() if "[]" not in k.path and k.type != "array of tables"}
    assert keys <= set(doc["sources"])


def test_schema_lists_every_key_with_unit_range_default_and_meaning(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "schema", "--json"]) == EXIT_OK
    rows = json.loads(capsys.readouterr().out)
    by_path = {r["path"]: r for r in rows}
    assert by_path["control.rate_Hz"] == {
        "path": "control.rate_Hz",
        "type": "float",
        "unit": "Hz",
        "range": "(0, 5000]",
        "default": "required",
        "doc": "Controller recursion rate",
    }
    assert by_path["can.bitrate_bit_s"]["default"] == "1000000"
    assert by_path["limits.detector[].persistence_cycles"]["range"] == "[1, 1000000]"
    assert all(r["doc"] for r in rows)
    assert main(["config", "schema"]) == EXIT_OK
    text = capsys.readouterr().out
    assert all(r["path"] in text for r in rows)


def test_every_number_is_bounded_above() -> None:
    """A huge value must not hang a check, exhaust memory or pass for physics; only thresholds are free."""
    for k in schema_keys():
        if k.type not in ("float", "int"):
            continue
        if k.path.startswith("limits.detector[].") and k.unit == "channel unit":
            continue  # a detector's threshold, in its channel's unit; infinite means off
        assert not k.range.endswith("inf]") and k.range != "finite", k.path


@pytest.mark.parametrize(
    ("overlay", "message"),
    [
        ("[simulation]\nseed = 1e35\n", "simulation.seed = 1e+35: expected an integer"),
        (
            "[simulation]\nseed = 100000000000000000000000000000000000\n",
            "simulation.seed = 100000000000000000000000000000000000: allowed >= 0 and <= 9223372036854775807",
        ),
        ("[control]\nrate_Hz = 1e9\n", "control.rate_Hz = 1000000000.0: allowed > 0 Hz and <= 5000 Hz"),
        ("[logging]\nchunk_rows = 100000000\n", "logging.chunk_rows = 100000000: allowed >= 16 and <= 131072"),
        ("[supervisor]\nhold_timeout_s = 1e12\n", "supervisor.hold_timeout_s = 1000000000000.0: allowed >= 0 s"),
        ("[rig]\nname = " + "[" * 2000 + "]" * 2000 + "\n", "not valid TOML: nested deeper than 16 levels"),
        ("[rig]\nname = " + "[" * 20 + "]" * 20 + "\n", "not valid TOML: nested deeper than 16 levels"),
        ('[rig]\nname = "demo\\u001b[31m"\n', "rig.name = 'demo\\x1b[31m': holds U+001B (ESCAPE)"),
        ('[can]\nchannel = "can\\u00000"\n', "can.channel = 'can\\x000': holds U+0000 (NUL)"),
    ],
)
def test_check_and_run_refuse_a_bad_configuration_with_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], overlay: str, message: str
) -> None:
    cfg = _file(tmp_path, "bad.toml", overlay)
    assert main(["check", PROC, "--config", str(cfg)]) == EXIT_INVALID
    err = capsys.readouterr().err
    assert err.startswith(f"rig: error: {cfg}: ") and message in err, err
    out = tmp_path / "runs"
    assert main(["run", PROC, "--config", str(cfg), "--out", str(out), "--quiet"]) == EXIT_INVALID
    assert message in capsys.readouterr().err
    assert not out.exists()  # nothing started: no log, no folder


def test_configuration_files_must_be_small_regular_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)  # reading it would block for ever
    big = _file(tmp_path, "big.toml", "# " + "x" * 1_000_001 + "\n")
    cases = {
        "/dev/zero": "/dev/zero: configuration file is a character device, not a regular file",
        str(fifo): f"{fifo}: configuration file is a FIFO (named pipe), not a regular file",
        str(tmp_path): f"{tmp_path}: configuration file is a directory, not a regular file",
        str(big): f"{big}: configuration file is 1000004 bytes: allowed <= 1000000 bytes",
        str(tmp_path / "none.toml"): f"{tmp_path / 'none.toml'}: configuration file not found",
    }
    for path, message in cases.items():
        assert main(["check", PROC, "--config", path]) == EXIT_INVALID
        assert capsys.readouterr().err == f"rig: error: {message}\n"


def test_can_options_are_refused_like_file_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check", PROC, "--can-interface", "slcan", "--can-bitrate", "123456"]) == EXIT_INVALID
    err = capsys.readouterr().err
    assert err.startswith(
        "rig: error: command line (--can-interface, --can-bitrate): can.bitrate_bit_s = 123456: "
        "an slcan adapter takes only its standard rates"
    )
    assert main(["check", PROC, "--can-bitrate", "5"]) == EXIT_INVALID
    assert "can.bitrate_bit_s = 5: allowed >= 10000 bit/s and <= 1000000 bit/s" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["check", PROC, "--can-interface", "udp_multicast"])
    assert exc.value.code == EXIT_INVALID
    assert "invalid choice: 'udp_multicast'" in capsys.readouterr().err


def test_run_and_tui_take_the_same_configuration_options() -> None:
    parser = build_parser()
    for command in (["run", PROC], ["tui"], ["check", PROC]):
        args = parser.parse_args([*command, "--config", "a.toml", "--can-channel", "vcan0", "--config", "b.toml"])
        assert isinstance(args.config, ConfigSelection)
        assert args.config.paths == ["a.toml", "b.toml"]
        assert args.config.options == {"can": {"channel": "vcan0"}}
        assert parser.parse_args(command).config is None


def test_an_operator_with_control_characters_is_refused_before_anything_runs(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    proc = subprocess.run(
        [sys.executable, "-m", "rig.cli", "run", PROC, "--operator", "eve\x1b[2J", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == EXIT_INVALID
    assert "argument --operator: --operator = 'eve\\x1b[2J': holds U+001B (ESCAPE)" in proc.stderr
    assert not out.exists()


def test_a_log_says_exactly_which_configuration_ran(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from rig.logs import open_log

    proc = _file(tmp_path, "p.toml", '[[segment]]\nkind = "hold"\nduration_s = 0.2\n')
    lab = _file(tmp_path, "lab.toml", "[control]\ndead_band_N = 120.0\n")
    out = tmp_path / "runs"
    assert main(["run", str(proc), "--config", str(lab), "--can-channel", "can9", "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    (log,) = out.glob("*.h5")
    with open_log(log) as lg:
        info = lg.run_info
    ran = parse_config(info.config_text, "log")
    assert ran == load_config(ConfigSelection([str(lab)], {"can": {"channel": "can9"}}))
    assert ran.control.dead_band_N == 120.0 and ran.can.channel == "can9"
    assert f"layer 2: {lab}" in info.config_text and "layer 3: command line (--can-channel)" in info.config_text
    assert info.config_parsed["control"]["dead_band_N"] == 120.0
