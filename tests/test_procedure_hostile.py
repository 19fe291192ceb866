"""Hostile procedure and campaign input: refused by `rig check` and `rig run` with exit 2, nothing started."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from rig.cli import EXIT_INVALID, EXIT_OK, main

HOLD = '[[segment]]\nkind = "hold"\nduration_s = 0.5\n'


def _file(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _refused(capsys: pytest.CaptureFixture[str], tmp_path: Path, target: Path, *extra: str) -> str:
    """`rig check` and `rig run` both refuse ``target`` with exit 2; run creates nothing. Returns the message."""
    assert main(["check", str(target), *extra]) == EXIT_INVALID
    err = capsys.readouterr().err
    out = tmp_path / "runs"
    assert main(["run", str(target), "--out", str(out), "--quiet", *extra]) == EXIT_INVALID
    assert capsys.readouterr().err == err
    assert not out.exists()
    return err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            '[procedure]\nname = "a\\u0000b"\n' + HOLD,
            "procedure.name = 'a\\x00b': holds U+0000 (NUL) at position 1: line breaks and control characters",
        ),
        (
            '[[segment]]\nkind = "hold"\nname = "x\\u001b[2J"\nduration_s = 0.5\n',
            "segment[0].name = 'x\\x1b[2J': holds U+001B (ESCAPE) at position 1",
        ),
        (
            '[[segment]]\nkind = "hold"\nname = "two\\nlines"\nduration_s = 0.5\n',
            "segment[0].name = 'two\\nlines': holds U+000A (LINE FEED)",
        ),
        (
            '[[segment]]\nkind = "hold"\nname = "abc\\u202edcba"\nduration_s = 0.5\n',
            "segment[0].name = 'abc\\u202edcba': holds U+202E (RIGHT-TO-LEFT OVERRIDE)",
        ),
        (
            '[procedure]\ndescription = "ok\\nover lines \\u0000"\n' + HOLD,
            "procedure.description = 'ok\\nover lines \\x00': holds U+0000 (NUL) at position 14: control characters",
        ),
        (
            '[procedure]\nname = "' + "n" * 201 + '"\n' + HOLD,
            "procedure.name = '" + "n" * 197,
        ),
        (
            '[[segment]]\nkind = "hold"\nduration_s = 0.5\n"bad\\u001bkey" = 1\n',
            'segment[0]."bad\\x1bkey" = 1: unknown key',
        ),
        (
            "x = " + "[" * 3000 + "]" * 3000 + "\n" + HOLD,
            "file = '...': not valid TOML: nested deeper than 16 levels of tables and arrays",
        ),
        (
            "x = " + "{a = " * 20 + "1" + "}" * 20 + "\n" + HOLD,
            "file = '...': not valid TOML: nested deeper than 16 levels of tables and arrays",
        ),
    ],
)
def test_names_and_nesting_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str
) -> None:
    target = _file(tmp_path / "p.toml", text)
    err = _refused(capsys, tmp_path, target)
    assert err.startswith(f"rig: error: {target}: {message}"), err
    assert "\x1b" not in err and "\x00" not in err  # the terminal never gets the raw character


def test_a_description_may_span_lines(tmp_path: Path) -> None:
    target = _file(tmp_path / "p.toml", '[procedure]\ndescription = """first line\n\tsecond line"""\n' + HOLD)
    assert main(["check", str(target)]) == EXIT_OK


@pytest.mark.parametrize(
    ("campaign", "message"),
    [
        (
            '[campaign]\nname = "c\\u0000"\n[[test]]\nname = "t"\n' + HOLD.replace("[[segment]]", "[[test.segment]]"),
            "campaign.name = 'c\\x00': holds U+0000 (NUL)",
        ),
        (
            '[campaign]\noperator = "eve\\u001b[31m"\n[[test]]\nname = "t"\n'
            + HOLD.replace("[[segment]]", "[[test.segment]]"),
            "campaign.operator = 'eve\\x1b[31m': holds U+001B (ESCAPE)",
        ),
        (
            '[[test]]\nname = "t\\u0000"\n' + HOLD.replace("[[segment]]", "[[test.segment]]"),
            "test[0].name = 't\\x00': holds U+0000 (NUL)",
        ),
        (  # a name filled in from grid values is checked as a name
            '[[test]]\nname = "t-{who}"\nprocedure = "p.toml"\n[test.grid]\nwho = ["a\\nb"]\n',
            "test[0].name = 't-a\\nb': holds U+000A (LINE FEED)",
        ),
        (
            '[[test]]\nname = "t-{who}"\nprocedure = "p.toml"\n[test.grid]\nwho = ["a\\u001bb"]\n',
            "test[0].grid.who[0] = 'a\\x1bb': holds U+001B (ESCAPE)",
        ),
    ],
)
def test_campaign_and_test_names_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], campaign: str, message: str
) -> None:
    _file(tmp_path / "p.toml", '[procedure.parameters]\nwho = "x"\n' + HOLD)
    target = _file(tmp_path / "c.toml", campaign)
    err = _refused(capsys, tmp_path, target)
    assert err.startswith(f"rig: error: {target}: {message}"), err


def test_a_python_procedure_name_with_nul_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = _file(
        tmp_path / "p.py",
        'from rig.procedure import Hold\nNAME = "py\\x00name"\n\n'
        "def procedure(config):\n    yield Hold(duration_s=0.5)\n",
    )
    err = _refused(capsys, tmp_path, target)
    assert err.startswith(f"rig: error: {target}: NAME = 'py\\x00name': holds U+0000 (NUL)"), err


def test_a_python_procedure_segment_named_with_an_escape_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    target = _file(
        tmp_path / "p.py",
        'from rig.procedure import Hold\n\ndef procedure(config):\n    yield Hold(name="\\x1b[2J", duration_s=0.5)\n',
    )
    err = _refused(capsys, tmp_path, target)
    assert "name = '\\x1b[2J': holds U+001B (ESCAPE)" in err and "\x1b" not in err


def test_procedure_files_must_be_small_regular_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    big = _file(tmp_path / "big.toml", HOLD + "# " + "x" * 1_000_000 + "\n")
    cases = {
        Path("/dev/zero"): "is a character device, not a regular file",
        tmp_path: "is a directory, not a regular file",
        big: f"is {big.stat().st_size} bytes: allowed <= 1000000 bytes",
        tmp_path / "missing.toml": "not found",
    }
    for path, reason in cases.items():
        err = _refused(capsys, tmp_path, path)
        assert err == f"rig: error: {path}: file = {str(path)!r}: {reason}\n"


def _rig(*args: str) -> subprocess.CompletedProcess[str]:
    """`rig` in its own process, so that a file that blocked would fail the test by its timeout."""
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True, timeout=120)


def test_a_fifo_is_refused_without_blocking(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    for command in ("check", "run"):
        proc = (
            _rig(command, str(fifo), "--out", str(tmp_path / "runs")) if command == "run" else _rig(command, str(fifo))
        )
        assert proc.returncode == EXIT_INVALID
        assert proc.stderr == f"rig: error: {fifo}: file = {str(fifo)!r}: is a FIFO (named pipe), not a regular file\n"
    assert not (tmp_path / "runs").exists()
    camp = _file(tmp_path / "c.toml", '[[test]]\nprocedure = "pipe.toml"\n')
    proc = _rig("check", str(camp))
    assert proc.returncode == EXIT_INVALID
    assert proc.stderr == f"rig: error: {camp}: test[0].procedure = 'pipe.toml': {fifo} is not a file\n"


def test_a_campaign_names_procedures_only_in_its_own_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    secret = "secret-first-line = 1 !"
    outside = _file(tmp_path / "elsewhere" / "p.toml", secret + "\n")
    folder = tmp_path / "campaign"
    _file(folder / "sub" / "ok.toml", HOLD)
    (folder / "link.toml").parent.mkdir(parents=True, exist_ok=True)
    (folder / "link.toml").symlink_to(outside)
    for ref in ("../elsewhere/p.toml", str(outside), "link.toml", "sub/../../elsewhere/p.toml"):
        camp = _file(folder / "c.toml", f'[[test]]\nprocedure = "{ref}"\n')
        err = _refused(capsys, tmp_path, camp)
        assert err.startswith(
            f"rig: error: {camp}: test[0].procedure = {ref!r}: outside the campaign's folder ({folder})"
        ), err
        assert "secret" not in err  # nothing of the outside file is read or shown
    camp = _file(folder / "c.toml", '[[test]]\nprocedure = "sub/ok.toml"\n')
    assert main(["check", str(camp)]) == EXIT_OK  # below its folder is inside
    capsys.readouterr()
    _file(outside, HOLD)
    camp = _file(folder / "c.toml", '[[test]]\nprocedure = "../elsewhere/p.toml"\n')
    assert main(["check", str(camp), "--procedure-dir", str(outside.parent)]) == EXIT_OK  # given on the command line
    assert main(["check", str(outside)]) == EXIT_OK  # a procedure given on the command line is read where it is


def test_a_deeply_nested_python_procedure_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = _file(tmp_path / "p.py", "x = " + "[" * 1000 + "]" * 1000 + "\ndef procedure(config):\n    return []\n")
    err = _refused(capsys, tmp_path, target)
    assert err.startswith(f"rig: error: {target}: line 1 = 'x = [[[[")
    assert "...': cannot load the procedure: SyntaxError: too many nested parentheses" in err
    assert len(err) < 500  # the 2000-character line is cut
