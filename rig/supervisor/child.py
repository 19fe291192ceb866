"""The supervisor's child processes (the loop, the recorder): started as ``python -m MODULE`` with
their spec as JSON on stdin, in a session of their own (a terminal's Ctrl-C or hang-up is the front
end's to handle), their stderr kept for the reason they give when they end."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any


def start_child(module: str, spec: dict[str, Any]) -> subprocess.Popen[bytes]:
    """``python -m module`` with ``spec`` written to its stdin (then closed)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", module],
        start_new_session=True,
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.stdin is not None
    proc.stdin.write(json.dumps(spec).encode("utf-8"))
    proc.stdin.close()
    return proc


def stderr_lines(proc: subprocess.Popen[bytes]) -> list[str]:
    """What an ended child wrote on stderr (read once: call it after it has ended)."""
    err = b""
    if proc.stderr is not None:
        try:
            err = proc.stderr.read() or b""
        except (OSError, ValueError):
            err = b""
    return err.decode("utf-8", "replace").strip().splitlines()


def end_child(proc: subprocess.Popen[bytes], *, kill: bool = True, timeout_s: float = 5.0) -> None:
    """Kill it if it still runs (``kill``), reap it, and close its stderr."""
    if proc.poll() is None and kill:
        proc.kill()
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:  # not ended (kill=False, or stuck in the kernel): Popen reaps it later
        pass
    if proc.stderr is not None:
        proc.stderr.close()
