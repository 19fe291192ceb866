"""The rig log layout in one place: names, version, statuses and the events record.

Writer, reader, recovery and ``docs/log-format.md`` all refer to these constants, so the file
format is defined once. Bump :data:`FORMAT_VERSION` when a reader of the old version could
misread a new file; readers refuse versions newer than theirs.
"""

from __future__ import annotations

import json
import math
from typing import Any

import h5py
import numpy as np

from rig.logs.runinfo import to_json
from rig.stream import Event

__all__ = ["to_json"]  # re-exported: one JSON convention for metadata and event data

FORMAT_NAME = "rig-log"  # root attribute 'format': what marks an HDF5 file as a rig log
FORMAT_VERSION = 2  # root attribute 'format_version'; 2: per-chunk Fletcher-32 and the metadata digest
CHECKSUMS_SINCE = 2  # the first format version whose logs carry checksums (rig.logs.integrity)
LIBVER = ("v110", "v110")  # SWMR needs the 1.10 file format; capping it keeps HDF5 >= 1.10 readers

CONTROL_GROUP = "control"  # channels at the control rate
TRUTH_GROUP = "truth"  # simulator truth: never measurements
DATA = "data"  # 2-D float64 (rows x channels) in each rate group
CHANNEL_TABLE = "channels"  # compound (column, name, unit, description) in each rate group
EVENTS = "events"  # compound table at the root
PROVENANCE = "provenance"  # group: what was run, on what, by whom
STATUS = "status"  # one-row compound dataset at the root: how the run ended, counters
LIBRARIES = "libraries"  # subgroup of provenance: library versions as attributes
TIME_CHANNEL = "time"  # the column holding run time in seconds (monotonic)

STATUS_RUNNING = "running"  # written at creation; still there after a crash or kill
STATUS_RECOVERED = "incomplete (recovered)"
FINAL_STATUSES = ("completed", "stopped", "tripped", "aborted", "error", "failed")  # rig.session.status.RunStatus
STATUS_FAILED = "failed"  # closed, but the log was lost (disk full, I/O error): rows are missing
LOST_PREFIX = "log lost"  # the reason of a failed log: "log lost (what went wrong)"
DIGEST_FIELD = "metadata_sha256"  # /status: rig.logs.integrity.combined_digest of the metadata, written at close
PARTS_FIELD = "metadata_parts"  # /status: rig.logs.integrity.parts_text, each part's digest (names what changed)

KIND_BYTES = 32  # fixed-length UTF-8 fields: SWMR appends need fixed-size records
STATE_BYTES = 32
MESSAGE_BYTES = 1024
DATA_BYTES = 4096
EVENT_CHUNK = 64

EVENT_DTYPE = np.dtype(
    [
        ("time_s", "<f8"),
        ("kind", h5py.string_dtype("utf-8", KIND_BYTES)),
        ("state", h5py.string_dtype("utf-8", STATE_BYTES)),
        ("message", h5py.string_dtype("utf-8", MESSAGE_BYTES)),
        ("data", h5py.string_dtype("utf-8", DATA_BYTES)),
    ]
)

# Written in place at every flush and at close: raw-data writes are what SWMR allows (new or
# resized attributes are not), and live readers see the final status with a refresh.
STATUS_DTYPE = np.dtype(
    [
        ("status", h5py.string_dtype("utf-8", 32)),
        ("reason", h5py.string_dtype("utf-8", 1024)),
        ("end_time_utc", h5py.string_dtype("utf-8", 40)),
        ("duration_s", "<f8"),
        ("rows", "<i8"),
        ("events", "<i8"),
        ("dropped_blocks", "<i8"),
        ("dropped_rows", "<i8"),
        ("rejected_blocks", "<i8"),
        ("flushes", "<i8"),
        ("writer_error", h5py.string_dtype("utf-8", 512)),
        (DIGEST_FIELD, h5py.string_dtype("ascii", 64)),  # hex SHA-256; empty until the writer closes the log
        (PARTS_FIELD, h5py.string_dtype("ascii", 192)),
    ]
)

CHANNEL_TABLE_DTYPE = np.dtype(
    [
        ("column", "<i4"),
        ("name", h5py.string_dtype("utf-8", 64)),
        ("unit", h5py.string_dtype("utf-8", 32)),
        ("description", h5py.string_dtype("utf-8", 256)),
    ]
)


def fit_utf8(text: str, nbytes: int) -> bytes:
    """``text`` as UTF-8 in at most ``nbytes``, cut on a character boundary and marked with an ellipsis."""
    raw = text.encode("utf-8", errors="replace")  # a lone surrogate becomes '?', never an exception
    if len(raw) <= nbytes:
        return raw
    cut = raw[: nbytes - 3]
    return cut.decode("utf-8", errors="ignore").encode("utf-8") + "\u2026".encode("utf-8")


def status_record(**values: Any) -> np.ndarray:
    """The one-row status table; unspecified fields are empty or zero (status defaults to running)."""
    rec = np.zeros(1, dtype=STATUS_DTYPE)
    rec["status"] = STATUS_RUNNING.encode()
    for key, value in values.items():
        size = STATUS_DTYPE[key].itemsize
        rec[key] = fit_utf8(value, size) if isinstance(value, str) else value
    return rec


def decode_status(rec: np.void) -> dict[str, Any]:
    """A status row as a plain dict (strings decoded, numbers as Python numbers); a field the row
    lacks (a log of an older format) is empty or zero."""
    have = rec.dtype.names or ()
    out: dict[str, Any] = {}
    for name in STATUS_DTYPE.names or ():
        text = STATUS_DTYPE[name].kind == "S"
        if name not in have:
            out[name] = "" if text else 0
        else:
            out[name] = _text(rec[name]) if text else rec[name].item()
    return out


def event_record(event: Event, time_s: float | None = None) -> tuple:
    """One row of the events table; ``time_s`` replaces a missing (NaN) event time."""
    t = event.time_s
    if time_s is not None and (t is None or not math.isfinite(t)):
        t = time_s
    data = to_json(event.data or {})
    if len(data.encode("utf-8", errors="replace")) > DATA_BYTES:
        data = to_json({"_truncated": True, "keys": sorted(map(str, event.data))})
        data = fit_utf8(data, DATA_BYTES).decode("utf-8", errors="ignore")
    return (
        float("nan") if t is None else float(t),
        fit_utf8(event.kind or "info", KIND_BYTES),
        fit_utf8(event.state or "", STATE_BYTES),
        fit_utf8(event.message or "", MESSAGE_BYTES),
        data.encode("utf-8", errors="replace"),
    )


def decode_event(rec: np.void) -> Event:
    """An events-table row back as a :class:`rig.stream.Event`."""
    raw = rec["data"]
    text = raw.decode("utf-8", errors="replace") if isinstance(raw, bytes) else str(raw)
    try:
        data = json.loads(text) if text else {}
    except json.JSONDecodeError:
        data = {"_undecodable": text}
    return Event(float(rec["time_s"]), _text(rec["kind"]), _text(rec["state"]), _text(rec["message"]), data)


def _text(value: Any) -> str:
    return value.decode("utf-8", errors="replace") if isinstance(value, bytes) else str(value)


def attr_text(value: Any) -> str:
    """An HDF5 string attribute as ``str`` whatever h5py returned (bytes, str or a numpy scalar)."""
    if isinstance(value, np.ndarray) and value.shape == ():
        value = value[()]
    return _text(value)
