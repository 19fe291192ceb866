"""The Python API: run a procedure or a campaign from a script or a notebook, follow it, stop it, and
read its logs. A thin front end over the run engine (rig.session), as `rig run` and `rig tui` are:
the same checks before anything moves, the same logs, the same statuses (rig.session.RunStatus);
exit codes belong to the command line only. docs/python-api.md has a worked example.

    import rig.api

    result = rig.api.run("procedures/paper/fig12_0N_2Hz.toml", backend="sim", out="out/nb")
    result.status                  # RunStatus.COMPLETED
    result.log                     # out/nb/fig12-0N-2Hz.h5
    result.segments_frame()        # per segment: completed, cycles, force error figures (pandas)

    run = rig.api.start("procedures/paper/campaign.toml", out="out/paper")  # returns at once
    run.stop()                     # from another cell or thread: a safe stop
    campaign = run.wait()          # CampaignResult; starting it again resumes it

    with rig.api.open_log(result.log) as log:
        df = log.frame(["force", "dp"], segment="(b) compensation on")
"""

from __future__ import annotations

import os
import threading
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rig.errors import RigError, UsageError
from rig.logs import Log, open_log
from rig.session.listener import RunListener
from rig.session.results import CampaignResult, TestResult
from rig.session.status import RunStatus, Verdict

if TYPE_CHECKING:
    from rig.backend import Backend
    from rig.config import RigConfig
    from rig.procedure import Campaign, Procedure
    from rig.session.campaign_state import TestRecord
    from rig.session.engine import RunEngine
    from rig.session.jobs import Job
    from rig.supervisor.frontend import Supervisor

__all__ = [
    "CampaignResult",
    "Log",
    "Progress",
    "Run",
    "RunStatus",
    "TestResult",
    "Verdict",
    "open_log",
    "run",
    "run_campaign",
    "start",
]

SOURCE = "rig.api"
PROGRESS_INTERVAL_S = 0.5  # test time between two "time" reports to a progress callback


@dataclass(frozen=True)
class Progress:
    """What a progress callback is told. ``kind`` says what happened:

    "campaign" (the tests are about to run; ``message`` is the campaign's name), "test" (a test
    started; ``log`` is its log), "segment" (a segment started), "time" (the test reached
    ``time_s``, at most every PROGRESS_INTERVAL_S of test time), "result" (a test ended:
    ``result``), "skipped" (resume: completed earlier, not run again), "rerun" (resume: completed
    earlier but run again, ``message`` says why), "message" (a note). ``time_s`` is the test's own
    time (its log's time base: 0 at its first row).
    """

    kind: str
    test: int = 0  # the test's number in the campaign (1-based); 0 before the first
    total: int = 0  # tests in the campaign (1 for a procedure)
    name: str = ""  # the test's name
    time_s: float = 0.0
    duration_s: float = 0.0  # the test's planned duration (its segments, without arming and stopping)
    segment: int = -1  # index of the segment running, -1 before the first
    segment_name: str = ""
    log: Path | None = None
    result: TestResult | None = None
    message: str = ""


class _CallbackListener(RunListener):
    """The run engine's listener for the API: each event as a :class:`Progress` to the caller's function.

    The engine calls it from its own threads; a callback that raises is reported once (a warning, and
    :attr:`Run.callback_error`) and not called again, so it can never cost the run or its log."""

    def __init__(self, callback: Callable[[Progress], None] | None, interval_s: float) -> None:
        self.callback = callback
        self.interval_s = interval_s
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._job: Job | None = None
        self._total = 0
        self._t0: float | None = None  # the loop's clock at the test's first report: its time 0
        self._next = 0.0
        self._segment = -1
        self._segment_name = ""
        self._log: Path | None = None

    def _tell(self, kind: str, **fields: Any) -> None:
        if self.callback is None or self.error is not None:
            return
        job = self._job
        try:
            self.callback(
                Progress(
                    kind,
                    test=job.number if job is not None else 0,
                    total=self._total,
                    name=job.name if job is not None else "",
                    duration_s=job.duration_s if job is not None else 0.0,
                    segment=self._segment,
                    segment_name=self._segment_name,
                    log=self._log,
                    **fields,
                )
            )
        except Exception as exc:  # noqa: BLE001 - the caller's code must not stop the run or lose its log
            self.error = exc
            warnings.warn(f"rig.api: the progress callback raised {exc!r}; it is not called again", stacklevel=1)

    def _test_time(self, loop_time_s: float) -> float:
        if self._t0 is None:
            self._t0 = loop_time_s
        return loop_time_s - self._t0

    def campaign_started(self, name: str, jobs: list[Job]) -> None:
        with self._lock:
            self._total = len(jobs)
            self._tell("campaign", message=name)

    def test_skipped(self, job: Job, record: TestRecord, total: int) -> None:
        with self._lock:
            self._job, self._total, self._log = job, total, Path(record.log) if record.log else None
            self._tell("skipped", message=f"completed in an earlier run: {record.verdict or 'ok'}")

    def test_rerun(self, job: Job, why: str, total: int) -> None:
        with self._lock:
            self._job, self._total = job, total
            self._tell("rerun", message=why)

    def test_started(self, job: Job, total: int, log: str) -> None:
        with self._lock:
            self._job, self._total, self._log = job, total, Path(log) if log else None
            self._t0, self._next, self._segment, self._segment_name = None, 0.0, -1, ""
            self._tell("test")

    def segment_started(self, index: int, name: str, time_s: float) -> None:
        with self._lock:
            self._segment, self._segment_name = index, name
            self._tell("segment", time_s=self._test_time(time_s))

    def progress(self, time_s: float) -> None:
        with self._lock:
            t = self._test_time(time_s)
            if t >= self._next:
                self._next = t + self.interval_s
                self._tell("time", time_s=t)

    def test_finished(self, result: TestResult, total: int) -> None:
        with self._lock:
            self._tell("result", time_s=result.duration_s, result=result)

    def message(self, text: str) -> None:
        with self._lock:
            self._tell("message", message=text)


class Run:
    """A procedure or campaign running in the background (from :func:`start`).

    :meth:`stop` asks for a safe stop (force ramped to zero, shutoff valve de-energised, the log closed
    as "aborted"); called again, or :meth:`estop`, an emergency stop. :meth:`wait` returns the
    :class:`CampaignResult`. Every method may be called from any thread or notebook cell."""

    def __init__(self, engine: RunEngine, supervisor: Supervisor, jobs: list[Job], name: str, campaign: bool,
                 source: str, resume: bool, listener: _CallbackListener) -> None:  # fmt: skip
        self.name = name
        self.campaign = campaign
        self.out_dir = engine.out_dir
        self._engine = engine
        self._supervisor = supervisor
        self._listener = listener
        self._result: CampaignResult | None = None
        self._error: BaseException | None = None
        self._done = threading.Event()
        # not a daemon: a script that ends without waiting still gets its logs closed and the rig left safe
        self._thread = threading.Thread(
            target=self._main, args=(jobs, name, campaign, source, resume), name=f"rig-api {name}"
        )
        self._thread.start()

    def _main(self, jobs: list[Job], name: str, campaign: bool, source: str, resume: bool) -> None:
        try:
            self._result = self._engine.run_jobs(jobs, name=name, campaign=campaign, source=source, resume=resume)
        except BaseException as exc:  # noqa: BLE001 - raised to the caller by wait()
            self._error = exc
        finally:
            try:
                self._supervisor.close()
            except BaseException as exc:  # noqa: BLE001
                if self._error is None:
                    self._error = exc
            self._done.set()

    @property
    def done(self) -> bool:
        """The run has ended (every test, the safe stop, the logs closed)."""
        return self._done.is_set()

    @property
    def callback_error(self) -> BaseException | None:
        """What the progress callback raised, if it did (it was not called again after that)."""
        return self._listener.error

    def stop(self) -> None:
        """A safe stop of the test running, and no further test of the campaign (again: an emergency stop)."""
        if not self.done:
            self._engine.interrupt("stop from rig.api")

    def estop(self) -> None:
        """An emergency stop: outputs off at once, shutoff valve de-energised, bypass open."""
        if not self.done and self._engine.interrupt("stop from rig.api") < 2:
            self._engine.interrupt("emergency stop from rig.api")

    def stop_after_this(self) -> None:
        """Let the test running end as it will, and start no further test."""
        self._engine.stop_after_this()

    def wait(self, timeout_s: float | None = None) -> CampaignResult:
        """Block until the run ends and return its result; raise what ended it if it could not run
        (a backend that cannot be opened: BackendError; its log lost: LogError). TimeoutError after
        ``timeout_s``. A KeyboardInterrupt while waiting (Ctrl-C, a notebook's interrupt) stops the run
        safely before it is raised."""
        try:
            if not self._done.wait(timeout_s):
                raise TimeoutError(f"{self.name}: still running after {timeout_s:g} s")
        except KeyboardInterrupt:
            self.stop()
            self._done.wait()
            raise
        self._thread.join()
        if self._error is not None:
            raise self._error
        assert self._result is not None
        return self._result


def _config(config: str | Path | Sequence[str | Path] | RigConfig | None) -> RigConfig:
    from rig.config import RigConfig, load_config

    if isinstance(config, RigConfig):
        return config
    if config is None or isinstance(config, (str, Path)):
        return load_config(config)
    return load_config([str(c) for c in config])


def start(
    file: str | Path | Procedure | Campaign,
    *,
    backend: str | Backend = "sim",
    backend_options: Mapping[str, Any] | None = None,
    config: str | Path | Sequence[str | Path] | RigConfig | None = None,
    out: str | Path | None = None,
    operator: str | None = None,
    progress: Callable[[Progress], None] | None = None,
    progress_interval_s: float = PROGRESS_INTERVAL_S,
    resume: bool = True,
    procedure_dirs: Sequence[str | Path] = (),
) -> Run:
    """Check ``file`` (a procedure or campaign, or one already loaded) and start running it; returns at once.

    ``backend``: a name in rig.backend.BACKENDS (the loop runs in a process of its own, as under
    `rig run`, and builds it with ``backend_options``: JSON values, e.g. ``{"seed": 7}`` for "sim"),
    or a Backend object (the loop runs on a thread here). ``config``: configuration file(s) over the
    demonstrator, or a RigConfig. ``out``: the directory of the logs (default out/<name>).
    ``resume``: a campaign run again skips the tests that completed (their logs checked).
    ``progress`` is called with a :class:`Progress` from the engine's threads: keep it quick.
    Refused input raises ProcedureError (or ConfigError) before anything moves."""
    from rig.backend import backend_names
    from rig.procedure import Campaign, Envelope, Procedure, check, load
    from rig.session.engine import RunEngine
    from rig.session.jobs import jobs_for
    from rig.session.outdir import safe_name
    from rig.supervisor import Supervisor

    cfg = _config(config)
    target = file if isinstance(file, (Procedure, Campaign)) else load(file, cfg, procedure_dirs=procedure_dirs)
    env = Envelope.from_config(cfg)
    plan = check(target, cfg, env)
    jobs = jobs_for(target, plan)
    campaign = isinstance(target, Campaign)
    name = target.name
    who = operator or (target.operator if isinstance(target, Campaign) else "") or os.environ.get("USER", "")
    out_dir = Path(out) if out is not None else Path("out") / safe_name(name)
    if isinstance(backend, str):  # as `rig run`: the loop in a process of its own, the backend opened there
        if backend not in backend_names():
            raise UsageError(f"unknown backend {backend!r} (known: {', '.join(backend_names())})")
        backend_name = backend
        sup = Supervisor(cfg, backend, options=dict(backend_options or {}))
    else:  # a Backend object: the loop on a thread of this process
        if backend_options:
            raise UsageError("backend_options go with a backend name, not a Backend object")
        backend_name = backend.name
        sup = Supervisor(cfg, backend)
    listener = _CallbackListener(progress, progress_interval_s)
    try:
        engine = RunEngine(
            sup, cfg, out_dir=out_dir, operator=who, backend_name=backend_name, source=SOURCE, listener=listener,
            envelope=env,
        )  # fmt: skip
        return Run(engine, sup, jobs, name, campaign, str(target.source), resume, listener)
    except BaseException:
        sup.close()
        raise


def run(file: str | Path | Procedure, **options: Any) -> TestResult:
    """Run one procedure to its end (options as :func:`start`) and return how it ended."""
    from rig.procedure import Campaign, load

    if isinstance(file, (str, Path)):
        options["config"] = cfg = _config(options.get("config"))
        target = load(file, cfg, procedure_dirs=options.get("procedure_dirs", ()))
        if isinstance(target, Campaign):
            raise UsageError(f"{file}: a campaign: run it with rig.api.run_campaign")
        file = target
    elif isinstance(file, Campaign):
        raise UsageError(f"campaign {file.name!r}: run it with rig.api.run_campaign")
    result = start(file, **options).wait()
    if not result.results:
        raise RigError(f"{result.name}: the test did not run")
    return result.results[0]


def run_campaign(file: str | Path | Campaign, **options: Any) -> CampaignResult:
    """Run a campaign (resumed from its state file unless ``resume=False``; options as :func:`start`)."""
    return start(file, **options).wait()
