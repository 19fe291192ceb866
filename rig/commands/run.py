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
import threading
from collections.abc import Generator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.backend import backend_names, make_backend
from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS
from rig.cli import (
    EXIT_ABORTED,
    EXIT_BACKEND,
    EXIT_FAILED,
    EXIT_INVALID,
    EXIT_LOG,
    EXIT_OK,
    EXIT_TRIPPED,
)
from rig.config import RigConfig, load_config
from rig.errors import BackendError, LogError, ProcedureError, RigError
from rig.lifecycle import State
from rig.procedure import Campaign, Envelope, Procedure, check, load
from rig.procedure.acceptance import AcceptanceTracker, Verdict
from rig.procedure.envelope import guarded
from rig.procedure.plan import CampaignPlan, Plan
from rig.procedure.progress import Progress
from rig.procedure.state import CampaignState, log_path, safe_name
from rig.segment import Segment
from rig.stream import Event, SampleBlock, Subscription

I_TIME, I_FC, I_F, I_STATE = (CONTROL_INDEX[n] for n in ("time", "force_command", "force", "state"))
IN_PROCEDURE = (State.RUNNING.code, State.HOLDING.code)
SUBSCRIPTION_BLOCKS = 1_000_000      # the reader keeps up; this only bounds memory if it cannot


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run", help="run a procedure or campaign through the supervisor (one log per test)",
        description="Check a procedure or campaign (as 'rig check'), then run it through the supervisor on "
        "the chosen backend, writing one HDF5 log per test into --out. Progress goes to stderr, one result "
        "line per test to stdout. Ctrl-C stops safely (ramp to zero, de-energise, log closed as aborted; a "
        "second Ctrl-C is an emergency stop). Running a campaign again resumes it: completed tests are "
        "skipped, an interrupted one is run again.",
        epilog="exit status: 0 all passed, 1 a test failed, 2 invalid input, 3 tripped, 4 aborted, "
        "5 backend error, 6 log error. Example: rig run procedures/paper/campaign.toml --out out/paper")
    p.add_argument("file", help="procedure or campaign file (.toml or .py)")
    p.add_argument("--backend", default="sim", choices=backend_names(), help="backend to run on (default: sim)")
    p.add_argument("--config", metavar="FILE", help="rig configuration (default: the paper's demonstrator)")
    p.add_argument("--out", metavar="DIR", help="directory for the logs and the campaign state "
                   "(default: out/<campaign or procedure name>)")
    p.add_argument("--operator", metavar="NAME", help="operator recorded in the logs (default: the "
                   "campaign's operator, else $USER)")
    p.add_argument("--restart", action="store_true", help="campaign: run every test again, ignoring the "
                   "state of an earlier run (its logs are kept)")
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
        try:   # only queue a request: the loop acts on it at its next cycle
            source = f"{self.signal_name} in rig run"
            if self.count == 1:
                sup.operator.stop(source=source)
            else:
                sup.operator.estop(source=source)
        except RigError:
            pass


# --- the stream reader: log, acceptance, progress -------------------------------------------------

class StreamReader(threading.Thread):
    """Drains the supervisor's stream for one test: to the log writer (decimated per segment's
    acquisition rate), the acceptance tracker and the progress line."""

    def __init__(self, sub: Subscription, writer: Any, tracker: AcceptanceTracker, progress: Progress | None,
                 segments: list[Segment], rate_Hz: float, interrupts: Interrupts) -> None:
        super().__init__(name="rig-run-reader", daemon=True)
        self.sub, self.writer, self.tracker, self.progress = sub, writer, tracker, progress
        self.segments = segments
        self.rate_Hz = rate_Hz
        self.interrupts = interrupts
        self._noted = interrupts.count
        self._stop_flag = threading.Event()
        self.segment = -1
        self._seg_start = 0.0
        self._ratio = 1
        self.last_time = 0.0
        self.error: BaseException | None = None

    def finish(self) -> None:
        self._stop_flag.set()
        self.join()

    def run(self) -> None:
        try:
            while True:
                stopping = self._stop_flag.is_set()
                items = self.sub.get_all(timeout=0.05)
                for item in items:
                    self._handle(item)
                self._note_interrupts()
                if stopping and not items:
                    return
        except BaseException as exc:  # noqa: BLE001 - reported by the caller after the run
            self.error = exc

    def _note_interrupts(self) -> None:
        if self.interrupts.count != self._noted:
            self._noted = self.interrupts.count
            what = "safe stop" if self._noted == 1 else "emergency stop"
            self.writer.submit(Event(self.last_time, "operator", "", f"{self.interrupts.signal_name} received: "
                                     f"{what} requested by rig run", {"signal": self.interrupts.signal_name,
                                                                      "count": self._noted}))

    def _handle(self, item: Any) -> None:
        if isinstance(item, SampleBlock):
            self._block(item)
            return
        if item.kind == "segment":
            data = item.data or {}
            self.segment = self.tracker.start_segment(str(data.get("name", "")), item.time_s)
            self._seg_start = item.time_s
            index = int(data.get("index", self.segment))
            rate = getattr(self.segments[index], "acquisition_rate_Hz", None) if index < len(self.segments) \
                else None
            self._ratio = max(1, int(round(self.rate_Hz / rate))) if rate else 1
            if self.progress is not None:
                self.progress.segment_started(index, str(data.get("name", "")), item.time_s)
        self.writer.submit(item)

    def _block(self, block: SampleBlock) -> None:
        rows = block.rows
        if rows.shape[0] == 0:
            return
        t = rows[:, I_TIME]
        inside = np.isin(rows[:, I_STATE], IN_PROCEDURE)
        if self.segment >= 0 and inside.any():
            self.tracker.add(self.segment, t[inside], rows[inside, I_FC], rows[inside, I_F])
        if self._ratio > 1 and self.segment >= 0:
            k = (t - self._seg_start) * self.rate_Hz / self._ratio
            keep = ~inside | (np.abs(k - np.round(k)) < 1e-6)
            block = SampleBlock(rows[keep], None if block.truth is None else block.truth[keep])
        self.writer.submit(block)
        self.last_time = float(t[-1])
        if self.progress is not None:
            self.progress.update(self.last_time)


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
                raise ProcedureError(f"{self._interrupts.signal_name or 'interrupt'} (Ctrl-C) before the next "
                                     "segment: stopping")
            try:
                seg = next(self._segments) if result is None else self._segments.send(result)
            except StopIteration:
                return
            result = yield seg


# --- one test -----------------------------------------------------------------------------------

@dataclass
class Outcome:
    status: str            # completed | stopped | tripped | aborted | error
    verdict: str           # PASS | FAIL | OK | STOPPED | TRIPPED | ABORTED | ERROR
    reason: str
    duration_s: float
    verdicts: list[Verdict] = field(default_factory=list)
    exit_code: int = EXIT_OK

    @property
    def log_status(self) -> str:
        """The log's final status (rig.logs FINAL_STATUSES): a procedure error ends as 'aborted'."""
        return "aborted" if self.status == "error" else self.status


@dataclass
class Job:
    number: int
    name: str
    procedure: Procedure
    plan: Plan
    parameters: dict[str, Any]


def _log_status(run_status: str, interrupted: bool) -> str:
    if run_status == "completed":
        return "completed"
    if interrupted and run_status in ("stopped", "estopped"):
        return "aborted"
    if run_status in ("tripped", "estopped"):
        return "tripped"
    if run_status == "stopped":
        return "stopped"
    return "aborted"   # a procedure error ended it: the supervisor stopped safely


def _outcome(run_status: str, reason: str, duration_s: float, verdicts: list[Verdict], interrupted: bool,
             backend_failed: bool) -> Outcome:
    status = _log_status(run_status, interrupted)
    if backend_failed:
        return Outcome("tripped", "TRIPPED", reason, duration_s, verdicts, EXIT_BACKEND)
    if status == "completed":
        if not verdicts:
            return Outcome(status, "OK", reason, duration_s, verdicts, EXIT_OK)
        ok = all(v.passed for v in verdicts)
        return Outcome(status, "PASS" if ok else "FAIL", reason, duration_s, verdicts, EXIT_OK if ok else EXIT_FAILED)
    if status == "aborted" and interrupted:
        return Outcome(status, "ABORTED", reason, duration_s, verdicts, EXIT_ABORTED)
    if status == "tripped":
        return Outcome(status, "TRIPPED", reason, duration_s, verdicts, EXIT_TRIPPED)
    if status == "stopped":
        return Outcome(status, "STOPPED", reason, duration_s, verdicts, EXIT_FAILED)
    return Outcome("error", "ERROR", reason, duration_s, verdicts, EXIT_INVALID)


def _result_line(job: Job, total: int, out: Outcome, log: Path) -> str:
    head = f"test {job.number}/{total} {job.name}: {out.verdict}"
    if out.status == "completed":
        head += f" in {out.duration_s:.1f} s"
        if out.verdicts:
            shown = [v for v in out.verdicts if not v.passed] or out.verdicts
            head += ", " + "; ".join(_verdict_text(v) for v in shown)
    else:
        head += f" after {out.duration_s:.1f} s: {out.reason}"
    return f"{head}; log {log}"


def _verdict_text(v: Verdict) -> str:
    if v.passed:
        lim = v.criterion.max_residual_force_N
        limit = f" <= {lim:g} N" if lim is not None else ""
        return f"{v.segment}: |F - Fc| {v.residual_force_N:.0f} N{limit}"
    return v.message


def run_job(job: Job, sup: Any, config: RigConfig, env: Envelope, log: Path, campaign: str, operator: str,
            backend: str, progress: Progress | None, interrupts: Interrupts) -> Outcome:
    """Run one test with its own log; whatever happens, the log is closed with its status."""
    from rig.logs import LogWriter, RunInfo, config_as_dict

    proc = job.procedure
    logging_settings = config.extra.get("logging")
    has_truth = getattr(sup.backend, "truth_row", None) is not None
    info = RunInfo(test_name=job.name, campaign=campaign, procedure_name=proc.name, procedure_text=proc.text,
                   config_text=config.text, config_parsed=config_as_dict(config), operator=operator,
                   backend=backend, seed=config.simulation.seed if backend == "sim" else None,
                   rate_Hz=config.control.rate_Hz, parameters=dict(job.parameters),
                   notes=f"{proc.source}; sha256 {proc.sha256}")
    writer = LogWriter(log, info, channels=CONTROL_CHANNELS, truth_channels=TRUTH_CHANNELS if has_truth else None,
                       settings=logging_settings)
    writer.start()
    tracker = AcceptanceTracker(proc.acceptance)
    yielded: list[Segment] = []
    sub = sup.stream.subscribe(f"rig run {job.name}", maxsize=SUBSCRIPTION_BLOCKS)
    reader = StreamReader(sub, writer, tracker, progress, yielded, config.control.rate_Hz, interrupts)
    reader.start()
    if progress is not None:
        progress.test_started(job.number, job.name, job.plan.duration_s, len(job.plan.segments))
    backend_error: BaseException | None = None
    other_error: BaseException | None = None
    try:
        try:
            result = sup.run(NamedPlan(job.name, guarded(proc, config, job.plan, env, yielded), interrupts))
            run_status, reason = result.status, result.reason
        except ProcedureError as exc:      # the supervisor stopped safely; its result says how
            res = sup.last_result
            run_status = res.status if res is not None else "error"
            reason = res.reason if res is not None else str(exc)
        except BackendError as exc:
            backend_error = exc
            run_status, reason = "tripped", f"backend error: {exc}"
        except RigError as exc:            # e.g. run refused in this state
            other_error = exc
            run_status, reason = "error", str(exc)
    finally:
        sup.flush()
        reader.finish()
        sup.stream.unsubscribe(sub)
        if progress is not None:
            progress.test_finished()
    res = sup.last_result
    duration = (res.end_time_s - res.start_time_s) if res is not None else 0.0
    verdicts = tracker.verdicts() if run_status == "completed" else []
    if interrupts.count and run_status in ("stopped", "estopped"):
        how = "stopped safely" if run_status == "stopped" else "emergency stop"
        reason = f"{interrupts.signal_name} (Ctrl-C): {how} ({reason})"
    out = _outcome(run_status, reason, duration, verdicts, interrupts.count > 0, backend_error is not None)
    writer.submit(Event(reader.last_time, "result", "", f"rig run: {out.verdict}: {reason}",
                        {"verdict": out.verdict, "status": out.status,
                         "acceptance": [{"segment": v.segment, "passed": v.passed, "message": v.message,
                                         "residual_force_N": v.residual_force_N,
                                         "rms_force_error_N": v.rms_force_error_N} for v in verdicts]}))
    try:
        writer.close(out.log_status, reason)
    finally:
        if reader.error is not None:
            raise LogError(f"{log}: reading the stream failed: {reader.error!r}") from reader.error
    if other_error is not None:
        raise other_error
    return out


# --- the command --------------------------------------------------------------------------------

def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    target = load(args.file, config)
    env = Envelope.from_config(config)
    plan = check(target, config, env)       # refused: ProcedureError -> exit 2, nothing moved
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
        state = CampaignState(state_path, target.name, target.source) if args.restart else \
            CampaignState.load(state_path, target.name, target.source)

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
                    say(f"test {job.number}/{total} {job.name}: SKIPPED (completed in an earlier run: {verdict}; "
                        f"log {done.log})")
                    if verdict == "FAIL":
                        codes.append(EXIT_FAILED)
                    continue
                if state is not None and state.changed(job.name, job.procedure.sha256):
                    say(f"test {job.number}/{total} {job.name}: its procedure changed since it completed: "
                        "running it again")
                log = log_path(out_dir, job.number if state is not None else None, job.name)
                if state is not None:
                    state.start(job.name, job.procedure.sha256, log)
                try:
                    outcome = run_job(job, sup, config, env, log, name if state else "", operator,
                                      args.backend, progress, interrupts)
                except (LogError, RigError) as exc:
                    if state is not None:
                        state.finish(job.name, "error", "", str(exc))
                    raise
                if state is not None:
                    verdict = {"PASS": "pass", "FAIL": "fail"}.get(outcome.verdict, "")
                    state.finish(job.name, outcome.status, verdict, outcome.reason)
                counts[outcome.verdict] = counts.get(outcome.verdict, 0) + 1
                codes.append(outcome.exit_code)
                say(_result_line(job, total, outcome, log))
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
        summary = (f"campaign {target.name}: {counts['PASS'] + counts['OK']} passed, {counts['FAIL']} failed, "
                   f"{counts['SKIPPED']} skipped" + (f", {left} not run" if left else "")
                   + f"; logs and state in {out_dir}")
        print(summary, flush=True)
    if EXIT_BACKEND in codes:
        print("rig: backend error: see the test's result above", file=sys.stderr)
    return _worst(codes)


def _worst(codes: list[int]) -> int:
    for code in (EXIT_ABORTED, EXIT_BACKEND, EXIT_TRIPPED, EXIT_LOG, EXIT_INVALID, EXIT_FAILED):
        if code in codes:
            return code
    return EXIT_OK
