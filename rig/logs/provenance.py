"""What the writer finds out by itself about the software and machine that recorded a run.

Months later the log must say which code produced it: the rig version and git commit (with a
flag when the working tree had uncommitted changes), the versions of the libraries that shape
the numbers, and the host. Lookups never fail a run: anything unknown is recorded as "unknown".
"""

from __future__ import annotations

import getpass
import os
import platform
import socket
import subprocess
import sys
import time
import zoneinfo
from importlib import metadata
from pathlib import Path

UNKNOWN = "unknown"

# distribution name -> key in the log
LIBRARIES = {
    "numpy": "numpy",
    "scipy": "scipy",
    "numba": "numba",
    "h5py": "h5py",
    "python-can": "python-can",
    "cantools": "cantools",
    "pyserial": "pyserial",
    "textual": "textual",
    "matplotlib": "matplotlib",
}


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _git(*args: str) -> str | None:
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, timeout=5, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def software() -> dict[str, str | bool]:
    """rig version, git commit and whether tracked files differed from it (``git_dirty``)."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no") if commit else None
    return {
        "software": "rig",
        "software_version": _version("rig"),
        "git_commit": commit or UNKNOWN,
        "git_dirty": bool(status) if status is not None else UNKNOWN,
    }


def libraries() -> dict[str, str]:
    """Versions of Python, HDF5 and the main libraries."""
    import h5py

    out = {"python": platform.python_version(), "hdf5": h5py.version.hdf5_version}
    out.update({key: _version(dist) for dist, key in LIBRARIES.items()})
    return out


def host() -> dict[str, str | int]:
    """The machine and account that wrote the log."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = UNKNOWN
    return {
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python_executable": sys.executable,
        "user": user,
        "pid": os.getpid(),
        "time_zone": local_time_zone(),
    }


def local_time_zone() -> str:
    """The machine's local time zone: its IANA name ($TZ, else the /etc/localtime link) when one
    is known, else its current UTC offset ("UTC+01:00"). Reports show local times in it."""
    for name in (os.environ.get("TZ", "").lstrip(":"), _zone_of_localtime()):
        if name:
            try:
                zoneinfo.ZoneInfo(name)
            except (zoneinfo.ZoneInfoNotFoundError, ValueError):
                continue
            return name
    offset = time.localtime().tm_gmtoff
    sign = "+" if offset >= 0 else "-"
    hours, minutes = divmod(abs(offset) // 60, 60)
    return f"UTC{sign}{hours:02d}:{minutes:02d}"


def _zone_of_localtime() -> str:
    try:
        target = str(Path("/etc/localtime").resolve(strict=True))
    except OSError:
        return ""
    _, found, name = target.partition("zoneinfo/")
    return name if found else ""
