"""``rig log``: inspect, recover and export HDF5 test logs.

rig log info FILE             what was run, when, how it ended, the segments, channels and duration
rig log recover FILE [--out]  a clean, closed copy of a log its writer never closed
rig log export FILE [--format csv|parquet|mat|mdf4] [--out PATH|-] [--segment N|NAME] [--from S]
               [--to S] [--decimate K] [--channels a,b] [--truth] [--digits N]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from rig.cli import EXIT_FAILED, EXIT_INVALID, EXIT_LOG, EXIT_OK

FORMATS = ("csv", "parquet", "mat", "mdf4")  # rig.logs.export.FORMATS, without importing it for --help


def _decimation(text: str) -> int:
    try:
        k = int(text)
    except ValueError:
        k = 0
    if k < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: keep every K-th row, K a whole number >= 1")
    return k


def _digits(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= 17:
        raise argparse.ArgumentTypeError(f"{text!r}: significant digits of CSV floats, 1 to 17")
    return n


def _seconds(text: str) -> float:
    try:
        t = float(text)
    except ValueError:
        t = float("nan")
    if t != t:
        raise argparse.ArgumentTypeError(f"{text!r}: a run time in seconds")
    return t


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "log",
        help="inspect, recover and export test logs",
        description="Inspect, recover and export HDF5 test logs (format: docs/log-format.md).",
    )
    sub = p.add_subparsers(dest="log_command", metavar="ACTION", required=True)
    info = sub.add_parser(
        "info",
        help="what was run, when, how it ended, channels, duration",
        description="Print what a log records: test, procedure, operator, backend, start and "
        "end, final status, duration, events and channels, after checking every chunk and the "
        "metadata against the checksums written at close. Exit status 0 for a complete log, 1 if it "
        "is incomplete (its writer never closed it, a recovered copy, rows dropped), 6 if it was lost "
        "(status failed: disk full, I/O error) or is damaged (what is damaged is listed), or is not "
        "a readable rig log; --json exits alike.",
    )
    info.add_argument("file", type=Path)
    info.add_argument("--json", action="store_true", help="print the metadata as one JSON object")
    rec = sub.add_parser(
        "recover",
        help="clean copy of a log left open by a crash",
        description="Write a clean, closed copy of a log whose writer never closed it (crash, "
        "kill, power loss): every row and event up to the last flush, status "
        "'incomplete (recovered)'. The original is not modified.",
    )
    rec.add_argument("file", type=Path)
    rec.add_argument("--out", type=Path, help="output file (default: FILE.recovered.h5 beside it)")
    rec.add_argument("--force", action="store_true", help="overwrite the output file if it exists")
    exp = sub.add_parser(
        "export",
        help="rows as CSV, Parquet, MATLAB MAT or MDF4",
        description="Write a log's rows, or one segment's, a time range's or every K-th, as CSV (header "
        "'name [unit]', %.9g floats), Parquet (units and provenance in the schema), MATLAB MAT v5 "
        "(one variable per channel, struct 'rig' with units and segments) or ASAM MDF4 (one channel "
        "group, units and descriptions per signal). Every format has the columns time, segment (the "
        "segment index of each row, -1 outside any segment) and the channels. See docs/log-format.md.",
    )
    exp.add_argument("file", type=Path)
    exp.add_argument("--format", choices=FORMATS, help="output format (default: from --out's suffix, else csv)")
    exp.add_argument(
        "--out",
        metavar="PATH|DIR|-",
        help="output file or directory (default: FILE with the format's suffix, beside it); '-' writes CSV to "
        "standard output",
    )
    exp.add_argument("--segment", metavar="N|NAME", help="only this segment, by index or name (see rig log info)")
    exp.add_argument("--from", dest="t_from_s", type=_seconds, metavar="S", help="only rows from this run time (s)")
    exp.add_argument("--to", dest="t_to_s", type=_seconds, metavar="S", help="only rows before this run time (s)")
    exp.add_argument(
        "--decimate", type=_decimation, default=1, metavar="K", help="keep every K-th selected row (no filtering)"
    )
    exp.add_argument("--channels", help="comma-separated channel names (default: all; time and segment always)")
    exp.add_argument("--truth", action="store_true", help="export the simulator truth channels instead")
    exp.add_argument(
        "--digits", type=_digits, default=9, metavar="N", help="significant digits of CSV floats (default 9; 17 exact)"
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return {"info": _info, "recover": _recover, "export": _export}[args.log_command](args)


def _info(args: argparse.Namespace) -> int:
    """Exit 0 for a complete log, 1 for an incomplete one (never closed, recovered, rows dropped), 6 for
    a log that was lost (status failed) or is damaged, or a file that is no readable log at all."""
    from rig.errors import LogError
    from rig.inputs import printable
    from rig.logs import open_log

    try:
        log = open_log(args.file)
    except LogError as exc:
        if args.json:
            print(
                json.dumps(
                    {"log": str(args.file), "complete": False, "condition": "unreadable", "problems": [str(exc)]}
                )
            )
        print(f"rig: log error: {printable(str(exc))}", file=sys.stderr)
        return EXIT_LOG
    with log:
        ov = log.overview()
        lost = log.lost
        condition = "damaged" if ov.problems else log.condition
        code = EXIT_LOG if condition in ("damaged", "lost") else EXIT_OK if condition == "complete" else EXIT_FAILED
        if args.json:
            md = {k: v for k, v in ov.metadata.items() if k not in ("config_text", "procedure_text")}
            md.update(
                rows=log.rows,
                duration_s=ov.duration_s,
                swmr_opened=log.swmr,
                channels=[[c.name, c.unit, c.description] for c in log.channel_info],
                truth_channels=[[c.name, c.unit, c.description] for c in log.truth_info],
                segments=None if ov.segments is None else [seg.to_dict() for seg in ov.segments],
                complete=condition == "complete",
                condition=condition,
                verified=log.verified,
                lost=lost,
                problems=[str(p) for p in ov.problems],
            )
            text = json.dumps(md, indent=2, default=str)
        else:
            text = "\n".join(printable(line) for line in _info_lines(log, ov, condition))
    try:
        print(text, flush=True)
    except BrokenPipeError:  # the reader went away (| head): the exit status still says what the log is
        _silence_stdout()
    return code


def _info_lines(log: Any, ov: Any, condition: str) -> list[str]:
    """The lines of plain ``rig log info``; every value from the log is escaped by the caller."""
    md = ov.metadata
    unknown = "(unreadable)"

    def get(key: str) -> str:
        value = md.get(key, unknown)
        return "-" if value in ("", None) else str(value)

    said = get("status") + (f": {md['reason']}" if md.get("reason") else "")
    lines = [f"log        {log.path}"]
    if condition == "damaged":
        lines.append(f"status     DAMAGED: not a complete record (the file says {said})")
    else:
        lines.append(f"status     {said}")
        if condition != "complete":
            lines.append(f"           {condition.upper()}: {log.incomplete_note}")
    if condition == "damaged":
        lines.append(f"damaged    {len(ov.problems)} problem(s):")
        lines += [f"  {p}" for p in ov.problems]
    elif log.verified and log.metadata_checked:
        lines.append("integrity  checked: every chunk's Fletcher-32 and the metadata checksums match")
    elif log.verified:
        lines.append(
            "integrity  every chunk's Fletcher-32 matches; the metadata is not checked: the writer lost the disk "
            "before it could write its checksum"
        )
    elif log.closed:
        lines.append(f"integrity  not checked: format version {log.format_version} logs carry no checksums")
    dirty = " (uncommitted changes)" if md.get("git_dirty") is True else ""
    seed = get("seed") if "seed" in md else unknown
    sha = md.get("procedure_sha256")
    duration = "(unreadable)" if ov.duration_s is None else f"{ov.duration_s:.3f} s"
    rate = "?" if ov.rate_Hz is None else f"{ov.rate_Hz:g}"
    lines += [
        f"test       {get('test_name')}   campaign {get('campaign')}",
        f"procedure  {get('procedure_name')}   sha256 {sha[:16] if isinstance(sha, str) else unknown}",
        f"operator   {get('operator')}   backend {get('backend')}   seed {seed}",
        f"started    {get('start_time_utc')}",
        f"ended      {get('end_time_utc')}",
        f"duration   {duration}   {log.rows} rows at {rate} Hz"
        + (
            f"   (t = 0 at the loop's {md['time_offset_s']:.3f} s: this test's own time base)"
            if isinstance(md.get("time_offset_s"), (int, float)) and not isinstance(md.get("time_offset_s"), bool)
            else ""
        ),
        f"software   rig {get('software_version')}   commit {get('git_commit')}{dirty}",
        f"host       {get('host_hostname')} ({get('host_platform')})",
    ]
    if ov.events is None:
        lines.append(f"events     {unknown}")
    else:
        kinds = Counter(e.kind for e in ov.events)
        lines.append(
            f"events     {len(ov.events)}"
            + (f"   ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))})" if kinds else "")
        )
    if ov.segments is None:
        lines.append(f"segments   {unknown}")
    else:
        lines.append(f"segments   {len(ov.segments)}" + ("   (rig log export --segment N|NAME)" if ov.segments else ""))
        for seg in ov.segments:
            cut = "" if seg.completed else f"   cut short ({seg.ended_by})"
            lines.append(
                f"  {seg.index:<3} {seg.t_start_s:9.3f} s to {seg.t_end_s:9.3f} s  {seg.kind:<17} {seg.name}{cut}"
                + (f"   [{seg.note}]" if seg.note else "")
            )
    if md.get("dropped_blocks"):
        lines.append(f"dropped    {md['dropped_blocks']} blocks ({md['dropped_rows']} rows): see overflow events")
    lines.append(f"channels   {len(log.channel_info)} at the control rate")
    lines += [f"  {c.name:<20} {c.unit:<7} {c.description}" for c in log.channel_info]
    if log.truth_info:
        lines.append(f"truth      {len(log.truth_info)} simulator truth channels (not measurements)")
        lines += [f"  {c.name:<20} {c.unit:<7} {c.description}" for c in log.truth_info]
    return lines


def _recover(args: argparse.Namespace) -> int:
    from rig.logs import open_log
    from rig.logs.export import check_output
    from rig.logs.recover import default_output, recover

    with open_log(args.file) as log:
        if log.closed and not log.swmr:
            print(f"{args.file}: closed (status {log.status!r}); nothing to recover", file=sys.stderr)
            return EXIT_OK
    out = default_output(args.file) if args.out is None else args.out
    if out.is_dir():
        out = out / default_output(args.file).name
    result = recover(args.file, check_output(out, args.file), overwrite=args.force)
    print(
        f"{result.path}: {result.rows} rows, {result.events} events recovered from {result.source} "
        f"(status was {result.original_status!r})"
    )
    return EXIT_OK


def _segment_key(text: str | None) -> int | str | None:
    """--segment as an index when it is a whole number, else as a name."""
    if text is None:
        return None
    return int(text) if re.fullmatch(r"[+-]?\d+", text.strip()) else text


def _export(args: argparse.Namespace) -> int:
    from rig.logs import open_log
    from rig.logs.export import SUFFIXES, Selection, check_output, export_log, format_for, output_path
    from rig.logs.reader import SelectionError

    to_stdout = args.out == "-"
    out = None if args.out is None or to_stdout else Path(args.out)
    format = format_for(out, args.format)
    if to_stdout and format != "csv":
        print(f"rig: error: --out -: {format} is a binary format; standard output takes csv only", file=sys.stderr)
        return EXIT_INVALID
    channels = tuple(n.strip() for n in args.channels.split(",") if n.strip()) if args.channels else None
    sel = Selection(channels, _segment_key(args.segment), args.t_from_s, args.t_to_s, args.decimate, args.truth)
    path = None if to_stdout else check_output(output_path(args.file, out, SUFFIXES[format]), args.file)
    with open_log(args.file) as log:
        try:
            if to_stdout:
                try:
                    result = export_log(log, "csv", sys.stdout, sel, digits=args.digits)
                    sys.stdout.flush()
                except BrokenPipeError:  # the reader went away (| head): a normal end, not an error
                    _silence_stdout()
                    return EXIT_OK
            else:
                assert path is not None
                result = export_log(log, format, path, sel, digits=args.digits)
        except SelectionError as exc:
            print(f"rig: error: {exc}", file=sys.stderr)
            return EXIT_INVALID
    from rig.inputs import printable

    for warning in result.warnings:
        print(printable(f"{args.file}: warning: {warning}"), file=sys.stderr)
    if result.path is not None:
        print(f"{result.path}: {result.rows} rows x {len(result.columns)} columns ({result.format})")
    return EXIT_OK


def _silence_stdout() -> None:
    """Point standard output at /dev/null so that the interpreter's last flush cannot fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
