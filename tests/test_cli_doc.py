"""docs/cli.md is current: its reference is what docs/cli_reference.py makes of the parsers today, it names
every option ``rig COMMAND --help`` prints, and its exit-status table is rig.cli's."""

from __future__ import annotations

import argparse
import re
import runpy
from pathlib import Path

import pytest

from rig import cli

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "cli.md"
GENERATOR = runpy.run_path(str(ROOT / "docs" / "cli_reference.py"))


def test_the_reference_in_the_doc_is_generated_from_the_current_parsers():
    text = DOC.read_text(encoding="utf-8")
    assert GENERATOR["rendered"](text, cli.build_parser()) == text, "run: python docs/cli_reference.py"


def _parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    out = [parser]
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for child in dict.fromkeys(a.choices.values()):
                out += _parsers(child)
    return out


def _commands() -> list[str]:
    return [p.prog for p in _parsers(cli.build_parser())[1:]]


def _groups() -> set[str]:
    """Commands that only hold subcommands (``rig log``, ``rig twin``...): no options of their own."""
    return {
        p.prog
        for p in _parsers(cli.build_parser())[1:]
        if any(isinstance(a, argparse._SubParsersAction) for a in p._actions)
    }


def test_every_command_has_a_section():
    text = DOC.read_text(encoding="utf-8")
    names = _commands()
    assert {"rig run", "rig log export", "rig config schema", "rig sim serve"} <= set(names)
    for prog in names:
        assert re.search(rf"^#+ `{re.escape(prog)}`$", text, re.M), prog


@pytest.mark.parametrize("prog", _commands())
def test_every_option_of_the_help_is_in_the_doc(prog, capsys):
    """What `rig ... --help` prints, option by option, against the command's section of the doc."""
    with pytest.raises(SystemExit) as done:
        cli.main([*prog.split()[1:], "--help"])
    assert done.value.code == 0
    options = set()
    for line in capsys.readouterr().out.splitlines():  # "  --out DIR     help text": the options' column
        if line.startswith("  -"):
            invocation = re.split(r"\s{2,}", line.strip())[0]
            options |= set(re.findall(r"(?<![\w-])(--?[A-Za-z][\w-]*)", invocation))
    options -= {"-h", "--help"}
    assert options or prog in _groups(), prog
    text = DOC.read_text(encoding="utf-8")
    level = re.search(rf"^(#+) `{re.escape(prog)}`$", text, re.M)
    assert level is not None, prog
    rest = text[level.end() :]
    section = re.split(rf"^#{{1,{len(level.group(1))}}} ", rest, maxsplit=1, flags=re.M)[0]
    listed = set(re.findall(r"^- `(--?[A-Za-z][\w-]*)", section, re.M))
    listed |= set(re.findall(r"^- `-\w, (--[\w-]+)", section, re.M))
    missing = {o for o in options if o not in listed and f"`{o}" not in section and f", {o}" not in section}
    assert not missing, (prog, missing)


def test_the_exit_status_table_is_the_one_rig_cli_returns():
    text = DOC.read_text(encoding="utf-8")
    table = dict(re.findall(r"^\| (\d) \| (\w[\w ]*?)[:|]", text, re.M))
    codes = {v: k for k, v in vars(cli).items() if k.startswith("EXIT_") and isinstance(v, int)}
    assert sorted(int(k) for k in table) == sorted(codes)
    words = {"EXIT_OK": "success", "EXIT_FAILED": "failed", "EXIT_INVALID": "invalid input",
             "EXIT_TRIPPED": "tripped", "EXIT_ABORTED": "aborted", "EXIT_BACKEND": "backend error",
             "EXIT_LOG": "log error"}  # fmt: skip
    for value, name in codes.items():
        assert table[str(value)].strip() == words[name], (value, name)
