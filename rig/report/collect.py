"""Find the logs a report covers and open them, turning every bad input into a named failure.

A report never stops at one bad file: a path that does not exist, a directory without logs, a
file that is not a rig log, or a damaged one becomes an :class:`InputFailure` with a message
naming it, and the other logs are still reported.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from rig.errors import LogError

LOG_SUFFIXES = (".h5", ".hdf5", ".he5")  # what a directory search picks up (named files are always tried)
HASH_BLOCK = 1 << 20


@dataclass(frozen=True)
class InputFailure:
    """An input that could not be reported, and why (the message names the file)."""

    path: str
    message: str


def expand_inputs(inputs: Sequence[str | Path]) -> tuple[list[Path], list[InputFailure]]:
    """The log files named or found under directories (recursively, sorted), and the inputs that
    named nothing usable. A file reached twice is listed once."""
    files: list[Path] = []
    failures: list[InputFailure] = []
    seen: set[Path] = set()
    for item in inputs:
        p = Path(item)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in LOG_SUFFIXES)
            if not found:
                failures.append(
                    InputFailure(
                        str(p), f"{p}: directory holds no log files ({', '.join('*' + s for s in LOG_SUFFIXES)})"
                    )
                )
            candidates = found
        elif p.exists():
            candidates = [p]
        else:
            failures.append(InputFailure(str(p), f"{p}: no such file or directory"))
            candidates = []
        for f in candidates:
            key = f.resolve()
            if key not in seen:
                seen.add(key)
                files.append(f)
    return files, failures


def file_sha256(path: Path) -> str:
    """SHA-256 of the file's bytes: names the exact log a report was made from."""
    h = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(HASH_BLOCK), b""):
            h.update(block)
    return h.hexdigest()


def describe_failure(path: Path, exc: BaseException) -> str:
    """A one-line message naming the file for an error met while opening or reading it."""
    text = str(exc)
    if isinstance(exc, LogError):
        return text if str(path) in text else f"{path}: {text}"
    return f"{path}: cannot be reported ({type(exc).__name__}: {text})"


def iter_logs(files: Sequence[Path]) -> Iterator[tuple[Path, object | None, InputFailure | None]]:
    """Open each file in turn: (path, open Log, None) or (path, None, failure). The caller closes logs."""
    from rig.logs import open_log

    for f in files:
        try:
            log = open_log(f)
        except Exception as exc:  # noqa: BLE001 - every bad input becomes a named failure, never a crash
            yield f, None, InputFailure(str(f), describe_failure(f, exc))
            continue
        yield f, log, None
