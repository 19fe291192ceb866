"""Guards for what comes in from files and the command line, before anything parses or moves.

Configuration, procedure and campaign files are read only when they are regular files of at
most :data:`MAX_FILE_BYTES` (a FIFO, a device such as ``/dev/zero`` or a directory is refused
without being opened for reading, so nothing blocks or reads without end); TOML is refused
beyond :data:`MAX_TOML_DEPTH` levels of nesting; text values are refused when they hold
control characters (NUL, the escape that starts an ANSI sequence, ...), which would break the
HDF5 log or the operator's terminal. Each guard returns or raises through the caller's own
error, so the message keeps the caller's format (file, key, value, reason).
"""

from __future__ import annotations

import os
import stat
import tomllib
import unicodedata
from collections.abc import Callable
from pathlib import Path
from typing import Any

MAX_FILE_BYTES = 1_000_000  # a configuration, procedure or campaign file: the paper's campaign is ~10 kB
MAX_TOML_DEPTH = 16  # tables and arrays inside each other; the deepest file the schemas allow needs 5
MAX_NAME_CHARS = 200  # a test, procedure, campaign, segment or operator name
MAX_TEXT_CHARS = 100_000  # any other text value (a description)

_KIND = (
    (stat.S_ISDIR, "a directory"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)

# Format characters that reorder or hide text on a terminal (bidirectional overrides, isolates).
_HIDING = {chr(c) for c in (*range(0x202A, 0x202F), *range(0x2066, 0x206A), 0x200E, 0x200F, 0x061C)}


def _kind(mode: int) -> str:
    for test, name in _KIND:
        if test(mode):
            return name
    return "not a regular file"


def read_text_file(path: str | Path, refuse: Callable[[str], Exception], max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``; else ``raise refuse(reason)``.

    The file is checked with ``os.stat`` before it is opened, opened non-blocking (so a file
    swapped for a FIFO between the two cannot block) and checked again on the open descriptor.
    """
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError:
        raise refuse("not found") from None
    except (OSError, ValueError) as exc:  # ValueError: an embedded NUL in the path
        raise refuse(f"cannot be read ({exc})") from None
    if not stat.S_ISREG(st.st_mode):
        raise refuse(f"is {_kind(st.st_mode)}, not a regular file")
    if st.st_size > max_bytes:
        raise refuse(f"is {st.st_size} bytes: allowed <= {max_bytes} bytes")
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise refuse(f"cannot be read ({exc})") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise refuse(f"is {_kind(st.st_mode)}, not a regular file")
        chunks: list[bytes] = []
        size = 0
        while size <= max_bytes:
            chunk = os.read(fd, max_bytes + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        raise refuse(f"cannot be read ({exc})") from exc
    finally:
        os.close(fd)
    if size > max_bytes:
        raise refuse(f"grew beyond {max_bytes} bytes while being read")
    data = b"".join(chunks)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise refuse(f"is not UTF-8 text (byte {exc.start}: {data[exc.start : exc.start + 1]!r})") from None


def nesting_depth(value: Any) -> int:
    """Levels of tables and arrays in a parsed TOML value (a scalar is 0), counted without recursion."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 0)]
    while stack:
        v, d = stack.pop()
        if isinstance(v, dict):
            items: Any = v.values()
        elif isinstance(v, list):
            items = v
        else:
            continue
        d += 1
        deepest = max(deepest, d)
        if d > MAX_TOML_DEPTH:
            return d
        stack.extend((item, d) for item in items)
    return deepest


def loads_toml(text: str, refuse: Callable[[str], Exception]) -> dict[str, Any]:
    """Parse TOML text, refusing nesting beyond :data:`MAX_TOML_DEPTH` (``TOMLDecodeError`` passes through)."""
    too_deep = f"nested deeper than {MAX_TOML_DEPTH} levels of tables and arrays"
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise refuse(too_deep) from None
    if nesting_depth(data) > MAX_TOML_DEPTH:
        raise refuse(too_deep)
    return data


_CONTROL_NAMES = {
    "\x00": "NUL",
    "\x07": "BELL",
    "\x08": "BACKSPACE",
    "\t": "CHARACTER TABULATION",
    "\n": "LINE FEED",
    "\x0b": "LINE TABULATION",
    "\x0c": "FORM FEED",
    "\r": "CARRIAGE RETURN",
    "\x1b": "ESCAPE",
    "\x7f": "DELETE",
    "\x9b": "CONTROL SEQUENCE INTRODUCER",
}


def describe_char(c: str) -> str:
    """'U+001B (ESCAPE)' for a message that must not print the character itself."""
    name = unicodedata.name(c, "") or _CONTROL_NAMES.get(c, "control character")
    return f"U+{ord(c):04X} ({name})"


def text_problem(value: str, *, multiline: bool = False, max_chars: int | None = None) -> str | None:
    """Why ``value`` may not be used as text in a log or on a terminal, or None when it may.

    Refused: control characters (category Cc: NUL, ESC, DEL, C1 controls; tab, newline and
    carriage return only when ``multiline``), bidirectional and other hiding format characters,
    line and paragraph separators, and text longer than ``max_chars`` (default: a name's
    :data:`MAX_NAME_CHARS` on one line, :data:`MAX_TEXT_CHARS` for multi-line text).
    """
    limit = max_chars if max_chars is not None else (MAX_TEXT_CHARS if multiline else MAX_NAME_CHARS)
    if len(value) > limit:
        return f"{len(value)} characters: allowed <= {limit}"
    for i, c in enumerate(value):
        if multiline and c in "\t\n\r":
            continue
        cat = unicodedata.category(c)
        if cat in ("Cc", "Zl", "Zp", "Cs") or c in _HIDING:
            what = "line breaks and control characters" if not multiline else "control characters"
            return f"holds {describe_char(c)} at position {i}: {what} are not allowed here"
    return None


def printable(text: str) -> str:
    """``text`` with every character :func:`text_problem` refuses written as an escape (for messages)."""
    if text_problem(text, max_chars=len(text)) is None:
        return text
    out = []
    for c in text:
        if unicodedata.category(c) in ("Cc", "Zl", "Zp", "Cs") or c in _HIDING:
            out.append(c.encode("unicode_escape").decode("ascii"))
        else:
            out.append(c)
    return "".join(out)
