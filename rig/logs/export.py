"""A log's rows in the files engineers open: CSV, Parquet, MATLAB MAT v5 and ASAM MDF4.

Every format holds the same columns: ``time`` (s), ``segment`` (the index of the procedure
segment each row belongs to, -1 outside any) and the channels asked for, each with its unit and
description, plus the log's provenance and segment table. Rows come from
:meth:`rig.logs.reader.Log.iter_rows` (one segment, a time range, every k-th row), block by
block, so CSV, Parquet and MDF4 exports never hold more than one block in memory; MAT is written
by ``scipy.io.savemat``, which needs the selected rows in memory at once.
Formats and precision are described in ``docs/log-format.md``.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import IO, Any

import numpy as np

from rig.errors import LogError, LogFormatError
from rig.logs import format as fmt
from rig.logs.reader import ROW_COLUMN, SEGMENT_COLUMN, SEGMENT_DESCRIPTION, Log, Segment, SelectionError

FORMATS = ("csv", "parquet", "mat", "mdf4")
SUFFIXES = {"csv": ".csv", "parquet": ".parquet", "mat": ".mat", "mdf4": ".mf4"}
FORMAT_OF_SUFFIX = {".csv": "csv", ".parquet": "parquet", ".pq": "parquet", ".mat": "mat", ".mf4": "mdf4"}
CSV_DIGITS = 9  # significant digits: float32 round-trips exactly, and 1e-9 of full scale is below any ADC's step
MAT_NAME_MAX = 63  # MATLAB's namelengthmax
MAT_RESERVED = ("rig", SEGMENT_COLUMN)  # MAT variables that are not channels


@dataclass(frozen=True)
class Selection:
    """Which rows and channels to export (see :meth:`rig.logs.reader.Log.iter_rows`)."""

    channels: tuple[str, ...] | None = None  # None: all channels of the group
    segment: int | str | None = None
    t_from_s: float | None = None
    t_to_s: float | None = None
    decimate: int = 1
    truth: bool = False  # the simulator's truth channels instead of the measurements


@dataclass(frozen=True)
class Column:
    """One exported column: its name, unit and meaning."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class ExportResult:
    """What :func:`export_log` wrote."""

    path: Path | None  # None for a stream (standard output)
    format: str
    rows: int
    columns: tuple[Column, ...]
    warnings: tuple[str, ...] = field(default_factory=tuple)


def format_for(path: Path | None, requested: str | None) -> str:
    """The export format: the one requested, else the one the output's suffix names, else CSV."""
    if requested is not None:
        if requested not in FORMATS:
            raise SelectionError(f"export format {requested!r}: one of {', '.join(FORMATS)}")
        return requested
    if path is None:
        return "csv"
    return FORMAT_OF_SUFFIX.get(path.suffix.lower(), "csv")


def output_path(source: Path, out: Path | None, suffix: str) -> Path:
    """Where an output made from ``source`` goes: ``out``, a file named after the source inside
    ``out`` when it is a directory, or beside the source with ``suffix``."""
    beside = source.with_suffix(suffix)
    return beside if out is None else (out / beside.name if out.is_dir() else out)


def check_output(path: Path, source: Path) -> Path:
    """``path`` if a file can be written there, else a :class:`LogError` that says why (no directory,
    not a directory, read-only, or the source log itself), before any work is done."""
    parent = path.parent
    if not parent.exists():
        raise LogError(f"{path}: cannot write: directory {parent} does not exist")
    if not parent.is_dir():
        raise LogError(f"{path}: cannot write: {parent} is not a directory")
    if path.is_dir():
        raise LogError(f"{path}: cannot write: is a directory")
    if path.exists() and source.exists() and path.resolve() == source.resolve():
        raise LogError(f"{path}: is the log itself; give another output path")
    if not os.access(parent, os.W_OK):
        raise LogError(f"{path}: cannot write: directory {parent} is read-only")
    return path


def _columns(log: Log, sel: Selection) -> tuple[Column, ...]:
    """time, segment, then the channels asked for (time may be named among them, also for truth)."""
    infos = log.truth_info if sel.truth else log.channel_info
    if sel.truth and not infos:
        raise LogError(f"{log.path}: this log has no truth channels")
    known = {c.name: c for c in infos}
    names = list(known) if sel.channels is None else list(dict.fromkeys(sel.channels))
    unknown = [n for n in names if n not in known and n != fmt.TIME_CHANNEL]
    if unknown:
        raise LogError(f"{log.path}: no channel(s) {', '.join(unknown)} (known: {', '.join(known)})")
    time = next((c for c in log.channel_info if c.name == fmt.TIME_CHANNEL), None)
    cols = [] if time is None else [Column(time.name, time.unit, time.description)]
    cols.append(Column(SEGMENT_COLUMN, "1", SEGMENT_DESCRIPTION))
    cols += [Column(n, known[n].unit, known[n].description) for n in names if n != fmt.TIME_CHANNEL]
    return tuple(cols)


def provenance(log: Log, sel: Selection, segments: Sequence[Segment]) -> dict[str, Any]:
    """What an export says about where its rows came from: the log, the run, the selection."""
    md = log.metadata
    keep = (
        "test_name",
        "campaign",
        "procedure_name",
        "procedure_sha256",
        "config_sha256",
        "operator",
        "backend",
        "seed",
        "start_time_utc",
        "end_time_utc",
        "status",
        "reason",
        "software",
        "software_version",
        "git_commit",
        "format_version",
    )
    from rig.logs.provenance import software

    sw = software()
    return {
        "source_log": str(log.path),
        "source_rows": log.rows,
        "rate_Hz": log.rate_Hz,
        "complete": log.complete,
        **{k: md.get(k) for k in keep},
        "exported_by": f"{sw['software']} {sw['software_version']}",
        "selection": {
            "segment": None if sel.segment is None else log.segment(sel.segment).index,
            "t_from_s": sel.t_from_s,
            "t_to_s": sel.t_to_s,
            "decimate": sel.decimate,
            "truth": sel.truth,
            "decimation": "every k-th selected row, no filtering",
        },
        "segments": [s.to_dict() for s in segments],
    }


# --- the four writers: write(block) for each block, then close(meta), or abort() ----------------------------------


class _CsvSink:
    """One header row 'name [unit]', then one line per row: %.<digits>g floats, the segment as an integer."""

    def __init__(self, stream: IO[str], columns: Sequence[Column], digits: int) -> None:
        self.stream = stream
        self.names = [c.name for c in columns]
        self.line = ",".join("%d" if c.name == SEGMENT_COLUMN else f"%.{digits}g" for c in columns) + "\n"
        stream.write(",".join(f"{c.name} [{c.unit}]" for c in columns) + "\n")

    LINES = 4096  # rows formatted at a time: their Python floats and text stay a few MB

    def write(self, block: dict[str, np.ndarray]) -> None:
        line, n = self.line, len(block[SEGMENT_COLUMN])
        for a in range(0, n, self.LINES):
            cols = [block[name][a : a + self.LINES].tolist() for name in self.names]
            self.stream.write("".join(line % row for row in zip(*cols, strict=True)))

    def close(self, meta: dict[str, Any]) -> None:
        self.stream.flush()

    def abort(self) -> None:
        self.stream.flush()


class _ParquetSink:
    """One row group per block; units and descriptions in each field's metadata, provenance in the schema's."""

    def __init__(self, path: Path, columns: Sequence[Column], meta: dict[str, Any]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.pa = pa
        fields = [
            pa.field(
                c.name,
                pa.int32() if c.name == SEGMENT_COLUMN else pa.float64(),
                nullable=False,
                metadata={"unit": c.unit, "description": c.description},
            )
            for c in columns
        ]
        schema_meta: dict[str | bytes, str | bytes] = {
            "rig.units": json.dumps({c.name: c.unit for c in columns}),
            "rig.provenance": json.dumps(meta, default=str),
        }
        self.schema = pa.schema(fields, metadata=schema_meta)
        self.names = [c.name for c in columns]
        self.writer = pq.ParquetWriter(path, self.schema, compression="zstd")

    def write(self, block: dict[str, np.ndarray]) -> None:
        arrays = [self.pa.array(block[n], type=self.schema.field(n).type) for n in self.names]
        self.writer.write_table(self.pa.Table.from_arrays(arrays, schema=self.schema))

    def close(self, meta: dict[str, Any]) -> None:
        self.writer.close()

    def abort(self) -> None:
        self.writer.close()


def mat_name(name: str) -> str:
    """A channel name as a MATLAB identifier: letters, digits, underscores, starting with a letter."""
    text = re.sub(r"\W", "_", name, flags=re.ASCII)
    if not text or not text[0].isalpha():
        text = "x_" + text
    return text[:MAT_NAME_MAX]


def _mat_value(value: Any) -> Any:
    """A JSON-like value as something savemat stores: None as [], dicts as structs, text as char."""
    if value is None:
        return np.zeros((0, 0))
    if isinstance(value, dict):
        return {mat_name(str(k)): _mat_value(v) for k, v in value.items()}
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, (list, tuple)):
        return np.array([json.dumps(v, default=str) for v in value], dtype=object).reshape(-1, 1)
    return value


def _mat_segments(segments: Sequence[Segment]) -> dict[str, Any]:
    """The segment table as a struct of column vectors: struct2table(rig.segments) in MATLAB."""

    def num(v: float | bool | None) -> float:
        return float("nan") if v is None else float(v)

    def cell(items: Iterable[str]) -> np.ndarray:
        return np.array(list(items), dtype=object).reshape(-1, 1)

    return {
        "index": np.array([s.index for s in segments], dtype=np.float64).reshape(-1, 1),
        "name": cell(s.name for s in segments),
        "kind": cell(s.kind for s in segments),
        "t_start_s": np.array([s.t_start_s for s in segments]).reshape(-1, 1),
        "t_end_s": np.array([s.t_end_s for s in segments]).reshape(-1, 1),
        "duration_s": np.array([s.duration_s for s in segments]).reshape(-1, 1),
        "planned_duration_s": np.array([num(s.planned_duration_s) for s in segments]).reshape(-1, 1),
        "speed_compensation": np.array([num(s.speed_compensation) for s in segments]).reshape(-1, 1),
        "max_frequency_Hz": np.array([num(s.max_frequency_Hz) for s in segments]).reshape(-1, 1),
        "parameters_json": cell(json.dumps(s.parameters, default=str) for s in segments),
    }


class _MatSink:
    """One column vector per channel (MATLAB names), ``segment`` (int32) and a struct ``rig`` with
    units, descriptions, the segment table and provenance; MAT v5, compressed, read by MATLAB's load."""

    def __init__(self, path: Path, columns: Sequence[Column], segments: Sequence[Segment]) -> None:
        self.path = path
        self.columns = list(columns)
        self.segments = list(segments)
        self.vars = {c.name: mat_name(c.name) for c in columns}
        clash = [c for c in columns if c.name != SEGMENT_COLUMN and self.vars[c.name] in MAT_RESERVED]
        seen: dict[str, str] = {}
        for c in columns:
            other = seen.setdefault(self.vars[c.name], c.name)
            if other != c.name:
                clash.append(c)
        if clash:
            raise LogError(
                f"{path}: channel name(s) {', '.join(c.name for c in clash)} do not map to distinct MATLAB "
                f"variables (reserved: {', '.join(MAT_RESERVED)}); export them to another format"
            )
        self.parts: dict[str, list[np.ndarray]] = {c.name: [] for c in columns}

    def write(self, block: dict[str, np.ndarray]) -> None:
        for name, parts in self.parts.items():
            parts.append(block[name])

    def close(self, meta: dict[str, Any]) -> None:
        from scipy.io import savemat

        data: dict[str, Any] = {}
        for c in self.columns:
            values = np.concatenate(self.parts[c.name]) if self.parts[c.name] else np.empty(0)
            data[self.vars[c.name]] = values.astype(np.int32 if c.name == SEGMENT_COLUMN else np.float64)
        info = {k: v for k, v in meta.items() if k not in ("segments", "selection")}
        data["rig"] = {
            "units": {self.vars[c.name]: c.unit for c in self.columns},
            "descriptions": {self.vars[c.name]: c.description for c in self.columns},
            "channel_names": {self.vars[c.name]: c.name for c in self.columns},
            "segments": _mat_segments(self.segments),
            "selection": _mat_value(meta["selection"]),
            **{mat_name(k): _mat_value(v) for k, v in info.items()},
        }
        savemat(self.path, data, do_compression=True, oned_as="column", long_field_names=True)

    def abort(self) -> None:
        self.parts.clear()


def _mdf_header_comment(meta: dict[str, Any]) -> str:
    """The MDF4 header comment (HDcomment XML): a line of text and the provenance as common properties,
    with author, project and subject (the standard's names) from operator, campaign and test name."""
    import xml.etree.ElementTree as ET

    root = ET.Element("HDcomment")
    ET.SubElement(root, "TX").text = f"rig log {meta['source_log']}: {meta.get('test_name') or ''}"
    common = ET.SubElement(root, "common_properties")
    standard = {"author": meta.get("operator"), "project": meta.get("campaign"), "subject": meta.get("test_name")}
    items = {**standard, **{k: v for k, v in meta.items() if k not in ("segments", "selection")}}
    items["selection"] = json.dumps(meta["selection"])
    for key, value in items.items():
        ET.SubElement(common, "e", name=key).text = "" if value is None else str(value)
    return ET.tostring(root, encoding="unicode")


class _MdfSink:
    """One channel group with ``time`` as its master, one signal per channel (unit, description as
    comment) and ``segment``; provenance in the header, the segment table attached as JSON; MDF 4.10."""

    def __init__(self, path: Path, columns: Sequence[Column], meta: dict[str, Any], group: str) -> None:
        from asammdf import MDF

        self.path = path
        self.columns = [c for c in columns if c.name != fmt.TIME_CHANNEL]
        time = next((c for c in columns if c.name == fmt.TIME_CHANNEL), None)
        if time is None:
            raise LogError(f"{path}: MDF4 needs the '{fmt.TIME_CHANNEL}' channel as its master; this log has none")
        self.time: Column = time
        self.group = group
        self.mdf = MDF(version="4.10")
        self.mdf.header.comment = _mdf_header_comment(meta)
        start = meta.get("start_time_utc")
        with contextlib.suppress(TypeError, ValueError):
            self.mdf.header.start_time = datetime.fromisoformat(str(start))
        self.mdf.attach(
            json.dumps(meta["segments"], indent=1, default=str).encode(),
            file_name="segments.json",
            comment="procedure segments of the run (rig.logs.reader.Segment): segment column values are their index",
            mime="application/json",
        )
        self.mdf.attach(
            json.dumps(meta, indent=1, default=str).encode(),
            file_name="provenance.json",
            comment="the rig log this file was exported from, and the selection",
            mime="application/json",
        )
        self.started = False

    def write(self, block: dict[str, np.ndarray]) -> None:
        from asammdf import Signal

        t = block[fmt.TIME_CHANNEL]
        values = [block[c.name].astype(np.int32) if c.name == SEGMENT_COLUMN else block[c.name] for c in self.columns]
        if not self.started:
            signals = [
                Signal(v, t, name=c.name, unit=c.unit, comment=c.description)
                for c, v in zip(self.columns, values, strict=True)
            ]
            comment = f"rig log: {self.group} channels"
            self.mdf.append(signals, acq_name=self.group, comment=comment, common_timebase=True)
            master = self.mdf.groups[0].channels[0]  # asammdf names the time master "time" with unit "s"
            master.comment = self.time.description
            self.started = True
        else:
            self.mdf.extend(0, [(t, None), *((v, None) for v in values)])

    def close(self, meta: dict[str, Any]) -> None:
        try:
            written = Path(self.mdf.save(self.path, overwrite=True, compression=2))
        finally:
            self.mdf.close()
        if written != self.path:  # asammdf gives the file an .mf4 suffix; keep the name asked for
            os.replace(written, self.path)

    def abort(self) -> None:
        self.mdf.close()


# --- the export --------------------------------------------------------------------------------------------


def _blocks(log: Log, sel: Selection, columns: Sequence[Column], segments: Sequence[Segment]) -> Iterator[dict]:
    names = [c.name for c in columns if c.name not in (fmt.TIME_CHANNEL, SEGMENT_COLUMN)]
    for block in log.iter_rows(
        names,
        segment=sel.segment,
        t_from_s=sel.t_from_s,
        t_to_s=sel.t_to_s,
        decimate=sel.decimate,
        truth=sel.truth,
        segments=segments,
    ):
        block.pop(ROW_COLUMN, None)
        yield block


def _segments_or_warning(log: Log, sel: Selection) -> tuple[list[Segment], list[str]]:
    """The log's segments; for a log whose events cannot be read, none and a warning (unless a
    segment was asked for, which then cannot be found)."""
    try:
        return log.segments(), []
    except LogFormatError as exc:
        if sel.segment is not None:
            why = f"{exc}; the segments are unknown, so segment {sel.segment!r} cannot be exported"
            raise LogFormatError(why) from exc
        return [], [f"events unreadable ({exc}): rows exported with segment -1 throughout"]


def _aliasing_warning(log: Log, sel: Selection, segments: Sequence[Segment]) -> list[str]:
    """Decimation keeps rows without filtering: say when the rate left is below twice a commanded frequency."""
    if sel.decimate <= 1:
        return []
    rate = log.rate_Hz / sel.decimate
    chosen = [log.segment(sel.segment)] if sel.segment is not None else list(segments)
    worst = max(chosen, key=lambda s: s.max_frequency_Hz or 0.0, default=None)
    if worst is None or not worst.max_frequency_Hz or rate >= 2.0 * worst.max_frequency_Hz:
        return []
    return [
        f"decimated rate {rate:g} Hz is below twice the {worst.max_frequency_Hz:g} Hz that segment "
        f"{worst.index} ({worst.name}) commands; rows are picked, not filtered, so that content aliases"
    ]


def export_log(
    log: Log,
    format: str,
    out: Path | IO[str],
    selection: Selection = Selection(),  # noqa: B008 - frozen, so one shared default is safe
    *,
    digits: int = CSV_DIGITS,
) -> ExportResult:
    """Write the selected rows of an open log to ``out`` (a path; a text stream for CSV only).

    A file is written to ``OUT.partial`` first and renamed when complete, so a failed export
    leaves no half file. An empty selection is refused.
    """
    if format not in FORMATS:
        raise SelectionError(f"export format {format!r}: one of {', '.join(FORMATS)}")
    if not 1 <= digits <= 17:
        raise SelectionError(f"digits = {digits!r}: significant digits of CSV floats, 1 to 17")
    stream = not isinstance(out, Path)
    if stream and format != "csv":
        raise SelectionError(f"{format} is a binary file format: give an output file, not a stream")
    columns = _columns(log, selection)
    segments, warnings = _segments_or_warning(log, selection)
    warnings += _aliasing_warning(log, selection, segments)
    log.time_window(selection.segment, selection.t_from_s, selection.t_to_s)  # bad ranges fail before any file
    meta = provenance(log, selection, segments)
    group = fmt.TRUTH_GROUP if selection.truth else fmt.CONTROL_GROUP
    if stream:
        assert not isinstance(out, Path)
        rows = _drain(_CsvSink(out, columns, digits), _blocks(log, selection, columns, segments), meta)
        path = None
    else:
        assert isinstance(out, Path)
        path = out
        tmp = out.with_name(out.name + ".partial")
        try:
            rows = _write_file(format, tmp, columns, meta, segments, group, digits, log, selection)
            if rows:
                os.replace(tmp, out)
        except OSError as exc:
            raise LogError(f"{out}: cannot write the {format} export: {exc.strerror or exc}") from exc
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink(missing_ok=True)
    if not rows:
        raise SelectionError(
            f"{log.path}: no rows in the selection (the log holds {log.rows} rows, time 0 to "
            f"{log.duration_s:g} s){'' if path is None else '; nothing written'}"
        )
    if not log.complete:
        condition = log.condition
        if condition in ("lost", "damaged"):
            warnings.append(f"{condition} log: {log.incomplete_note}; exported what it holds")
        else:
            warnings.append(f"incomplete log ({log.status}): exported what it holds")
    return ExportResult(path, format, rows, tuple(columns), tuple(warnings))


def _write_file(
    format: str,
    tmp: Path,
    columns: Sequence[Column],
    meta: dict[str, Any],
    segments: Sequence[Segment],
    group: str,
    digits: int,
    log: Log,
    sel: Selection,
) -> int:
    blocks = _blocks(log, sel, columns, segments)
    if format == "csv":
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            return _drain(_CsvSink(f, columns, digits), blocks, meta)
    make: dict[str, Callable[[], Any]] = {
        "parquet": lambda: _ParquetSink(tmp, columns, meta),
        "mat": lambda: _MatSink(tmp, columns, segments),
        "mdf4": lambda: _MdfSink(tmp, columns, meta, group),
    }
    return _drain(make[format](), blocks, meta)


def _drain(sink: Any, blocks: Iterator[dict[str, np.ndarray]], meta: dict[str, Any]) -> int:
    """Every block into the sink; closes it when rows were written, else aborts it. Returns the rows."""
    rows = 0
    try:
        for block in blocks:
            sink.write(block)
            rows += len(block[SEGMENT_COLUMN])
    except BaseException:
        with contextlib.suppress(Exception):
            sink.abort()
        raise
    if rows:
        sink.close(meta)
    else:
        sink.abort()
    return rows
