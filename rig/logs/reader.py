"""Open a rig log: channels as numpy arrays with units, events, metadata, chunked reading, and the
run's segments with the rows of each (streamed in blocks, or as a pandas DataFrame).

A log left open by a crash or kill (or still being written) carries status "running"; it is
opened in HDF5's SWMR-read mode, which accepts a file whose writer never closed it, and is
reported incomplete. Rows of an interrupted last write read as NaN in the time column (HDF5's
fill value for rows never written) and are left out. Anything that is not a readable rig log
raises :class:`rig.errors.LogFormatError` naming the file.

A closed log is checked before it is called complete (:attr:`Log.problems`, rig.logs.integrity):
every sample chunk against its Fletcher-32 and the metadata against the checksums written at
close. A log whose writer failed says "failed" with the reason "log lost (...)".
"""

from __future__ import annotations

import contextlib
import json
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import h5py
import numpy as np

from rig.channels import Channel as ChannelInfo
from rig.errors import LogError, LogFormatError, RigError
from rig.logs import format as fmt
from rig.logs.integrity import Problem, chunk_problems, metadata_problems
from rig.logs.runinfo import RunInfo
from rig.stream import Event

if TYPE_CHECKING:
    import pandas as pd

SEGMENT_COLUMN = "segment"  # in row blocks and frames: index of the segment a row belongs to, -1 outside any
SEGMENT_DESCRIPTION = "Index of the procedure segment the row belongs to, -1 outside any"
ROW_COLUMN = "row"  # in row blocks: the row's number in /control/data
OUTSIDE = -1  # SEGMENT_COLUMN of a row that belongs to no segment
RUNNING_STATES = ("running", "holding")  # a segment runs while the supervisor is in one of these
BLOCK_ROWS = 65536  # default rows per block of iter_rows: about 14 MB for 26 float64 channels


class SelectionError(RigError, ValueError):
    """Rows asked for in a way no log can answer: decimation below 1, an empty or reversed time range."""


@dataclass(frozen=True)
class Channel:
    """One logged channel: its values (one per row) with unit and meaning."""

    name: str
    values: np.ndarray
    unit: str
    description: str


@dataclass(frozen=True)
class Segment:
    """One procedure segment as it ran: its rows are those with time in [t_start_s, t_end_s).

    Taken from the ``segment`` event the supervisor writes when the segment starts (index, name,
    kind, planned duration, speed compensation, highest frequency and the segment's table) and
    the ``segment_end`` event it writes with the segment's last row (cycles run, whether it
    completed, force error figures). Without a ``segment_end`` (a trip, a stop, an older log) it
    ends where the next segment starts or, for the last one, where the run left running/holding
    (a ``state`` event, or ``run_end``), or at the end of the log when the log was cut short.
    """

    index: int
    name: str
    kind: str  # ramp, hold, sine_disturbance, sine_force, sweep, curve, ... or "unknown"
    t_start_s: float
    t_end_s: float
    planned_duration_s: float | None  # as the procedure planned it; None when the event lost it
    speed_compensation: bool | None  # as the supervisor applied it; None when unknown
    parameters: dict[str, Any] = field(default_factory=dict, hash=False)  # the segment's table, SI units
    max_frequency_Hz: float | None = None  # highest frequency the segment commands (0 for ramps, holds)
    ended_by: str = ""  # "segment_end", "next segment", "state running -> stopping", "run_end", "end of log"
    results: dict[str, Any] = field(default_factory=dict, hash=False)  # the segment_end event's figures
    note: str = ""  # what was lost when the event's data could not be read in full

    @property
    def duration_s(self) -> float:
        """How long the segment actually ran."""
        return self.t_end_s - self.t_start_s

    @property
    def completed(self) -> bool:
        """Ran to its end: as the supervisor's segment_end says, else its planned duration to within
        a few control cycles at 1 kHz."""
        if isinstance(self.results.get("completed"), bool):
            return bool(self.results["completed"])
        return self.planned_duration_s is None or self.duration_s >= self.planned_duration_s - 2.5e-3

    def to_dict(self) -> dict[str, Any]:
        """The record as plain JSON values, with the actual duration."""
        out = asdict(self)
        out["duration_s"] = self.duration_s
        out["completed"] = self.completed
        return out


_SEGMENT_MESSAGE = re.compile(r"^segment (\d+): (.*) \(([^,()]+), ([-+0-9.eEinfa]+) s\)$")


def _number(value: Any) -> float | None:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _run_stop(events: Sequence[Event], after_s: float) -> tuple[float, str] | None:
    """When and how the run left running/holding at or after ``after_s``, if the events say so."""
    for e in events:
        if not math.isfinite(e.time_s) or e.time_s < after_s:
            continue
        if e.kind == "state":
            src, dst = str(e.data.get("from", "")), str(e.data.get("to", e.state))
            if src in RUNNING_STATES and dst not in RUNNING_STATES:
                return e.time_s, f"state {src} -> {dst}"
        elif e.kind == "run_end":
            return e.time_s, "run_end"
    return None


def _segment_end(events: Sequence[Event], index: int, after_s: float, before_s: float) -> Event | None:
    """The ``segment_end`` event of segment ``index`` between its start and the next segment's, if any."""
    for e in events:
        if e.kind != "segment_end" or not math.isfinite(e.time_s) or not after_s <= e.time_s < before_s:
            continue
        if isinstance(e.data, dict) and e.data.get("index") == index:
            return e
    return None


def segments_from_events(events: Sequence[Event], log_end_s: float, dt_s: float = 1e-3) -> list[Segment]:
    """The segments recorded by ``segment`` and ``segment_end`` events; ``dt_s`` is the control period
    (a segment_end is written with the segment's last row) and ``log_end_s`` ends a last segment
    the run never ended.

    An event whose data is damaged still gives a segment: its index, name, kind and planned
    duration are read back from the event's message, and :attr:`Segment.note` says what was lost.
    """
    starts = [e for e in events if e.kind == "segment" and math.isfinite(e.time_s)]
    out: list[Segment] = []
    for k, e in enumerate(starts):
        d = e.data if isinstance(e.data, dict) else {}
        note = ""
        if "_undecodable" in d or "_truncated" in d:
            note = "event data " + ("undecodable" if "_undecodable" in d else "truncated when written")
            m = _SEGMENT_MESSAGE.match(e.message)
            d = (
                {"index": int(m[1]), "name": m[2], "kind": m[3], "duration_s": float(m[4])}
                if m
                else {k2: v for k2, v in d.items() if k2 in ("index", "name", "kind", "duration_s")}
            )
            note += "; index, name, kind and duration read from the message, parameters lost" if m else ""
        index = _number(d.get("index"))
        seg_index = int(index) if index is not None else k
        next_start = starts[k + 1].time_s if k + 1 < len(starts) else math.inf
        end = _segment_end(events, seg_index, e.time_s, next_start)
        results: dict[str, Any] = {}
        if end is not None:
            t_end, ended_by = end.time_s + dt_s, "segment_end"
            results = {key: v for key, v in end.data.items() if key not in ("index", "name")}
        elif k + 1 < len(starts):
            t_end, ended_by = next_start, "next segment"
        else:
            stop = _run_stop(events, e.time_s)
            t_end, ended_by = stop if stop is not None else (log_end_s, "end of log")
        comp = d.get("speed_compensation")
        params = d.get("parameters")
        out.append(
            Segment(
                index=seg_index,
                name=str(d.get("name", f"segment {k}")),
                kind=str(d.get("kind", "unknown")),
                t_start_s=float(e.time_s),
                t_end_s=float(max(t_end, e.time_s)),
                planned_duration_s=_number(d.get("duration_s")),
                speed_compensation=comp if isinstance(comp, bool) else None,
                parameters=dict(params) if isinstance(params, dict) else {},
                max_frequency_Hz=_number(d.get("max_frequency_Hz")),
                ended_by=ended_by,
                results=results,
                note=note,
            )
        )
    return out


def segment_codes(time_s: np.ndarray, segments: Sequence[Segment], dt_s: float) -> np.ndarray:
    """For each row time, the index of the segment holding it, or :data:`OUTSIDE` (-1).

    Row boundaries sit half a control period before each segment's start and end: the row whose
    time is a segment's start time is its first row, and rounding of the time column cannot move
    a row across a boundary.
    """
    codes = np.full(np.shape(time_s), OUTSIDE, dtype=np.int32)
    if not segments:
        return codes
    half = 0.5 * dt_s
    ordered = sorted(segments, key=lambda s: s.t_start_s)
    starts = np.array([s.t_start_s - half for s in ordered])
    ends = np.array([s.t_end_s - half for s in ordered])
    which = np.searchsorted(starts, time_s, side="right") - 1
    inside = (which >= 0) & (time_s < ends[np.clip(which, 0, None)])
    indices = np.array([s.index for s in ordered], dtype=np.int32)
    codes[inside] = indices[which[inside]]
    return codes


def _open_h5(path: Path) -> tuple[h5py.File, bool]:
    """The file opened read-only, and whether SWMR-read mode was needed (writer never closed it)."""
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    try:
        hdf5 = h5py.is_hdf5(path)
    except OSError as exc:
        raise LogError(f"{path}: cannot be read: {exc}") from exc
    if not hdf5:
        raise LogFormatError(f"{path}: not an HDF5 file, so not a rig log (no HDF5 signature)")
    try:
        return h5py.File(path, "r"), False
    except Exception as exc:  # noqa: BLE001 - HDF5 refusing a damaged file is not always an OSError
        first = _short(exc)
    if "unable to lock file" in first:
        raise LogError(
            f"{path}: locked by another process (a writer creating it, or holding it open outside "
            f"SWMR mode); try again in a moment"
        )
    left_open = "already open for write" in first or "consistency flags" in first
    if not left_open and not ("truncated file" in first and _marked_swmr_writing(path)):
        what = "truncated" if "truncated" in first else "damaged or unreadable"
        raise LogFormatError(f"{path}: HDF5 file is {what}: {first}")
    try:  # the writer's SWMR session was not closed: crashed, killed, lost its disk, or still running
        return h5py.File(path, "r", swmr=True), True
    except Exception as exc:  # noqa: BLE001
        raise LogFormatError(
            f"{path}: HDF5 file left open by its writer cannot be read (truncated or damaged): {_short(exc)}"
        ) from exc


def _marked_swmr_writing(path: Path) -> bool:
    """True when the superblock (version 3, at the start of the file) says an SWMR writer has the file
    open: HDF5 then skips its end-of-file check in SWMR-read mode, since a writer that lost its disk
    may have allocated more than reached it."""
    try:
        with path.open("rb") as fh:
            head = fh.read(12)
    except OSError:
        return False
    return len(head) == 12 and head[:8] == b"\x89HDF\r\n\x1a\n" and head[8] >= 3 and bool(head[11] & 0b100)


def _short(exc: BaseException) -> str:
    """An exception in one line (HDF5's messages run over several)."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 300 else text[:297] + "..."


def _channel_infos(path: Path, group: h5py.Group) -> tuple[ChannelInfo, ...]:
    try:
        table = group[fmt.CHANNEL_TABLE][()]
        return tuple(
            ChannelInfo(fmt.attr_text(r["name"]), fmt.attr_text(r["unit"]), fmt.attr_text(r["description"]))
            for r in table
        )
    except Exception as exc:  # noqa: BLE001 - whatever HDF5 raises for a damaged table
        raise LogFormatError(
            f"{path}: rig log is damaged: no readable {group.name}/{fmt.CHANNEL_TABLE} ({_short(exc)})"
        ) from exc


@contextlib.contextmanager
def damaged(path: Path, part: str) -> Iterator[None]:
    """Turn whatever a damaged file makes h5py, numpy or json raise while reading ``part`` into a
    LogFormatError that names the file and the part (errors of our own pass through)."""
    try:
        yield
    except RigError:
        raise
    except Exception as exc:  # noqa: BLE001 - OSError, KeyError, ValueError, UnicodeDecodeError, ...
        raise LogFormatError(f"{path}: rig log is damaged: {part} cannot be read ({_short(exc)})") from exc


@dataclass(frozen=True)
class Overview:
    """A log as far as it can be read (:meth:`Log.overview`): None for a part that could not be."""

    metadata: dict[str, Any]
    events: list[Event] | None
    segments: list[Segment] | None
    rate_Hz: float | None
    duration_s: float | None
    problems: list[Problem]


class Log:
    """An open rig log. Use as a context manager, or call :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.file, self.swmr = _open_h5(self.path)
        try:
            with damaged(self.path, "its layout"):
                self._cache: dict[str, Any] = {}
                self._check_format()
                self.channel_info = _channel_infos(self.path, self.file[fmt.CONTROL_GROUP])
                self.truth_info = (
                    _channel_infos(self.path, self.file[fmt.TRUTH_GROUP]) if fmt.TRUTH_GROUP in self.file else ()
                )
                self.rows = self._valid_rows()
        except BaseException:
            self.close()
            raise

    # --- what the file is ------------------------------------------------------------------------------
    def _check_format(self) -> None:
        attrs = self.file.attrs
        name = fmt.attr_text(attrs["format"]) if "format" in attrs else None
        if name != fmt.FORMAT_NAME:
            raise LogFormatError(
                f"{self.path}: an HDF5 file but not a rig log (root attribute 'format' is "
                f"{name!r}, expected {fmt.FORMAT_NAME!r})"
            )
        version = int(attrs.get("format_version", -1))
        self.format_version = version
        if version > fmt.FORMAT_VERSION or version < 1:
            raise LogFormatError(
                f"{self.path}: rig log format version {version}; this reader knows 1 to "
                f"{fmt.FORMAT_VERSION} (update rig)"
            )
        for item in (
            f"{fmt.CONTROL_GROUP}/{fmt.DATA}",
            f"{fmt.CONTROL_GROUP}/{fmt.CHANNEL_TABLE}",
            fmt.EVENTS,
            fmt.PROVENANCE,
            fmt.STATUS,
        ):
            if item not in self.file:
                raise LogFormatError(f"{self.path}: rig log is damaged: /{item} is missing")

    def _status(self) -> dict[str, Any]:
        if "status" not in self._cache:
            with damaged(self.path, f"/{fmt.STATUS}"):
                self._cache["status"] = fmt.decode_status(self.file[fmt.STATUS][0])
        return self._cache["status"]

    @property
    def status(self) -> str:
        """As stored: "running" means the writer never closed the log (crash, kill, or still writing);
        "failed" that the log was lost during the run (disk full, I/O error)."""
        return self._status()["status"]

    @property
    def reason(self) -> str:
        return self._status()["reason"]

    @property
    def closed(self) -> bool:
        """True when the writer closed the log with a final status (which may be "failed")."""
        try:
            return self.status in fmt.FINAL_STATUSES
        except LogFormatError:
            return False

    @property
    def lost(self) -> str:
        """Why the log was lost during the run ("log lost (...)", or the writer's error), or "" if it was not."""
        try:
            st = self._status()
        except LogFormatError:
            return ""
        if st["status"] == fmt.STATUS_FAILED:
            return st["reason"] or "log lost (no reason recorded)"
        if st["writer_error"] and st["status"] != fmt.STATUS_RUNNING:
            return f"{fmt.LOST_PREFIX} (the writer failed: {st['writer_error']})"
        return ""

    @property
    def verified(self) -> bool:
        """True when the log carries checksums (format 2 on) and was closed (or is a recovered copy), so
        :attr:`problems` checks it."""
        return (self.closed or self.recovered) and self.format_version >= fmt.CHECKSUMS_SINCE

    @property
    def metadata_checked(self) -> bool:
        """True when :attr:`problems` compared the metadata with checksums the writer wrote (a log lost
        during its run may have none: its writer could not write them)."""
        try:
            return self.verified and bool(self._status()[fmt.DIGEST_FIELD])
        except LogFormatError:
            return False

    @property
    def problems(self) -> list[Problem]:
        """What is damaged: chunks whose Fletcher-32 fails (named by their rows), metadata that no longer
        matches the checksums written at close, parts HDF5 cannot read. Empty for an intact log.

        A log that was never closed is not checked (a live writer rewrites its last chunk and its
        status); neither is one of format version 1, which has no checksums. Every chunk is read
        (not decompressed) once, at the first call."""
        if "problems" not in self._cache:
            self._cache["problems"] = self._check()
        return list(self._cache["problems"])

    def _check(self) -> list[Problem]:
        try:
            st = self._status()
        except LogFormatError as exc:
            return [Problem(f"/{fmt.STATUS}", f"cannot be read ({_short(exc.__cause__ or exc)})")]
        known = (fmt.STATUS_RUNNING, fmt.STATUS_RECOVERED, *fmt.FINAL_STATUSES)
        if st["status"] not in known:
            return [
                Problem(f"/{fmt.STATUS}", f"status {st['status']!r} is none a writer writes: the record is damaged")
            ]
        if st["status"] == fmt.STATUS_RUNNING and st[fmt.DIGEST_FIELD]:
            return [Problem(f"/{fmt.STATUS}", "says running but holds the checksum written at close: it is damaged")]
        if not self.verified:
            return []
        out: list[Problem] = []
        if not st[fmt.DIGEST_FIELD]:
            if st["status"] != fmt.STATUS_FAILED:  # a lost log may have lost the disk before its checksum
                out.append(Problem(f"/{fmt.STATUS}", "no metadata checksum: the writer did not finish closing the log"))
        else:
            out += metadata_problems(self.file, st[fmt.DIGEST_FIELD], st[fmt.PARTS_FIELD])
        for group in (fmt.CONTROL_GROUP, fmt.TRUTH_GROUP):
            if group not in self.file:
                continue
            try:
                ds = self._dataset(group)
                n = ds.shape[0]
            except Exception as exc:  # noqa: BLE001 - damage HDF5 reports in its own words
                out.append(Problem(f"/{group}/{fmt.DATA}", f"cannot be read ({_short(exc)})"))
                continue
            if st["status"] == fmt.STATUS_FAILED:  # a write failed: chunks past the status' rows never made it
                n = min(n, st["rows"])
            elif n != st["rows"]:
                out.append(Problem(ds.name, f"holds {n} rows where the status says {st['rows']}"))
            out += chunk_problems(ds, n)
        return out

    @property
    def complete(self) -> bool:
        """True only when nothing of the run's record is missing or damaged: the writer closed the log
        with a final status other than "failed", no row was dropped and, for a log with checksums,
        every chunk and the metadata check (:attr:`problems`)."""
        if not self.closed or self.lost:
            return False
        if self._status()["dropped_rows"]:
            return False
        return not self.problems

    @property
    def recovered(self) -> bool:
        try:
            return self.status == fmt.STATUS_RECOVERED
        except LogFormatError:
            return False

    @property
    def condition(self) -> str:
        """ "complete", "incomplete" (never closed, a recovered copy, rows dropped), "lost" (the writer
        failed: status "failed") or "damaged" (:attr:`problems`)."""
        if self.problems:
            return "damaged"
        if self.lost:
            return "lost"
        return "complete" if self.complete else "incomplete"

    @property
    def incomplete_note(self) -> str:
        """Why the log is not complete, in words; empty for a complete log."""
        if self.complete:
            return ""
        problems = self.problems
        if problems:
            return f"the file is damaged: {'; '.join(map(str, problems[:5]))}" + (
                f"; and {len(problems) - 5} more" if len(problems) > 5 else ""
            )
        if self.lost:
            return (
                f"{self.lost}: only its first {self.rows} rows reached the disk, the rest of the run was not recorded"
            )
        if self.recovered:
            return "a recovered copy: rows up to the original's last flush; the end of the run is missing"
        if self.closed:
            st = self._status()
            return f"{st['dropped_rows']} rows were dropped (the writer's queue overflowed): see the overflow events"
        return (
            "the writer never closed this log (crash or kill, or the run is still going): rows up to "
            "its last flush are readable; 'rig log recover' writes a clean copy"
        )

    # --- data --------------------------------------------------------------------------------------------
    def _dataset(self, group: str) -> h5py.Dataset:
        return self.file[group][fmt.DATA]

    def _valid_rows(self) -> int:
        n = self._dataset(fmt.CONTROL_GROUP).shape[0]
        if self.closed and self.status != fmt.STATUS_FAILED:
            return n
        if self.closed:  # lost: only the rows its status counts reached the disk, the rest are fill
            n = min(n, int(self._status()["rows"]))
        if fmt.TRUTH_GROUP in self.file:
            n = min(n, self._dataset(fmt.TRUTH_GROUP).shape[0])
        names = [c.name for c in self.channel_info]
        col = names.index(fmt.TIME_CHANNEL) if fmt.TIME_CHANNEL in names else None
        ds = self._dataset(fmt.CONTROL_GROUP)
        step = ds.chunks[0] if ds.chunks else 4096
        while n > 0:  # drop trailing rows an interrupted write left unwritten (NaN time, the fill value)
            lo = max(0, n - step)
            try:
                block = ds[lo:n]
            except OSError:  # a chunk the crash left unreadable: keep what precedes it
                n = lo
                continue
            t = block[:, col] if col is not None else np.where(np.all(np.isnan(block), axis=1), np.nan, 0.0)
            good = np.flatnonzero(~np.isnan(t))
            if good.size:
                return lo + int(good[-1]) + 1
            n = lo
        return 0

    def refresh(self) -> int:
        """See rows and events a live writer has flushed since opening; returns the row count."""
        if self.swmr:
            for name in (f"{fmt.CONTROL_GROUP}/{fmt.DATA}", f"{fmt.TRUTH_GROUP}/{fmt.DATA}", fmt.EVENTS, fmt.STATUS):
                if name in self.file:
                    self.file[name].refresh()
            self._cache.clear()
            self.rows = self._valid_rows()
        return self.rows

    def _read(self, group: str, infos: Sequence[ChannelInfo]) -> dict[str, Channel]:
        if group not in self._cache:
            try:
                block = self._dataset(group)[: self.rows]
            except OSError as exc:
                raise LogFormatError(f"{self.path}: cannot read /{group}/{fmt.DATA}: {exc}") from exc
            self._cache[group] = {
                c.name: Channel(c.name, block[:, i], c.unit, c.description) for i, c in enumerate(infos)
            }
        return self._cache[group]

    @property
    def channels(self) -> Mapping[str, Channel]:
        """Control-rate channels by name (whole log read at first use; see :meth:`iter_chunks`)."""
        return self._read(fmt.CONTROL_GROUP, self.channel_info)

    @property
    def truth(self) -> Mapping[str, Channel]:
        """Simulator truth channels by name; empty when the run had none."""
        return self._read(fmt.TRUTH_GROUP, self.truth_info) if self.truth_info else {}

    def iter_chunks(
        self, names: Sequence[str] | None = None, rows: int = 65536, truth: bool = False
    ) -> Iterator[dict[str, np.ndarray]]:
        """Successive blocks of at most ``rows`` rows as {name: values}, for logs too large to load."""
        group, infos = (fmt.TRUTH_GROUP, self.truth_info) if truth else (fmt.CONTROL_GROUP, self.channel_info)
        if truth and not infos:
            raise LogError(f"{self.path}: this log has no truth channels")
        index = {c.name: i for i, c in enumerate(infos)}
        wanted = list(index) if names is None else list(names)
        unknown = [n for n in wanted if n not in index]
        if unknown:
            raise LogError(f"{self.path}: no channel(s) {', '.join(unknown)} (known: {', '.join(index)})")
        ds = self._dataset(group)
        cols = [index[n] for n in wanted]
        for lo in range(0, self.rows, max(1, rows)):
            try:
                block = ds[lo : min(self.rows, lo + rows)]
            except OSError as exc:
                raise LogFormatError(f"{self.path}: cannot read rows {lo}.. of /{group}/{fmt.DATA}: {exc}") from exc
            yield {n: block[:, c] for n, c in zip(wanted, cols, strict=True)}

    # --- segments and rows by time ------------------------------------------------------------------------
    @property
    def dt_s(self) -> float:
        """The nominal control period 1 / rate_Hz."""
        return 1.0 / self.rate_Hz

    def _time_col(self) -> int | None:
        names = [c.name for c in self.channel_info]
        return names.index(fmt.TIME_CHANNEL) if fmt.TIME_CHANNEL in names else None

    def _end_time_s(self) -> float:
        """Just after the last row: its time plus one period (the end of a segment the run never ended)."""
        col = self._time_col()
        if self.rows == 0 or col is None:
            return 0.0
        with damaged(self.path, f"the last row of /{fmt.CONTROL_GROUP}/{fmt.DATA}"):
            return float(self._dataset(fmt.CONTROL_GROUP)[self.rows - 1, col]) + self.dt_s

    def segments(self) -> list[Segment]:
        """The run's segments in the order they ran (see :class:`Segment`); [] when none was recorded.

        Raises :class:`LogFormatError` when the events table cannot be read, since the segments are
        then unknown (the rows still read: pass ``segments=()`` to :meth:`iter_rows` or :meth:`frame`).
        """
        if "segments" not in self._cache:
            self._cache["segments"] = segments_from_events(self.events, self._end_time_s(), self.dt_s)
        return list(self._cache["segments"])

    def segment(self, key: int | str | Segment) -> Segment:
        """One segment by its index, or by its name when the name is unique in the run."""
        if isinstance(key, Segment):
            return key
        segs = self.segments()
        listing = ", ".join(f"{s.index} {s.name!r}" for s in segs) or "none recorded"
        if isinstance(key, (int, np.integer)) and not isinstance(key, bool):
            found = [s for s in segs if s.index == int(key)]
        else:
            found = [s for s in segs if s.name == str(key)]
            if len(found) > 1:
                raise LogError(
                    f"{self.path}: {len(found)} segments are named {str(key)!r} (indices "
                    f"{', '.join(str(s.index) for s in found)}); give the index"
                )
        if not found:
            raise LogError(f"{self.path}: no segment {key!r} in this log (segments: {listing})")
        return found[0]

    def _time_nonmonotonic(self) -> bool:
        """True when the writer recorded that the time column went backwards somewhere."""
        try:
            return any(e.kind == "log" and e.message.startswith("time went backwards") for e in self.events)
        except LogFormatError:
            return False  # unknown: bisection may then miss rows only where time went backwards

    def _time_block(self, k: int, step: int) -> np.ndarray:
        cache = self._cache.setdefault("time_blocks", {})
        if (k, step) not in cache:
            if len(cache) > 64:
                cache.clear()
            col = self._time_col()
            lo = k * step
            cache[(k, step)] = self._dataset(fmt.CONTROL_GROUP)[lo : min(self.rows, lo + step), col]
        return cache[(k, step)]

    def row_at(self, t_s: float) -> int:
        """The first row whose time is at least ``t_s`` (``rows`` if none), reading a few chunks of the
        time column, not the whole log: first the chunk where the nominal rate puts ``t_s`` (rows
        1 / rate_Hz apart from time 0), then a bisection over chunks if the time base has gaps."""
        if self._time_col() is None:
            raise LogError(f"{self.path}: this log has no '{fmt.TIME_CHANNEL}' channel: rows cannot be found by time")
        if self.rows == 0:
            return 0
        ds = self._dataset(fmt.CONTROL_GROUP)
        step = ds.chunks[0] if ds.chunks else 4096
        blocks = -(-self.rows // step)
        guess = min(max(math.floor(t_s * self.rate_Hz), 0), self.rows - 1) // step if math.isfinite(t_s) else 0
        try:
            found = self._row_in_block(t_s, guess, step, blocks)
        except OSError:
            found = None  # an unreadable chunk near the guess: the bisection may still get there
        if found is not None:
            return min(found, self.rows)
        lo, hi = 0, blocks
        try:
            while lo < hi:  # the first block whose first time is >= t_s
                mid = (lo + hi) // 2
                if self._time_block(mid, step)[0] < t_s:
                    lo = mid + 1
                else:
                    hi = mid
            if lo == 0:
                return 0
            block = self._time_block(lo - 1, step)
        except OSError as exc:
            raise LogFormatError(
                f"{self.path}: cannot read the time column near {t_s:g} s of /{fmt.CONTROL_GROUP}/{fmt.DATA}: {exc}"
            ) from exc
        return (lo - 1) * step + int(np.searchsorted(block, t_s, side="left"))

    def _row_in_block(self, t_s: float, k: int, step: int, blocks: int) -> int | None:
        """The first row with time >= t_s if block k (or the edge with a neighbour) holds it, else None."""
        block = self._time_block(k, step)
        if block[0] < t_s <= block[-1]:
            return k * step + int(np.searchsorted(block, t_s, side="left"))
        if block[0] >= t_s and (k == 0 or self._time_block(k - 1, step)[-1] < t_s):
            return k * step
        if block[-1] < t_s and (k == blocks - 1 or self._time_block(k + 1, step)[0] >= t_s):
            return (k + 1) * step
        return None

    def time_window(
        self, segment: int | str | Segment | None, t_from_s: float | None, t_to_s: float | None
    ) -> tuple[float, float] | None:
        """The time window [a, b) in run time that a segment and a from/to range select together
        (their intersection); None when neither is given (all rows)."""
        if segment is None and t_from_s is None and t_to_s is None:
            return None
        a, b = -math.inf, math.inf
        if segment is not None:
            seg = self.segment(segment)
            a, b = seg.t_start_s, seg.t_end_s
        if t_from_s is not None:
            a = max(a, float(t_from_s))
        if t_to_s is not None:
            b = min(b, float(t_to_s))
        if math.isnan(a) or math.isnan(b):
            raise SelectionError(f"{self.path}: time range {t_from_s!r} to {t_to_s!r} is not a number")
        if t_from_s is not None and t_to_s is not None and float(t_to_s) <= float(t_from_s):
            raise SelectionError(f"{self.path}: empty time range: from {t_from_s:g} s is not before to {t_to_s:g} s")
        return a, b

    def iter_rows(
        self,
        channels: Sequence[str] | None = None,
        *,
        segment: int | str | Segment | None = None,
        t_from_s: float | None = None,
        t_to_s: float | None = None,
        decimate: int = 1,
        rows: int = BLOCK_ROWS,
        truth: bool = False,
        segments: Sequence[Segment] | None = None,
    ) -> Iterator[dict[str, np.ndarray]]:
        """The rows asked for, in blocks of at most ``rows`` rows as {name: values}.

        Each block holds ``time`` (from the control channels, also for truth), the channels asked
        for, :data:`ROW_COLUMN` (row numbers in the log) and :data:`SEGMENT_COLUMN` (the segment
        index of each row, -1 outside any segment). A segment and a time range select rows whose
        time lies in [start, end) of both, with boundaries half a control period early (see
        :func:`segment_codes`); ``decimate`` keeps every k-th selected row, counted from the first,
        without filtering. Only the row range asked for is read, chunk by chunk. ``segments``
        replaces the log's own segment table (``()`` for a log whose events cannot be read).
        """
        if isinstance(decimate, bool) or not isinstance(decimate, (int, np.integer)) or decimate < 1:
            raise SelectionError(f"{self.path}: decimate = {decimate!r}: must be a whole number >= 1")
        group, infos = (fmt.TRUTH_GROUP, self.truth_info) if truth else (fmt.CONTROL_GROUP, self.channel_info)
        if truth and not infos:
            raise LogError(f"{self.path}: this log has no truth channels")
        index = {c.name: i for i, c in enumerate(infos)}
        wanted = [c.name for c in infos] if channels is None else list(dict.fromkeys(channels))
        if truth:  # time comes with every block; naming it among truth channels is not an error
            wanted = [n for n in wanted if n != fmt.TIME_CHANNEL]
        unknown = [n for n in wanted if n not in index]
        if unknown:
            raise LogError(f"{self.path}: no channel(s) {', '.join(unknown)} (known: {', '.join(index)})")
        clash = [n for n in (SEGMENT_COLUMN, ROW_COLUMN) if n in index]
        if clash:
            raise LogError(f"{self.path}: channel name(s) {', '.join(clash)} clash with the row blocks' own columns")
        tcol = self._time_col()
        window = self.time_window(segment, t_from_s, t_to_s)
        if tcol is None and window is not None:
            raise LogError(f"{self.path}: this log has no '{fmt.TIME_CHANNEL}' channel: rows cannot be chosen by time")
        segs = self.segments() if segments is None else list(segments)
        half = 0.5 * self.dt_s
        lo, hi = 0, self.rows
        if window is not None and not self._time_nonmonotonic():  # else: scan every row, test each time
            lo = self.row_at(window[0] - half) if math.isfinite(window[0]) else 0
            hi = self.row_at(window[1] - half) if math.isfinite(window[1]) else self.rows
        control, data = self._dataset(fmt.CONTROL_GROUP), self._dataset(group)
        cols = [index[n] for n in wanted]
        step = control.chunks[0] if control.chunks else 4096
        span = max(step, (max(1, rows) // step) * step)  # blocks end on chunk boundaries: no chunk read twice
        taken = 0  # rows selected so far, before decimation: every k-th of them is kept
        a = lo
        while a < hi:
            b = min(hi, (a // span + 1) * span)
            try:
                block = data[a:b]
                t = (block[:, tcol] if not truth else control[a:b, tcol]) if tcol is not None else None
            except OSError as exc:
                raise LogFormatError(f"{self.path}: cannot read rows {a}..{b} of /{group}/{fmt.DATA}: {exc}") from exc
            keep = np.arange(b - a)
            if window is not None and t is not None:
                keep = np.flatnonzero((t >= window[0] - half) & (t < window[1] - half))
            if decimate > 1:
                selected = keep.size
                keep = keep[(np.arange(selected) + taken) % decimate == 0]
                taken += selected
            first, a = a, b
            if not keep.size:
                continue
            out: dict[str, np.ndarray] = {}
            if t is not None:
                out[fmt.TIME_CHANNEL] = t[keep]
            for n, c in zip(wanted, cols, strict=True):
                if n not in out:
                    out[n] = block[keep, c]
            out[ROW_COLUMN] = keep.astype(np.int64) + first
            out[SEGMENT_COLUMN] = (
                segment_codes(out[fmt.TIME_CHANNEL], segs, self.dt_s)
                if t is not None
                else np.full(keep.size, OUTSIDE, dtype=np.int32)
            )
            yield out

    def frame(
        self,
        channels: Sequence[str] | None = None,
        segment: int | str | Segment | None = None,
        t_from_s: float | None = None,
        t_to_s: float | None = None,
        decimate: int = 1,
        *,
        truth: bool = False,
        segments: Sequence[Segment] | None = None,
    ) -> pd.DataFrame:
        """The rows asked for (see :meth:`iter_rows`) as a pandas DataFrame.

        Columns: ``time`` (s), ``segment`` (index, -1 outside any segment), then the channels
        under their plain names; the index is the row number in the log. ``df.attrs`` holds
        ``units`` and ``descriptions`` per column, ``source`` (the log's path), ``segments``
        (the log's segment table as dicts) and ``selection`` (the arguments).
        """
        import pandas as pd

        infos = self.truth_info if truth else self.channel_info
        segs = self.segments() if segments is None else list(segments)
        blocks = list(
            self.iter_rows(
                channels,
                segment=segment,
                t_from_s=t_from_s,
                t_to_s=t_to_s,
                decimate=decimate,
                truth=truth,
                segments=segs,
            )
        )
        names = [c.name for c in infos] if channels is None else list(dict.fromkeys(channels))
        order = [fmt.TIME_CHANNEL, SEGMENT_COLUMN] if self._time_col() is not None else [SEGMENT_COLUMN]
        order += [n for n in names if n not in order]
        empty = {n: np.empty(0, dtype=np.int32 if n == SEGMENT_COLUMN else np.float64) for n in order}
        columns = {n: np.concatenate([b[n] for b in blocks]) if blocks else empty[n] for n in order}
        rows = np.concatenate([b[ROW_COLUMN] for b in blocks]) if blocks else np.empty(0, dtype=np.int64)
        df = pd.DataFrame(columns, index=pd.Index(rows, name=ROW_COLUMN))
        units = {c.name: c.unit for c in infos}
        described = {c.name: c.description for c in infos}
        for c in self.channel_info:  # time comes from the control channels, also for truth
            if c.name == fmt.TIME_CHANNEL:
                units[c.name], described[c.name] = c.unit, c.description
        units[SEGMENT_COLUMN] = "1"
        described[SEGMENT_COLUMN] = SEGMENT_DESCRIPTION
        df.attrs.update(
            units={n: units[n] for n in order},
            descriptions={n: described[n] for n in order},
            source=str(self.path),
            segments=[sg.to_dict() for sg in segs],
            selection={
                "segment": None if segment is None else self.segment(segment).index,
                "t_from_s": t_from_s,
                "t_to_s": t_to_s,
                "decimate": decimate,
                "truth": truth,
            },
        )
        return df

    @property
    def events(self) -> list[Event]:
        """The events table as :class:`rig.stream.Event` objects, in the order they were written."""
        try:
            table = self.file[fmt.EVENTS][()]
            n = len(table)
            while n and not table[n - 1]["kind"]:  # rows an interrupted write left as fill (empty kind)
                n -= 1
            return [fmt.decode_event(r) for r in table[:n]]
        except Exception as exc:  # noqa: BLE001 - a damaged table: OSError (checksum), ValueError, ...
            raise LogFormatError(f"{self.path}: cannot read /{fmt.EVENTS}: {_short(exc)}") from exc

    # --- provenance --------------------------------------------------------------------------------------
    @property
    def rate_Hz(self) -> float:
        with damaged(self.path, f"/{fmt.CONTROL_GROUP} attribute rate_Hz"):
            return float(self.file[fmt.CONTROL_GROUP].attrs["rate_Hz"])

    @property
    def time_offset_s(self) -> float | None:
        """The clock's reading at this log's time 0 (for a campaign's test: where the loop's clock stood
        when the test began); None for a log written before logs had their own time base, whose time
        column is the loop's clock and need not start at 0."""
        with damaged(self.path, "the root attribute time_offset_s"):
            value = self.file.attrs.get("time_offset_s")
        if value is None:
            return None
        value = float(value)
        return value if math.isfinite(value) else None

    @property
    def duration_s(self) -> float:
        """Time from the first to the last row (from the time column)."""
        if self.rows == 0:
            return 0.0
        names = [c.name for c in self.channel_info]
        if fmt.TIME_CHANNEL not in names:
            return self.rows / self.rate_Hz
        ds, col = self._dataset(fmt.CONTROL_GROUP), names.index(fmt.TIME_CHANNEL)
        with damaged(self.path, f"the time column of /{fmt.CONTROL_GROUP}/{fmt.DATA}"):
            return float(ds[self.rows - 1, col] - ds[0, col])

    @property
    def run_info(self) -> RunInfo:
        """The caller's description of the run, exactly as given to the writer."""
        with damaged(self.path, f"/{fmt.PROVENANCE}"):
            g = self.file[fmt.PROVENANCE]
            a = g.attrs
            return RunInfo(
                **{k: fmt.attr_text(a[k]) for k in RunInfo.text_fields()},
                procedure_text=self._text(g, "procedure_text"),
                config_text=self._text(g, "config_text"),
                config_parsed=json.loads(self._text(g, "config_parsed")),
                parameters=json.loads(self._text(g, "parameters")),
                seed=int(a["seed"]) if bool(a["seed_set"]) else None,
                rate_Hz=float(a["rate_Hz"]),
            )

    @staticmethod
    def _text(group: h5py.Group, name: str) -> str:
        return fmt.attr_text(group[name][()])

    @property
    def metadata(self) -> dict[str, Any]:
        """Everything known about the run: root attributes, provenance, libraries, caller's RunInfo, and
        whether the record is complete (``complete``, ``condition``, ``problems`` as text)."""
        with damaged(self.path, "the root attributes"):
            out: dict[str, Any] = {k: _plain(v) for k, v in self.file.attrs.items()}
        out.update(self._status())
        with damaged(self.path, f"/{fmt.PROVENANCE}"):
            g = self.file[fmt.PROVENANCE]
            out.update({k: _plain(v) for k, v in g.attrs.items() if k not in ("seed", "seed_set")})
            info = self.run_info
            out.update(
                seed=info.seed,
                procedure_text=info.procedure_text,
                config_text=info.config_text,
                config_parsed=info.config_parsed,
                parameters=info.parameters,
            )
            out["libraries"] = {k: _plain(v) for k, v in g[fmt.LIBRARIES].attrs.items()}
        out["complete"] = self.complete
        out["condition"] = self.condition
        out["problems"] = [str(p) for p in self.problems]
        return out

    def overview(self) -> Overview:
        """What ``rig log info`` shows, each part read on its own: a part a damaged file no longer
        yields is left out (None, or missing from ``metadata``) and named in ``problems``, after
        the damage :attr:`problems` found. Never raises for a damaged file."""
        problems = list(self.problems)
        seen = {p.part for p in problems}

        def take(part: str, read: Any) -> Any:
            try:
                return read()
            except Exception as exc:  # noqa: BLE001 - damage shows as any exception; it is reported, not raised
                if part not in seen:
                    seen.add(part)
                    problems.append(Problem(part, f"cannot be read ({_short(exc.__cause__ or exc)})"))
                return None

        md: dict[str, Any] = {}
        md.update(take("/ (root attributes)", lambda: {k: _plain(v) for k, v in self.file.attrs.items()}) or {})
        md.update(take(f"/{fmt.STATUS}", self._status) or {})
        prov = f"/{fmt.PROVENANCE}"
        md.update(
            take(prov, lambda: {k: _plain(v) for k, v in self.file[fmt.PROVENANCE].attrs.items() if k != "seed_set"})
            or {}
        )
        info = take(prov, lambda: self.run_info)
        if info is not None:
            md.update(
                seed=info.seed,
                procedure_text=info.procedure_text,
                config_text=info.config_text,
                config_parsed=info.config_parsed,
                parameters=info.parameters,
            )
        libs = take(
            f"{prov}/{fmt.LIBRARIES}",
            lambda: {k: _plain(v) for k, v in self.file[fmt.PROVENANCE][fmt.LIBRARIES].attrs.items()},
        )
        if libs is not None:
            md["libraries"] = libs
        events = take(f"/{fmt.EVENTS}", lambda: self.events)
        segments = take(f"/{fmt.EVENTS}", self.segments) if events is not None else None
        rate = take(f"/{fmt.CONTROL_GROUP}", lambda: self.rate_Hz)
        duration = take(f"/{fmt.CONTROL_GROUP}/{fmt.DATA} (time column)", lambda: self.duration_s)
        return Overview(md, events, segments, rate, duration, problems)

    def close(self) -> None:
        """Close the file; HDF5 failing to close a damaged file it only read loses nothing, so that is not raised."""
        with contextlib.suppress(Exception):
            self.file.close()

    def __enter__(self) -> Log:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _plain(value: Any) -> Any:
    """An attribute value as a plain Python value (str, int, float, bool, list)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.dtype.kind in "OSU" else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def open_log(path: str | Path) -> Log:
    """Open a rig log for reading (see :class:`Log`)."""
    return Log(path)
