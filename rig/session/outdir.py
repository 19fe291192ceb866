"""An output directory held by one run at a time, and logs created there exclusively.

Two campaigns writing into one directory would interleave their logs and overwrite each other's
state file; so a run takes an exclusive lock (``flock`` on ``.rig.lock``, which also records the
holder's pid) for as long as it writes there, and a second run is refused with that pid. A log is
created with ``O_CREAT | O_EXCL | O_NOFOLLOW``: never over an existing file and never through a
symbolic link (a dangling link named like the next log would otherwise send it anywhere).
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
from pathlib import Path

from rig.errors import LogError, UsageError

LOCK_NAME = ".rig.lock"


def safe_name(name: str) -> str:
    """A test or campaign name as a file name: letters, digits, '.', '-' and '_' only."""
    s = re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")
    return s[:80] or "test"


def prepare(out_dir: Path) -> Path:
    """``out_dir`` created if need be; UsageError if it names something that is not a directory,
    LogError if it cannot be created or written."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UsageError(f"--out {out_dir}: not a directory (it is a file); give a directory for the logs")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LogError(f"--out {out_dir}: cannot create the directory: {exc.strerror or exc}") from exc
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise LogError(f"--out {out_dir}: the directory is not writable (read-only?)")
    return out_dir


class DirectoryLock:
    """``with DirectoryLock(out_dir):`` this process alone writes logs and state there."""

    def __init__(self, out_dir: Path) -> None:
        self.path = out_dir / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> None:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as exc:
            raise LogError(f"{self.path}: cannot create the directory's lock: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _read_pid(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                who = f"process {holder}" if holder else "another process"
                raise UsageError(
                    f"{self.path.parent}: another run is writing there ({who} holds {LOCK_NAME}); "
                    "wait for it or choose another --out"
                ) from None
            raise LogError(f"{self.path}: cannot lock: {exc.strerror or exc}") from exc
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            try:
                os.ftruncate(self._fd, 0)
            except OSError:
                pass
            os.close(self._fd)  # closing drops the flock
            self._fd = None

    def __enter__(self) -> DirectoryLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode("ascii", errors="ignore").strip()
        return int(text) if text.isdigit() else None
    except OSError:
        return None


def new_log_path(out_dir: Path, name: str, number: int | None = None) -> Path:
    """A new, empty log file for test ``name`` (``NN-name.h5`` as test ``number`` of a campaign),
    created exclusively: ``...-attempt2.h5`` and so on if the name is taken by a file or a link."""
    stem = (f"{number:02d}-" if number is not None else "") + safe_name(name)
    n = 1
    while True:
        path = out_dir / (f"{stem}.h5" if n == 1 else f"{stem}-attempt{n}.h5")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
        except FileExistsError:  # a file, or a link (dangling or not): never write through it
            n += 1
            continue
        except OSError as exc:
            raise LogError(f"{path}: cannot create the log: {exc.strerror or exc}") from exc
        os.close(fd)
        return path
