"""``rig report LOG_OR_DIR... --out DIR``: an offline report from test logs.

Writes DIR/report.html (self-contained: figures embedded, opens offline, prints), DIR/figures/*.png,
DIR/summary.json and CSV tables (summary.csv, frf.csv, pairs.csv, paper.csv, acceptance.csv), and
with --pdf DIR/report.pdf. A log cut
short is reported as incomplete; a file that is not a rig log, or is damaged, is named on
stderr and the others are still reported. Exit 0 when every input was reported, 1 when any
failed (docs/reports.md), 6 when a log was lost during its run (status failed) or fails its
checksums (rig.logs.integrity): each is named on stderr with why, before the report is made.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rig.cli import EXIT_FAILED, EXIT_LOG, EXIT_OK


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "report",
        help="make an offline HTML report, figures, summary.json and CSV from test logs",
        description="Report test logs: what was run, time histories, steady-state amplitudes, speed "
        "compensation pairs (reduction factor, residual force, artificial stiffness against the passive "
        "stiffness), Figure 8 ramp, Figure 9 frequency response, flow, acceptance limits, events and trips, "
        "and the campaign beside the paper's values. A report is a pure function of the logs: the same logs "
        "regenerate the same files. Exit 0 when every input was reported, 1 when any input could not be "
        "(the message names it; the other logs are still reported), 6 when a log was lost during its run "
        "(status failed: disk full, I/O error) or is damaged (it fails its checksums).",
        epilog="example: rig report runs/paper/ --out reports/paper",
    )
    p.add_argument(
        "inputs",
        nargs="+",
        metavar="LOG_OR_DIR",
        help="log files, or directories searched recursively for *.h5 / *.hdf5",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="directory to write the report into (created)")
    p.add_argument("--title", default="Test report", help="title of the report")
    p.add_argument(
        "--pdf", action="store_true", help="also write report.pdf (paged A4, figures never split across pages)"
    )
    paper = p.add_mutually_exclusive_group()
    paper.add_argument(
        "--paper",
        dest="paper",
        action="store_const",
        const=True,
        default=None,
        help="add the comparison with the paper's section 6 (default: only for logs of the paper's campaign)",
    )
    paper.add_argument(
        "--no-paper", dest="paper", action="store_const", const=False, help="leave the paper comparison out"
    )
    p.add_argument(
        "--time-zone",
        metavar="ZONE",
        type=time_zone,
        help="show local times in this IANA zone (default: each log's site zone, else the zone of the "
        "machine that ran it)",
    )
    p.add_argument(
        "--twin",
        metavar="OVERLAY.toml",
        help="replay each log's commands through the digital twin (its own configuration with this file "
        "over it, e.g. the overlay `rig twin fit` wrote) and draw the twin's force, pressures and velocity "
        "over the measured ones, with the per-segment differences",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)


def twin_traces(inputs: list[str], overlay: str) -> dict[str, Any]:
    """Each log's measured channels and the twin's replay of its commands (rig.report.twin.TwinTrace),
    by path; a log that cannot be replayed is left out with a message on stderr."""
    from rig.config.loading import load_config, overlay_config, read_config_file
    from rig.errors import RigError
    from rig.report.collect import expand_inputs
    from rig.report.twin import TwinTrace
    from sim_backend.twin.replay import log_config, read_commands, replay

    load_config(overlay)  # a bad file or value is refused (exit 2) before anything is replayed or written
    layer = read_config_file(overlay)
    files, _ = expand_inputs(inputs)
    out: dict[str, Any] = {}
    for path in files:
        try:
            cfg = overlay_config(log_config(path), [layer])
            cmds = read_commands(path, cfg)
            tr = replay(path, cfg)
        except (RigError, OSError, ValueError, KeyError) as exc:
            print(f"rig report: {path}: no twin replay: {exc}", file=sys.stderr)
            continue
        measured = {
            "force_N": cmds.measured["force"],
            "p1_Pa": cmds.measured["p1"],
            "p2_Pa": cmds.measured["p2"],
            "velocity_m_s": cmds.measured["velocity"],
        }
        twin = {"force_N": tr.force_N, "p1_Pa": tr.p1_Pa, "p2_Pa": tr.p2_Pa, "velocity_m_s": tr.velocity_m_s}
        out[str(path)] = TwinTrace(
            f"the log's configuration with {overlay} over it", tr.t_s, measured, twin, tr.trip_causes
        )
    return out


def time_zone(text: str) -> str:
    """An IANA zone name for ``--time-zone``."""
    from rig.config.site import check_time_zone
    from rig.errors import ConfigError

    try:
        check_time_zone(text, "--time-zone")
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from exc
    return text


def unsound_logs(inputs: list[str]) -> list[str]:
    """Why each log among ``inputs`` that was lost (status failed) or is damaged is no complete
    record: one message per log, naming it. Files that do not open as logs are left to the report."""
    from rig.errors import LogError
    from rig.inputs import printable
    from rig.logs import open_log
    from rig.report.collect import expand_inputs

    files, _ = expand_inputs(inputs)
    out: list[str] = []
    for path in files:
        try:
            log = open_log(Path(path))
        except LogError:
            continue
        with log:
            condition = log.condition
            if condition in ("lost", "damaged"):
                out.append(printable(f"{path}: {condition}: {log.incomplete_note}"))
    return out


def run(args: argparse.Namespace) -> int:
    from rig.report.build import build_report

    unsound = unsound_logs(args.inputs)
    for message in unsound:
        print(f"rig report: {message}", file=sys.stderr)
    tty = sys.stderr.isatty() and not args.quiet

    def progress(msg: str) -> None:
        if tty:
            print(f"\r\033[K{msg}", end="", file=sys.stderr, flush=True)

    twin = twin_traces(args.inputs, args.twin) if args.twin else None
    outcome = build_report(
        args.inputs,
        args.out,
        title=args.title,
        progress=progress,
        paper=args.paper,
        pdf=args.pdf,
        time_zone=args.time_zone,
        twin=twin,
    )
    if tty:
        print("\r\033[K", end="", file=sys.stderr, flush=True)
    for f in outcome.failures:
        print(f"rig report: {f.message}", file=sys.stderr)
    incomplete = sum(1 for t in outcome.tests if not t.info.get("complete"))
    if not args.quiet or outcome.failures:
        note = f", {incomplete} incomplete" if incomplete else ""
        failed = f", {len(outcome.failures)} input(s) failed" if outcome.failures else ""
        print(f"{outcome.out_dir / 'report.html'}: {len(outcome.tests)} log(s) reported{note}{failed}")
        if args.pdf:
            print(f"{outcome.out_dir / 'report.pdf'}")
    if unsound:
        return EXIT_LOG
    return EXIT_OK if outcome.ok else EXIT_FAILED
