"""``rig log``: inspect, recover and export HDF5 test logs.

rig log info FILE             what was run, when, how it ended, the channels and the duration
rig log recover FILE [--out]  a clean, closed copy of a log its writer never closed
rig log export FILE [--out]   channels as CSV (header: name [unit])
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any

from rig.cli import EXIT_FAILED, EXIT_OK
from rig.errors import LogError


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
        "end, final status, duration, events and channels. Exit status 1 if the log is "
        "incomplete (its writer never closed it).",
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
        "export", help="channels as CSV", description="Write channels as CSV, one row per sample, header 'name [unit]'."
    )
    exp.add_argument("file", type=Path)
    exp.add_argument("--out", type=Path, help="CSV file (default: FILE with .csv; '-' for standard output)")
    exp.add_argument("--channels", help="comma-separated channel names (default: all)")
    exp.add_argument("--truth", action="store_true", help="export the simulator truth channels instead")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return {"info": _info, "recover": _recover, "export": _export}[args.log_command](args)


def _info(args: argparse.Namespace) -> int:
    from rig.logs import open_log

    with open_log(args.file) as log:
        md = log.metadata
        if args.json:
            md = {
                **md,
                "rows": log.rows,
                "duration_s": log.duration_s,
                "swmr_opened": log.swmr,
                "channels": [[c.name, c.unit, c.description] for c in log.channel_info],
                "truth_channels": [[c.name, c.unit, c.description] for c in log.truth_info],
            }
            md.pop("config_text"), md.pop("procedure_text")
            print(json.dumps(md, indent=2, default=str))
            return EXIT_OK if log.complete else EXIT_FAILED
        events = log.events
        kinds = Counter(e.kind for e in events)
        seed = "-" if md["seed"] is None else md["seed"]
        dirty = " (uncommitted changes)" if md.get("git_dirty") is True else ""
        status = md["status"] + (f": {md['reason']}" if md["reason"] else "")
        lines = [
            f"log        {log.path}",
            f"status     {status}" + ("" if log.complete else f"\n           INCOMPLETE: {log.incomplete_note}"),
            f"test       {md['test_name'] or '-'}   campaign {md['campaign'] or '-'}",
            f"procedure  {md['procedure_name'] or '-'}   sha256 {md['procedure_sha256'][:16]}",
            f"operator   {md['operator'] or '-'}   backend {md['backend'] or '-'}   seed {seed}",
            f"started    {md['start_time_utc']}",
            f"ended      {md['end_time_utc'] or '-'}",
            f"duration   {log.duration_s:.3f} s   {log.rows} rows at {log.rate_Hz:g} Hz",
            f"software   rig {md['software_version']}   commit {md['git_commit']}{dirty}",
            f"host       {md['host_hostname']} ({md['host_platform']})",
            f"events     {len(events)}"
            + (f"   ({', '.join(f'{k} {n}' for k, n in sorted(kinds.items()))})" if kinds else ""),
        ]
        if md.get("dropped_blocks"):
            lines.append(f"dropped    {md['dropped_blocks']} blocks ({md['dropped_rows']} rows): see overflow events")
        lines.append(f"channels   {len(log.channel_info)} at the control rate")
        lines += [f"  {c.name:<20} {c.unit:<7} {c.description}" for c in log.channel_info]
        if log.truth_info:
            lines.append(f"truth      {len(log.truth_info)} simulator truth channels (not measurements)")
            lines += [f"  {c.name:<20} {c.unit:<7} {c.description}" for c in log.truth_info]
        print("\n".join(lines))
        return EXIT_OK if log.complete else EXIT_FAILED


def _recover(args: argparse.Namespace) -> int:
    from rig.logs import open_log
    from rig.logs.recover import recover

    with open_log(args.file) as log:
        if log.complete:
            print(f"{args.file}: complete (status {log.status!r}); nothing to recover", file=sys.stderr)
            return EXIT_OK
    result = recover(args.file, args.out, overwrite=args.force)
    print(
        f"{result.path}: {result.rows} rows, {result.events} events recovered from {result.source} "
        f"(status was {result.original_status!r})"
    )
    return EXIT_OK


def _export(args: argparse.Namespace) -> int:
    from rig.logs import open_log

    with open_log(args.file) as log:
        infos = log.truth_info if args.truth else log.channel_info
        names = [n.strip() for n in args.channels.split(",")] if args.channels else [c.name for c in infos]
        units = {c.name: c.unit for c in infos}
        unknown = [n for n in names if n not in units]
        if unknown:
            raise LogError(f"{args.file}: no channel(s) {', '.join(unknown)} (known: {', '.join(units)})")
        out_path = args.out or args.file.with_suffix(".csv")
        stream = sys.stdout if str(out_path) == "-" else open(out_path, "w", newline="", encoding="utf-8")  # noqa: SIM115
        try:
            writer = csv.writer(stream)
            writer.writerow([f"{n} [{units[n]}]" for n in names])
            for block in log.iter_chunks(names, truth=args.truth):
                cols = [block[n] for n in names]
                writer.writerows(zip(*(c.tolist() for c in cols), strict=True))
        finally:
            if stream is not sys.stdout:
                stream.close()
        if not log.complete:
            print(f"{args.file}: warning: incomplete log ({log.status}); exported {log.rows} rows", file=sys.stderr)
    return EXIT_OK
