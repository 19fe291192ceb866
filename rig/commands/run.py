"""``rig run FILE``: run a procedure or a campaign through the supervisor, one log per test.

The file is checked first (as ``rig check``); nothing moves if it is refused. The tests then run
through the run engine (rig.session) on one supervisor and backend: a log per test in the output
directory, a progress line on stderr, a one-line result per test on stdout. Ctrl-C, SIGTERM,
SIGHUP (a closed terminal or ssh connection) and SIGQUIT stop safely: the force ramps to zero, the
shutoff valve is de-energised, the log is closed as 'aborted' and the exit status is 4; a second
one is an emergency stop. Running a campaign again resumes it from its state file: a completed test
is skipped once its log checks, an interrupted one is run again into a new log.

Exit status (rig.cli): 0 every test passed, 1 a test failed its acceptance limits or was stopped
by a limit, 2 invalid input (or a procedure error while running), 3 the rig tripped, 4 operator
abort, 5 backend error, 6 log error. This module is the only place the run engine's results
become exit codes.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from typing import Any

from rig.backend import backend_names
from rig.cli import EXIT_ABORTED, EXIT_BACKEND, EXIT_FAILED, EXIT_INVALID, EXIT_LOG, EXIT_OK, EXIT_TRIPPED
from rig.commands.config import add_config_options, add_procedure_dir_option, operator_name
from rig.config import ConfigLayer, load_config
from rig.config.site import META_KEYS
from rig.config.toml_text import render_data
from rig.procedure import Campaign, Envelope, check, load
from rig.session.outdir import safe_name

STOP_SIGNALS = ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a procedure or campaign through the supervisor (one log per test)",
        description="Check a procedure or campaign (as 'rig check'), then run it through the supervisor on "
        "the chosen backend, writing one HDF5 log per test into --out. Progress goes to stderr, one result "
        "line per test to stdout. Ctrl-C (or SIGTERM, SIGHUP, SIGQUIT) stops safely (ramp to zero, "
        "de-energise, log closed as aborted; a second one is an emergency stop). Running a campaign again "
        "resumes it: a completed test is skipped once its log checks, an interrupted one is run again.",
        epilog="exit status: 0 all passed, 1 a test failed, 2 invalid input, 3 tripped, 4 aborted, "
        "5 backend error, 6 log error. Example: rig run procedures/paper/campaign.toml --out out/paper",
    )
    p.add_argument("file", help="procedure or campaign file (.toml or .py)")
    p.add_argument("--backend", default="sim", choices=backend_names(), help="backend to run on (default: sim)")
    add_config_options(p)
    add_procedure_dir_option(p)
    p.add_argument(
        "--out",
        metavar="DIR",
        help="directory for the logs and the campaign state (default: out/<campaign or procedure name>)",
    )
    p.add_argument(
        "--operator",
        metavar="NAME",
        type=operator_name,
        help="operator recorded in the logs (default: the campaign's operator, else $USER)",
    )
    p.add_argument(
        "--meta",
        metavar="KEY=VALUE",
        action="append",
        type=meta_item,
        default=[],
        help="test metadata recorded in the logs and shown in reports, over the campaign's [meta] and the "
        f"configuration's [meta] (repeatable; keys: {', '.join(META_KEYS)})",
    )
    p.add_argument(
        "--restart",
        action="store_true",
        help="campaign: run every test again, ignoring the state of an earlier run (its logs are kept)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    p.set_defaults(func=run)


def meta_item(text: str) -> tuple[str, str]:
    """``KEY=VALUE`` of ``--meta``: KEY one of the [meta] keys (rig.config.site)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or key not in META_KEYS:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE with KEY one of {', '.join(META_KEYS)}")
    return key, value


def meta_layers(target: Any, given: list[tuple[str, str]]) -> list[ConfigLayer]:
    """The test metadata as configuration overlays over the files: the campaign's [meta], then --meta."""
    layers = []
    meta = getattr(target, "meta", None)
    if meta:
        layers.append(ConfigLayer(f"{target.source} [meta]", render_data({"meta": dict(meta)})))
    if given:
        layers.append(ConfigLayer("command line (--meta)", render_data({"meta": dict(given)})))
    return layers


class SignalStops:
    """While installed, each stop signal asks the engine for a safe stop (the next for an emergency stop)."""

    def __init__(self) -> None:
        self.engine: Any = None
        self.count = 0
        self.name = ""
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        for name in STOP_SIGNALS:
            sig = getattr(signal, name, None)
            if sig is not None:
                self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        self.count += 1
        self.name = signal.Signals(signum).name
        if self.engine is not None:
            self.engine.interrupt(self.name)


def exit_code(result: Any) -> int:
    """The exit status of one test's result (rig.session.results.TestResult)."""
    from rig.session.status import RunStatus, Verdict

    if result.backend_failed:
        return EXIT_BACKEND
    if result.verdict is Verdict.SKIPPED:
        return EXIT_FAILED if result.earlier is Verdict.FAIL else EXIT_OK
    return {
        RunStatus.COMPLETED: EXIT_FAILED if result.verdict is Verdict.FAIL else EXIT_OK,
        RunStatus.STOPPED: EXIT_FAILED,
        RunStatus.TRIPPED: EXIT_TRIPPED,
        RunStatus.ABORTED: EXIT_ABORTED,
        RunStatus.ERROR: EXIT_INVALID,
        RunStatus.FAILED: EXIT_LOG,
    }[result.status]


def worst(codes: list[int]) -> int:
    for code in (EXIT_ABORTED, EXIT_BACKEND, EXIT_TRIPPED, EXIT_LOG, EXIT_INVALID, EXIT_FAILED):
        if code in codes:
            return code
    return EXIT_OK


def run(args: argparse.Namespace) -> int:
    from rig.commands.progress_bar import Progress, ProgressListener
    from rig.session.engine import RunEngine
    from rig.session.jobs import jobs_for
    from rig.supervisor import Supervisor

    config = load_config(args.config)
    target = load(args.file, config, procedure_dirs=args.procedure_dir)
    overlays = meta_layers(target, args.meta)
    if overlays:  # the metadata goes into the logs with the configuration (its [meta] table)
        config = load_config(args.config, overlays=overlays)
    env = Envelope.from_config(config)
    plan = check(target, config, env)  # refused: ProcedureError -> exit 2, nothing moved
    jobs = jobs_for(target, plan)
    campaign = isinstance(target, Campaign)
    name = target.name
    operator = args.operator or (target.operator if isinstance(target, Campaign) else "") or os.environ.get("USER", "")
    out_dir = Path(args.out) if args.out else Path("out") / safe_name(name)
    remaining_after = [sum(j.plan.duration_s for j in jobs if j.number > job.number) for job in jobs]
    bar = None if args.quiet else Progress(len(jobs), remaining_after)
    listener = ProgressListener(jobs, bar)
    stops = SignalStops()
    stops.install()
    try:
        sup = Supervisor(config, args.backend)  # the loop in a process of its own, the backend opened there
        try:
            engine = RunEngine(
                sup,
                config,
                out_dir=out_dir,
                operator=operator,
                backend_name=args.backend,
                source="rig run",
                listener=listener,
                envelope=env,
            )
            stops.engine = engine
            if stops.count:  # a signal before the engine could take it
                engine.interrupt(stops.name)
            result = engine.run_jobs(
                jobs, name=name, campaign=campaign, source=str(target.source), resume=not args.restart
            )
        finally:
            stops.engine = None
            sup.close()
    finally:
        stops.restore()
    codes = [exit_code(r) for r in result.results]
    if result.interrupted and EXIT_ABORTED not in codes and result.not_run:
        codes.append(EXIT_ABORTED)
        if not result.results:
            print(
                f"rig: interrupted ({stops.name or 'stop'}) before the first test started: nothing moved",
                file=sys.stderr,
            )
    if campaign:
        print(result.summary(), flush=True)
    if EXIT_BACKEND in codes:
        print("rig: backend error: see the test's result above", file=sys.stderr)
    return worst(codes)
