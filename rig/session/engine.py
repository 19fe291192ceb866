"""The run engine: checked tests, run one after another through the supervisor, one log each.

    engine = RunEngine(supervisor, config, out_dir=Path("out/paper"), operator="ana", backend_name="sim")
    result = engine.run_jobs(jobs, name="paper", campaign=True)   # resume: skips what completed and checks

For each test the engine opens its log (rig.session.recording), hands the supervisor the test's
checked plan (rig.session.jobs.TestPlan: arm, run, stop safely, whatever happens), closes the log
with the test's status (rig.session.status.RunStatus) and the acceptance verdicts, and tells its
listener. A campaign is resumed from its state file: a test that completed is skipped only if its
log is there, opens, is complete and records the same procedure and configuration; otherwise it
runs again and the listener is told why. The output directory is held by one run at a time.

Interrupts (a signal in `rig run`, the terminal UI closing, a notebook's stop) come through
:meth:`interrupt`: the first asks for a safe stop, the next for an emergency stop; both are only
queued for the control loop, so the method is safe to call from a signal handler.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import BackendError, LogError, ProcedureError, RigError
from rig.logs.runinfo import json_value
from rig.procedure import Envelope
from rig.session.campaign_state import CampaignState
from rig.session.jobs import Job, TestPlan
from rig.session.listener import RunListener
from rig.session.outdir import DirectoryLock, new_log_path, prepare, safe_name
from rig.session.recording import RunRecording, run_info
from rig.session.results import CampaignResult, TestResult
from rig.session.status import RunStatus, Verdict, run_status, verdict_for
from rig.stream import Event, Subscription
from rig.supervisor.lifecycle import State

if TYPE_CHECKING:
    from rig.config import RigConfig
    from rig.supervisor.frontend import PendingRun, Supervisor


OPEN_REASON_WAIT_S = 5.0  # a loop that failed to open its backend has its reason on record within this
LEFT_TO_WATCHDOG = ": the rig is left to"  # how the supervisor's event of a loop gone goes on after the reason


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


@dataclass
class ActiveTest:
    """A test whose log is open: its run queued on the loop (``pending``) or already ended (``outcome``)."""

    job: Job
    total: int
    log: Path | None
    recording: RunRecording | None
    pending: PendingRun | None = None
    outcome: tuple[str, str, BaseException | None, BaseException | None] | None = None


class RunEngine:
    """Runs jobs (rig.session.jobs) on one supervisor, recording each into ``out_dir``."""

    def __init__(
        self,
        supervisor: Supervisor,
        config: RigConfig,
        *,
        out_dir: Path | None,
        operator: str = "",
        backend_name: str = "",
        source: str = "rig run",
        listener: RunListener | None = None,
        envelope: Envelope | None = None,
    ) -> None:
        self.supervisor = supervisor
        self.config = config
        self.out_dir = out_dir
        self.operator = operator
        self.backend_name = backend_name or getattr(supervisor.backend, "name", "")
        self.source = source
        self.listener = listener if listener is not None else RunListener()
        self.envelope = envelope if envelope is not None else Envelope.from_config(config)
        self._lock = threading.Lock()
        self._interrupts = 0
        self._why = ""
        self._no_more = False  # let no further test of the jobs being run start
        self._recording: RunRecording | None = None
        self._opened = False  # the backend was opened here, and no test has been recorded since

    # -- interrupts ------------------------------------------------------------------------------
    @property
    def interrupted(self) -> bool:
        return self._interrupts > 0

    def interrupt(self, what: str, *, send: bool = True) -> int:
        """The operator's program asks to end the run (``what``: "SIGINT", "rig tui closed"...).
        The first time: a safe stop; again: an emergency stop (``send=False``: the caller stops the
        rig itself; the test is only marked as ended by ``what``). Returns how many so far."""
        self._interrupts += 1
        self._why = what
        source = f"{what} in {self.source}"
        op = self.supervisor.operator
        if send:
            try:  # only queue a request: the loop acts on it at its next cycle
                op.stop(source=source) if self._interrupts == 1 else op.estop(source=source)
            except RigError:
                pass
        rec = self._recording
        if rec is not None:
            how = "safe stop" if self._interrupts == 1 else "emergency stop"
            try:
                rec.note(
                    "operator",
                    f"{what} received: {how} requested by {self.source}",
                    {"signal": what, "count": self._interrupts},
                )
            except RigError:
                pass
        return self._interrupts

    def stop_after_this(self) -> None:
        """Let the test running end as it will, and no further test start (an operator's stop)."""
        self._no_more = True

    def _log_lost(self, reason: str) -> None:
        """The test's log was lost (called from the writer's thread, at once): stop the rig as
        ``[logging] on_failure`` says (stop, trip: emergency stop, indicate: run on); the test ends failed."""
        if self._recording is None:  # found as the log was closed: the run is over, stop nothing later
            return
        action = self.config.logging.on_failure
        op = self.supervisor.operator
        try:  # only queued: the loop acts on it at its next cycle
            if action == "stop":
                op.stop(source="log lost")
            elif action == "trip":
                op.estop(source="log lost")
        except RigError:
            pass

    def _interrupted_text(self) -> str:
        return self._describe_interrupt() if self._interrupts else ""

    def _describe_interrupt(self) -> str:
        return f"{self._why} (Ctrl-C)" if self._why == "SIGINT" else self._why

    def open_backend(self) -> None:
        """Start the supervisor's loop (it opens the backend) before any log or output directory is made:
        a backend that cannot be opened is a BackendError with its reason, and nothing was recorded."""
        sup = self.supervisor
        if sup.is_open:
            return
        said = sup.stream.subscribe(f"{self.source} opening")  # a loop's process that ends says why here
        try:
            self._open(sup, said)
        finally:
            sup.stream.unsubscribe(said)
        self._opened = True  # the first test's log starts with the loop's first cycle, at rest

    def _take_opening(self) -> bool:
        """True once after the backend was opened here: the test recorded now owns the loop's start."""
        opened, self._opened = self._opened, False
        return opened

    def _open(self, sup: Supervisor, said: Subscription) -> None:
        try:
            sup.open()
        except BackendError as exc:
            raise BackendError(f"backend {self.backend_name!r} cannot be opened: {exc}") from exc
        except RigError as exc:  # the loop ended as it started: the backend's own error, when it is known
            cause = sup.thread_error
            why = str(cause) if cause is not None else str(exc)
            raise BackendError(f"backend {self.backend_name!r} cannot be opened: {why}") from (cause or exc)
        if sup.state is State.OFF:  # the loop stopped as it opened the backend: its reason follows as it ends
            deadline = time.monotonic() + OPEN_REASON_WAIT_S
            why = ""
            while not why and sup.thread_error is None and time.monotonic() < deadline:
                events = [e for e in said.get_all(timeout=0.05) if isinstance(e, Event) and e.kind == "error"]
                why = events[0].message.split(LEFT_TO_WATCHDOG)[0] if events else ""
            cause = sup.thread_error
            why = (
                str(cause)
                if cause is not None
                else sup.loop_last_words(OPEN_REASON_WAIT_S) or why or "the control loop ended as it opened it"
            )
            raise BackendError(f"backend {self.backend_name!r} cannot be opened: {why}") from cause

    # -- one test --------------------------------------------------------------------------------
    def run_test(
        self,
        job: Job,
        *,
        campaign: str = "",
        total: int = 1,
        numbered: bool = False,
        on_log: Callable[[Path], None] | None = None,
    ) -> TestResult:
        """Run one test with its own log; whatever happens the log is closed with the test's status.

        Raises only what the log itself cannot survive (LogError) or a refusal that ran nothing
        (RigError: e.g. the rig not ready)."""
        active = self.begin_test(job, campaign=campaign, total=total, numbered=numbered, on_log=on_log)
        return self.end_test(active)

    def begin_test(
        self,
        job: Job,
        *,
        campaign: str = "",
        total: int = 1,
        numbered: bool = False,
        on_log: Callable[[Path], None] | None = None,
        auto_arm: bool = True,
    ) -> ActiveTest:
        """Open the test's log and hand the supervisor its plan. With the loop on its own thread this
        returns at once (the run starts at the loop's next cycle); otherwise the run happens here.
        ``auto_arm``: from ready the loop arms first; False: the rig must be armed already (an
        operator who armed it), or the loop refuses the run."""
        sup = self.supervisor
        log: Path | None = None
        rec: RunRecording | None = None
        plan = TestPlan(job, self.config, self.envelope, self._interrupted_text)
        if self.out_dir is not None:
            log = new_log_path(self.out_dir, job.name, job.number if numbered else None)
            info = run_info(
                job.procedure,
                self.config,
                test_name=job.name,
                campaign=campaign,
                operator=self.operator,
                backend=self.backend_name,
                parameters=job.parameters,
            )
            from_start = self._take_opening()
            try:
                rec = RunRecording(
                    sup,
                    log,
                    info,
                    self.config,
                    job.procedure.acceptance,
                    plan.yielded,
                    has_truth=sup.backend.has_truth,
                    listener=self.listener,
                    source=self.source,
                    on_log_lost=self._log_lost,
                    from_loop_start=from_start,
                )
            except BaseException:
                _discard(log)
                raise
            if on_log is not None:
                on_log(log)
        else:
            self._take_opening()  # nothing is recorded here: a later log starts with its own test
        self._recording = rec
        self.listener.test_started(job, total, str(log) if log is not None else "")
        active = ActiveTest(job, total, log, rec)
        if sup.runs_on_thread:
            active.pending = sup.start_run(
                plan, name=job.name, source=self.source, auto_arm=auto_arm, recorded=rec is not None
            )
            if self._interrupts:  # a signal just before the start found no run to stop: stop this one
                sup.operator.stop(source=f"{self._why} in {self.source}")
        else:
            active.outcome = self._outcome_of(lambda: sup.run(plan, name=job.name))
        return active

    def end_test(self, active: ActiveTest) -> TestResult:
        """Wait for the test's run to end (if it runs on the loop's thread), close its log, report it."""
        sup = self.supervisor
        try:
            if active.pending is not None:
                pending = active.pending
                active.outcome = self._outcome_of(pending.wait)
        finally:
            sup.flush()
            if active.recording is not None:
                active.recording.stop_reading()
            self._recording = None
        assert active.outcome is not None
        sup_status, reason, backend_error, other_error = active.outcome
        job, total = active.job, active.total
        res = sup.last_result
        ran = other_error is None and res is not None
        if ran and res is not None and not reason:
            sup_status, reason = res.status, res.reason
        duration = res.duration_s if ran and res is not None else 0.0
        interrupted = self._interrupts > 0
        if interrupted and sup_status in ("stopped", "estopped"):
            how = "stopped safely" if sup_status == "stopped" else "emergency stop"
            reason = f"{self._describe_interrupt()}: {how} ({reason})"
        status = run_status(sup_status, interrupted=interrupted, backend_failed=backend_error is not None)
        if other_error is not None:
            status = RunStatus.ABORTED
        rec = active.recording
        if rec is not None and rec.lost:  # the record is incomplete, whatever else ended the test
            status, reason = RunStatus.FAILED, f"{rec.lost}: rig {sup_status} ({reason})"
        verdicts = rec.close(status, reason) if rec is not None else []
        if rec is not None and rec.lost and status is not RunStatus.FAILED:  # found as the log was closed
            status, verdicts = RunStatus.FAILED, []
            reason = f"{rec.lost} (found as the log was closed): rig {sup_status} ({reason})"
        passed = all(v.passed for v in verdicts) if verdicts else None
        out = TestResult(
            job.number,
            job.name,
            status,
            verdict_for(status, passed),
            reason,
            duration,
            active.log,
            tuple(verdicts),
            res.segments if ran and res is not None else (),
            backend_failed=backend_error is not None,
        )
        self.listener.test_finished(out, total)
        if other_error is not None:
            raise other_error
        return out

    @staticmethod
    def _outcome_of(run: Callable[[], Any]) -> tuple[str, str, BaseException | None, BaseException | None]:
        """(supervisor status, reason, backend error, refusal) of a run, whatever it raised."""
        try:
            result = run()
            return result.status, result.reason, None, None
        except ProcedureError:  # the supervisor stopped safely; its result says why
            return "error", "", None, None
        except BackendError as exc:
            return "tripped", f"backend error: {exc}", exc, None
        except RigError as exc:  # e.g. run refused in this state: nothing ran
            return "error", str(exc), None, exc

    # -- a campaign ------------------------------------------------------------------------------
    def run_jobs(
        self,
        jobs: Sequence[Job],
        *,
        name: str,
        campaign: bool,
        source: str = "",
        resume: bool = True,
    ) -> CampaignResult:
        """Run ``jobs`` in order (a campaign's tests, or one procedure as one job), into ``out_dir``
        under its lock; a campaign resumes from its state file unless ``resume`` is False. Stops
        after a test that tripped, was aborted, lost its log, or lost its backend."""
        self._no_more = False
        self.open_backend()
        if self.out_dir is None:
            return self._run_jobs(list(jobs), name, None)
        prepare(self.out_dir)
        with DirectoryLock(self.out_dir):
            return self._run_jobs(list(jobs), name, self._state(name, campaign, source, resume))

    def _state(self, name: str, campaign: bool, source: str, resume: bool) -> CampaignState | None:
        if not campaign or self.out_dir is None:
            return None
        path = self.out_dir / f"{safe_name(name)}.campaign-state.json"
        return CampaignState.load(path, name, source) if resume else CampaignState(path, name, source)

    def start_jobs(
        self,
        jobs: Sequence[Job],
        *,
        name: str,
        campaign: bool,
        source: str = "",
        resume: bool = False,
        arm_first: bool = True,
    ) -> CampaignRun:
        """As :meth:`run_jobs`, for a front end whose own thread must stay free (the terminal UI) and a
        loop on its own thread: the first test is handed to the loop before this returns, the rest
        run on a thread of their own. ``CampaignRun.stop_after_this()`` lets no further test start.
        ``arm_first`` False: the first test needs the rig armed already (the operator armed it); the
        next ones are armed by the loop when the one before completed."""
        run = CampaignRun(self, list(jobs), name, campaign, source, resume, arm_first)
        run.start()
        return run

    def _run_jobs(
        self, jobs: list[Job], name: str, state: CampaignState | None, first: ActiveTest | None = None
    ) -> CampaignResult:
        total = len(jobs)
        results: list[TestResult] = []
        notes: list[str] = []
        self.listener.campaign_started(name, jobs)
        config_sha = sha256_text(self.config.text)
        for job in jobs:
            if self._interrupts:
                break
            if state is not None:
                rec = state.done(job.name, job.sha256)
                if rec is not None:
                    why = self._why_rerun(rec, job, config_sha)
                    if why is None:
                        self.listener.test_skipped(job, rec, total)
                        results.append(_skipped(job, rec))
                        continue
                    self.listener.test_rerun(job, why, total)
                    notes.append(f"test {job.number}/{total} {job.name}: {why}: running it again")
                elif state.changed(job.name, job.sha256):
                    why = "its procedure changed since it completed"
                    self.listener.test_rerun(job, why, total)
                    notes.append(f"test {job.number}/{total} {job.name}: {why}: running it again")
            if self._no_more and results:
                break
            try:
                if first is not None and job is first.job:
                    result = self._finish_recorded(first, state)
                else:
                    result = self._run_recorded(job, state, name, total, config_sha)
            except (LogError, RigError) as exc:
                if state is not None and job.name in state.tests and state.tests[job.name].status == "running":
                    try:
                        state.finish(job.name, RunStatus.ERROR.value, "", str(exc))
                    except LogError:
                        pass
                raise
            results.append(result)
            if result.backend_failed or result.status in (RunStatus.TRIPPED, RunStatus.ABORTED, RunStatus.FAILED):
                break
        assert self.out_dir is not None or state is None
        return CampaignResult(
            name,
            self.out_dir if self.out_dir is not None else Path("."),
            tuple(results),
            total,
            self._interrupts > 0,
            tuple(notes),
        )

    def _begin_recorded(
        self,
        job: Job,
        state: CampaignState | None,
        name: str,
        total: int,
        config_sha: str,
        numbered: bool,
        auto_arm: bool = True,
    ) -> ActiveTest:
        def started(log: Path) -> None:
            if state is not None:
                state.start(job.name, job.sha256, log, config_sha)

        return self.begin_test(job, campaign=name, total=total, numbered=numbered, on_log=started, auto_arm=auto_arm)

    def _finish_recorded(self, active: ActiveTest, state: CampaignState | None) -> TestResult:
        result = self.end_test(active)
        if state is not None:
            verdict = {Verdict.PASS: "pass", Verdict.FAIL: "fail"}.get(result.verdict, "")
            state.finish(active.job.name, result.status.value, verdict, result.reason)
        return result

    def _run_recorded(
        self, job: Job, state: CampaignState | None, name: str, total: int, config_sha: str
    ) -> TestResult:
        numbered = state is not None or total > 1
        campaign = name if state is not None or total > 1 else ""
        active = self._begin_recorded(job, state, campaign, total, config_sha, numbered)
        return self._finish_recorded(active, state)

    def _why_rerun(self, rec: Any, job: Job, config_sha: str) -> str | None:
        """None when the completed test's log checks (there, complete, same procedure and
        configuration); otherwise why it must run again."""
        from rig.logs import open_log

        if not rec.log:
            return "the state file names no log for it"
        path = Path(rec.log)
        if not path.is_file():
            return f"its log {path} is missing"
        try:
            log = open_log(path)
        except (LogError, OSError) as exc:
            return f"its log {path} cannot be read ({exc})"
        try:
            if log.status != RunStatus.COMPLETED.value:
                return f"its log {path} says {log.status!r}, not completed"
            if not log.complete:
                return f"its log {path} is not a complete record ({log.incomplete_note})"
            info = log.run_info
            if info.procedure_sha256 != sha256_text(job.procedure.text) or info.parameters != json_value(
                dict(job.parameters)
            ):
                return f"its log {path} records another procedure"
            if info.config_sha256 != config_sha:
                return f"its log {path} records another configuration (the rig configuration changed)"
        except (LogError, OSError, KeyError, ValueError) as exc:
            return f"its log {path} cannot be read ({exc})"
        finally:
            log.close()
        return None


def _skipped(job: Job, rec: Any) -> TestResult:
    earlier = {"pass": Verdict.PASS, "fail": Verdict.FAIL}.get(rec.verdict, Verdict.NO_CRITERIA)
    return TestResult(
        job.number,
        job.name,
        RunStatus.COMPLETED,
        Verdict.SKIPPED,
        f"completed in an earlier run: {earlier.value}",
        0.0,
        Path(rec.log) if rec.log else None,
        earlier=earlier,
    )


def _discard(path: Path) -> None:
    """Remove a reserved log that never got written (the writer failed to create it)."""
    try:
        if path.is_file() and path.stat().st_size == 0:
            path.unlink()
    except OSError:
        pass


class CampaignRun:
    """Jobs run by a RunEngine in the background (rig.session.engine.RunEngine.start_jobs)."""

    def __init__(
        self,
        engine: RunEngine,
        jobs: list[Job],
        name: str,
        campaign: bool,
        source: str,
        resume: bool,
        arm_first: bool = True,
    ) -> None:
        self.engine = engine
        self.arm_first = arm_first
        self.jobs = jobs
        self.name = name
        self.campaign = campaign
        self.source = source
        self.resume = resume
        self.result: CampaignResult | None = None
        self.error: BaseException | None = None
        self.error_shown = False  # for a front end that reports it once
        self.first: ActiveTest | None = None  # the test handed to the loop before start() returned
        self.done = threading.Event()
        self._lock: DirectoryLock | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        e = self.engine
        e._no_more = False
        e.open_backend()
        state: CampaignState | None = None
        if e.out_dir is not None:
            prepare(e.out_dir)
            self._lock = DirectoryLock(e.out_dir)
            self._lock.acquire()
        try:
            state = e._state(self.name, self.campaign, self.source, self.resume)
            config_sha = sha256_text(e.config.text)
            total = len(self.jobs)
            first = None
            if self.jobs and not (state is not None and state.done(self.jobs[0].name, self.jobs[0].sha256)):
                numbered = self.campaign or total > 1
                first = e._begin_recorded(
                    self.jobs[0], state, self.name if numbered else "", total, config_sha, numbered, self.arm_first
                )
            self.first = first
        except BaseException:
            self._release()
            raise
        self._thread = threading.Thread(target=self._main, args=(state, first), name="rig-campaign", daemon=True)
        self._thread.start()

    def _main(self, state: CampaignState | None, first: ActiveTest | None) -> None:
        try:
            self.result = self.engine._run_jobs(self.jobs, self.name, state, first)
        except BaseException as exc:  # noqa: BLE001 - kept for the front end to show
            self.error = exc
        finally:
            self._release()
            self.done.set()

    def _release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def stop_after_this(self) -> None:
        self.engine.stop_after_this()

    def wait(self, timeout_s: float | None = None) -> bool:
        return self.done.wait(timeout_s)
