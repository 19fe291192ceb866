"""rig.inputs: text that may reach a log or a terminal, TOML nesting, file reading limits."""

from __future__ import annotations

import tomllib
import unicodedata
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.inputs import MAX_TOML_DEPTH, loads_toml, nesting_depth, printable, read_text_file, text_problem


class Refused(Exception):
    pass


def _refuse(reason: str) -> Refused:
    return Refused(reason)


@given(st.text(max_size=200))
def test_printable_text_holds_no_control_characters(text: str) -> None:
    shown = printable(text)
    assert not any(unicodedata.category(c) == "Cc" for c in shown)
    assert text_problem(shown, max_chars=len(shown) + 1) is None
    if text_problem(text, max_chars=len(text) + 1) is None:
        assert shown == text  # clean text is shown as it is


@given(st.text(st.characters(categories=["Cc"]), min_size=1, max_size=5), st.text(max_size=20))
def test_a_control_character_is_refused_in_a_name(bad: str, rest: str) -> None:
    problem = text_problem(rest + bad + rest)
    assert problem is not None and "U+" in problem


def _nested(depth: int) -> object:
    v: object = 1
    for i in range(depth):
        v = [v] if i % 2 else {"k": v}
    return v


@given(st.integers(0, 40))
def test_nesting_depth_counts_tables_and_arrays(depth: int) -> None:
    d = nesting_depth(_nested(depth))
    assert d == depth if depth <= MAX_TOML_DEPTH else d > MAX_TOML_DEPTH


@given(st.text(alphabet="[]{}=a1,. \n\"'", max_size=400))
def test_toml_text_parses_or_is_refused_never_recursing(text: str) -> None:
    try:
        data = loads_toml(text, _refuse)
    except (tomllib.TOMLDecodeError, Refused):
        return
    assert nesting_depth(data) <= MAX_TOML_DEPTH


def test_a_file_is_read_once_whole_and_capped(tmp_path: Path) -> None:
    p = tmp_path / "f.toml"
    p.write_text("a = 1\n")
    assert read_text_file(p, _refuse) == "a = 1\n"
    p.write_bytes(b"x" * 11)
    with pytest.raises(Refused, match="is 11 bytes: allowed <= 10 bytes"):
        read_text_file(p, _refuse, max_bytes=10)
    p.write_bytes(b"a = '\xff'\n")
    with pytest.raises(Refused, match="is not UTF-8 text"):
        read_text_file(p, _refuse)
