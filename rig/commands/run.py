"""``rig run FILE``: run a procedure or a campaign through the supervisor, one log per test.

The file is checked first (as ``rig check``); nothing moves if it is refused. Each test then
runs on one supervisor and backend: a log per test in the output directory, a progress line on
stderr, a one-line result per test on stdout. Ctrl-C (or SIGTERM) stops safely: the force
ramps to zero, the shutoff valve is de-energised, the log is closed as 'aborted' and the exit
status is 4; a second Ctrl-C is an emergency stop. Running a campaign again resumes it from
its state file: completed tests are skipped, an interrupted one is run again into a new log.

Exit status (rig.cli): 0 every test passed, 1 a test failed its acceptance limits or was
stopped by a limit, 2 invalid input (or a procedure error while running), 3 the rig tripped,
4 operator abort, 5 backend error, 6 log error.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Generator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rig.backend import backend_names, make_backend
from rig.cli import (
    EXIT_ABORTED,
    EXIT_BACKEND,
    EXIT_FAILED,
    EXIT_INVALID,
    EXIT_LOG,
    EXIT_OK,
    EXIT_TRIPPED,
)
from rig.commands.config import add_config_options, add_procedure_dir_option, operator_name
from rig.config import RigConfig, load_config
from rig.errors import BackendError, LogError, ProcedureError, RigError
from rig.procedure import Campaign, Envelope, Procedure, check, load
from rig.procedure.envelope import guarded
from rig.procedure.plan import CampaignPlan, Plan
from rig.procedure.progress import Progress
from rig.procedure.protocol import Segment
from rig.procedure.recording import Outcome, RunRecording, result_line, run_info, run_log_path
from rig.procedure.state import CampaignState, safe_name


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="run a procedure or campaign through the supervisor (one log per test)",
        description="Check a procedure or campaign (as 'rig check'), then run it through the supervisor on "
        "the chosen backend, writing one HDF5 log per test into --out. Progress goes to stderr, one result "
        "line per test to stdout. Ctrl-C stops safely (ramp to zero, de-energise, log closed as aborted; a "
        "second Ctrl-C is an emergency stop). Running a campaign again resumes it: completed tests are "
        "skipped, an interrupted one is run again.",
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
        "--restart",
        action="store_true",
        help="campaign: run every test again, ignoring the state of an earlier run (its logs are kept)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    p.set_defaults(func=run)


# --- Ctrl-C -------------------------------------------------------------------------------------


class Interrupts:
    """SIGINT / SIGTERM while running: the first asks for a safe stop, the next for an emergency stop."""

    def __init__(self) -> None:
        self.count = 0
        self.signal_name = ""
        self.supervisor: Any = None
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def _handle(self, signum: int, frame: Any) -> None:
        self.count += 1
        self.signal_name = signal.Signals(signum).name
        sup = self.supervisor
        if sup is None:
            return
        try:  # only queue a request: the loop acts on it at its next cycle
            source = f"{self.signal_name} in rig run"
            if self.count == 1:
                sup.operator.stop(source=source)
            else:
                sup.operator.estop(source=source)
        except RigError:
            pass


# --- the plan the supervisor runs -----------------------------------------------------------------


class NamedPlan:
    """What the supervisor runs: the checked segments, under the test's name (for its events).

    A Ctrl-C that came before the supervisor could act on it (between tests, while arming)
    still ends the run before the next segment starts.
    """

    def __init__(self, name: str, segments: Generator[Segment, Any, None], interrupts: Interrupts) -> None:
        self.name = name
        self._segments = segments
        self._interrupts = interrupts

    def __iter__(self) -> Generator[Segment, Any, None]:
        return self._forward()

    def _forward(self) -> Generator[Segment, Any, None]:
        result = None
        while True:
            if self._interrupts.count:
                raise ProcedureError(
                    f"{self._interrupts.signal_name or 'interrupt'} (Ctrl-C) before the next segment: stopping"
                )
            try:
                seg = next(self._segments) if result is None else self._segments.send(result)
            except StopIteration:
                return
            result = yield seg


# --- one test -----------------------------------------------------------------------------------


@dataclass
class Job:
    number: int
    name: str
    procedure: Procedure
    plan: Plan
    parameters: dict[str, Any]


def run_job(
    job: Job,
    sup: Any,
    config: RigConfig,
    env: Envelope,
    log: Path,
    campaign: str,
    operator: str,
    backend: str,
    progress: Progress | None,
    interrupts: Interrupts,
) -> Outcome:
    """Run one test with its own log; whatever happens, the log is closed with its status."""
    proc = job.procedure
    info = run_info(
        proc,
        config,
        test_name=job.name,
        campaign=campaign,
        operator=operator,
        backend=backend,
        parameters=job.parameters,
    )
    yielded: list[Segment] = []
    rec = RunRecording(
        sup.stream,
        log,
        info,
        config,
        proc.acceptance,
        yielded,
        has_truth=getattr(sup.backend, "truth_row", None) is not None,
        progress=progress,
        interrupts=interrupts,
    )
    if progress is not None:
        progress.test_started(job.number, job.name, job.plan.duration_s, len(job.plan.segments))
    backend_error: BaseException | None = None
    other_error: BaseException | None = None
    try:
        try:
            result = sup.run(NamedPlan(job.name, guarded(proc, config, job.plan, env, yielded), interrupts))
            run_status, reason = result.status, result.reason
        except ProcedureError as exc:  # the supervisor stopped safely; its result says how
            res = sup.last_result
            run_status = res.status if res is not None else "error"
            reason = res.reason if res is not None else str(exc)
        except BackendError as exc:
            backend_error = exc
            run_status, reason = "tripped", f"backend error: {exc}"
        except RigError as exc:  # e.g. run refused in this state
            other_error = exc
            run_status, reason = "error", str(exc)
    finally:
        sup.flush()
        rec.stop_reading()
        if progress is not None:
            progress.test_finished()
    res = sup.last_result
    duration = (res.end_time_s - res.start_time_s) if res is not None else 0.0
    if interrupts.count and run_status in ("stopped", "estopped"):
        how = "stopped safely" if run_status == "stopped" else "emergency stop"
        reason = f"{interrupts.signal_name} (Ctrl-C): {how} ({reason})"
    out = rec.close(
        run_status, reason, duration, interrupted=interrupts.count > 0, backend_failed=backend_error is not None
    )
    if other_error is not None:
        raise other_error
    return out


# --- the command --------------------------------------------------------------------------------


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    target = load(args.file, config, procedure_dirs=args.procedure_dir)
    env = Envelope.from_config(config)
    plan = check(target, config, env)  # refused: ProcedureError -> exit 2, nothing moved
    if isinstance(target, Campaign):
        assert isinstance(plan, CampaignPlan)
        jobs = [Job(i + 1, t.name, t.procedure, p, dict(t.parameters)) for i, (t, p) in enumerate(plan.tests)]
        name, default_operator = target.name, target.operator
    else:
        assert isinstance(plan, Plan)
        jobs = [Job(1, target.name, target, plan, dict(target.parameters))]
        name, default_operator = target.name, ""
    operator = args.operator or default_operator or os.environ.get("USER", "")
    out_dir = Path(args.out) if args.out else Path("out") / safe_name(name)
    out_dir.mkdir(parents=True, exist_ok=True)
    state: CampaignState | None = None
    if isinstance(target, Campaign):
        state_path = out_dir / f"{safe_name(target.name)}.campaign-state.json"
        state = (
            CampaignState(state_path, target.name, target.source)
            if args.restart
            else CampaignState.load(state_path, target.name, target.source)
        )

    total = len(jobs)
    todo = [j for j in jobs if state is None or state.done(j.name, j.procedure.sha256) is None]
    remaining_after = [sum(j.plan.duration_s for j in todo if j.number > job.number) for job in jobs]
    progress = None if args.quiet else Progress(total, remaining_after)

    def say(line: str) -> None:
        if progress is not None:
            progress.clear()
        print(line, flush=True)

    interrupts = Interrupts()
    interrupts.install()
    codes: list[int] = []
    counts = {"PASS": 0, "OK": 0, "FAIL": 0, "SKIPPED": 0}
    try:
        from rig.supervisor import Supervisor

        backend = make_backend(args.backend, config)
        sup = Supervisor(config, backend)
        interrupts.supervisor = sup
        try:
            for job in jobs:
                if interrupts.count:
                    break
                done = state.done(job.name, job.procedure.sha256) if state is not None else None
                if done is not None:
                    counts["SKIPPED"] += 1
                    verdict = done.verdict.upper() or "OK"
                    say(
                        f"test {job.number}/{total} {job.name}: SKIPPED (completed in an earlier run: {verdict}; "
                        f"log {done.log})"
                    )
                    if verdict == "FAIL":
                        codes.append(EXIT_FAILED)
                    continue
                if state is not None and state.changed(job.name, job.procedure.sha256):
                    say(
                        f"test {job.number}/{total} {job.name}: its procedure changed since it completed: "
                        "running it again"
                    )
                log = run_log_path(out_dir, job.name, job.number if state is not None else None)
                if state is not None:
                    state.start(job.name, job.procedure.sha256, log)
                try:
                    outcome = run_job(
                        job, sup, config, env, log, name if state else "", operator, args.backend, progress, interrupts
                    )
                except (LogError, RigError) as exc:
                    if state is not None:
                        state.finish(job.name, "error", "", str(exc))
                    raise
                if state is not None:
                    verdict = {"PASS": "pass", "FAIL": "fail"}.get(outcome.verdict, "")
                    state.finish(job.name, outcome.status, verdict, outcome.reason)
                counts[outcome.verdict] = counts.get(outcome.verdict, 0) + 1
                codes.append(outcome.exit_code)
                say(result_line(job.number, total, job.name, outcome, log))
                if outcome.exit_code in (EXIT_TRIPPED, EXIT_ABORTED, EXIT_BACKEND):
                    break
        finally:
            interrupts.supervisor = None
            sup.close()
    finally:
        interrupts.restore()
    ran = sum(counts.values())
    if interrupts.count and EXIT_ABORTED not in codes and ran < total:
        codes.append(EXIT_ABORTED)
    if isinstance(target, Campaign):
        left = total - ran
        summary = (
            f"campaign {target.name}: {counts['PASS'] + counts['OK']} passed, {counts['FAIL']} failed, "
            f"{counts['SKIPPED']} skipped" + (f", {left} not run" if left else "") + f"; logs and state in {out_dir}"
        )
        print(summary, flush=True)
    if EXIT_BACKEND in codes:
        print("rig: backend error: see the test's result above", file=sys.stderr)
    return _worst(codes)


def _worst(codes: list[int]) -> int:
    for code in (EXIT_ABORTED, EXIT_BACKEND, EXIT_TRIPPED, EXIT_LOG, EXIT_INVALID, EXIT_FAILED):
        if code in codes:
            return code
    return EXIT_OK
