"""Recording one test run: where its log goes, what the log says the run was, and the reader that
feeds the log from the supervisor's stream until it is closed with how the run ended.

``rig run`` and ``rig tui`` both record every test they run through this module, so a log looks
the same whoever started the test: the same file name, the same provenance (configuration and
procedure text, operator, backend, seed, campaign, parameters), the same acceptance verdicts in a
closing ``result`` event, and the same final status (completed, stopped, tripped or aborted, with
the reason).

    rec = RunRecording(sup.stream, run_log_path(out, name), run_info(proc, config, ...), config,
                       proc.acceptance, yielded, has_truth=...)
    ... the supervisor runs the test ...
    rec.stop_reading()                        # after sup.flush(): every row and event is in
    outcome = rec.close(status, reason, duration_s)

``close_at_run_end=True`` is for a supervisor on its own thread (the terminal UI): the reader
stops at the run's ``run_end`` event and closes the log itself, off the caller's thread.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS
from rig.cli import EXIT_ABORTED, EXIT_BACKEND, EXIT_FAILED, EXIT_INVALID, EXIT_OK, EXIT_TRIPPED
from rig.errors import LogError
from rig.procedure.acceptance import AcceptanceTracker, Criterion, Verdict
from rig.procedure.protocol import Segment
from rig.procedure.state import log_path
from rig.stream import Event, SampleBlock, Stream, Subscription
from rig.supervisor.lifecycle import State

if TYPE_CHECKING:
    from rig.config import RigConfig
    from rig.logs import RunInfo
    from rig.procedure.loader import Procedure
    from rig.procedure.progress import Progress

I_TIME, I_FC, I_F, I_STATE = (CONTROL_INDEX[n] for n in ("time", "force_command", "force", "state"))
IN_PROCEDURE = (State.RUNNING.code, State.HOLDING.code)
SUBSCRIPTION_BLOCKS = 1_000_000  # the reader keeps up; this only bounds memory if it cannot


class Interrupts(Protocol):
    """Signals received while a test runs (rig run's Ctrl-C counter): each is noted in the log."""

    count: int
    signal_name: str


# --- the log's name and provenance -----------------------------------------------------------------


def run_log_path(out_dir: Path, name: str, number: int | None = None) -> Path:
    """A new log for test ``name``: ``name.h5`` alone, ``NN-name.h5`` as test ``number`` of a campaign;
    never over an earlier log (``...-attempt2.h5``, ...)."""
    return log_path(out_dir, number, name)


def run_info(
    proc: Procedure,
    config: RigConfig,
    *,
    test_name: str,
    campaign: str,
    operator: str,
    backend: str,
    parameters: dict[str, Any],
) -> RunInfo:
    """The provenance a log stores for one test of ``proc`` on ``backend`` (a name in rig.backend.BACKENDS)."""
    from rig.logs import RunInfo, config_as_dict

    return RunInfo(
        test_name=test_name,
        campaign=campaign,
        procedure_name=proc.name,
        procedure_text=proc.text,
        config_text=config.text,
        config_parsed=config_as_dict(config),
        operator=operator,
        backend=backend,
        seed=config.simulation.seed if backend == "sim" else None,
        rate_Hz=config.control.rate_Hz,
        parameters=dict(parameters),
        notes=f"{proc.source}; sha256 {proc.sha256}",
    )


# --- how a test ended ------------------------------------------------------------------------------


@dataclass
class Outcome:
    status: str  # completed | stopped | tripped | aborted | error
    verdict: str  # PASS | FAIL | OK | STOPPED | TRIPPED | ABORTED | ERROR
    reason: str
    duration_s: float
    verdicts: list[Verdict] = field(default_factory=list)
    exit_code: int = EXIT_OK

    @property
    def log_status(self) -> str:
        """The log's final status (rig.logs FINAL_STATUSES): a procedure error ends as 'aborted'."""
        return "aborted" if self.status == "error" else self.status

    @property
    def ok(self) -> bool:
        return self.verdict in ("PASS", "OK")


def log_status(run_status: str, interrupted: bool) -> str:
    """The log status of a run the supervisor ended with ``run_status`` (RunResult.status);
    ``interrupted``: the operator's program ended it (Ctrl-C, the UI closed)."""
    if run_status == "completed":
        return "completed"
    if interrupted and run_status in ("stopped", "estopped"):
        return "aborted"
    if run_status in ("tripped", "estopped"):
        return "tripped"
    if run_status == "stopped":
        return "stopped"
    return "aborted"  # a procedure error ended it: the supervisor stopped safely


def outcome(
    run_status: str, reason: str, duration_s: float, verdicts: list[Verdict], interrupted: bool, backend_failed: bool
) -> Outcome:
    status = log_status(run_status, interrupted)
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


def result_line(number: int, total: int, name: str, out: Outcome, log: Path) -> str:
    """``test 2/9 name: PASS in 12.0 s, <verdicts>; log <path>`` (or how and why it ended early)."""
    head = f"test {number}/{total} {name}: {out.verdict}"
    if out.status == "completed":
        head += f" in {out.duration_s:.1f} s"
        if out.verdicts:
            shown = [v for v in out.verdicts if not v.passed] or out.verdicts
            head += ", " + "; ".join(verdict_text(v) for v in shown)
    else:
        head += f" after {out.duration_s:.1f} s: {out.reason}"
    return f"{head}; log {log}"


def verdict_text(v: Verdict) -> str:
    if v.passed:
        lim = v.criterion.max_residual_force_N
        limit = f" <= {lim:g} N" if lim is not None else ""
        return f"{v.segment}: |F - Fc| {v.residual_force_N:.0f} N{limit}"
    return v.message


# --- the stream reader: log, acceptance, progress ----------------------------------------------------


class StreamReader(threading.Thread):
    """Drains the supervisor's stream for one test: to the log writer (decimated per segment's
    acquisition rate), the acceptance tracker and the progress line.

    ``stop_at_run_end``: stop by itself after the run's ``run_end`` event (kept in ``run_end``),
    then call ``on_run_end`` in this thread; otherwise it reads until :meth:`finish`.
    """

    def __init__(
        self,
        sub: Subscription,
        writer: Any,
        tracker: AcceptanceTracker,
        progress: Progress | None,
        segments: list[Segment],
        rate_Hz: float,
        interrupts: Interrupts | None = None,
        *,
        source: str = "rig run",
        stop_at_run_end: bool = False,
        on_run_end: Callable[[], None] | None = None,
    ) -> None:
        super().__init__(name=f"{source.replace(' ', '-')}-reader", daemon=True)
        self.sub, self.writer, self.tracker, self.progress = sub, writer, tracker, progress
        self.segments = segments
        self.rate_Hz = rate_Hz
        self.interrupts = interrupts
        self.source = source
        self.stop_at_run_end = stop_at_run_end
        self.on_run_end = on_run_end
        self._noted = interrupts.count if interrupts is not None else 0
        self._stop_flag = threading.Event()
        self.segment = -1
        self._seg_start = 0.0
        self._ratio = 1
        self.last_time = 0.0
        self.run_end: Event | None = None
        self.error: BaseException | None = None

    def finish(self) -> None:
        """Read what is queued, then stop (the supervisor flushed its partial block before this)."""
        self._stop_flag.set()
        if threading.current_thread() is not self:
            self.join()

    def run(self) -> None:
        try:
            while self.run_end is None:
                stopping = self._stop_flag.is_set()
                items = self.sub.get_all(timeout=0.05)
                for item in items:
                    self._handle(item)
                    if self.stop_at_run_end and isinstance(item, Event) and item.kind == "run_end":
                        self.run_end = item  # what follows belongs to no test
                        break
                self._note_interrupts()
                if stopping and not items:
                    return
        except BaseException as exc:  # noqa: BLE001 - reported by the caller after the run
            self.error = exc
        if self.run_end is not None and self.on_run_end is not None:
            self.on_run_end()

    def _note_interrupts(self) -> None:
        ints = self.interrupts
        if ints is not None and ints.count != self._noted:
            self._noted = ints.count
            what = "safe stop" if self._noted == 1 else "emergency stop"
            self.writer.submit(
                Event(
                    self.last_time,
                    "operator",
                    "",
                    f"{ints.signal_name} received: {what} requested by {self.source}",
                    {"signal": ints.signal_name, "count": self._noted},
                )
            )

    def _handle(self, item: Any) -> None:
        if isinstance(item, SampleBlock):
            self._block(item)
            return
        if item.kind == "segment":
            data = item.data or {}
            self.segment = self.tracker.start_segment(str(data.get("name", "")), item.time_s)
            self._seg_start = item.time_s
            index = int(data.get("index", self.segment))
            rate = getattr(self.segments[index], "acquisition_rate_Hz", None) if index < len(self.segments) else None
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


# --- one test's log ----------------------------------------------------------------------------------


class RunRecording:
    """One test's HDF5 log, fed from the supervisor's stream from now until it is closed.

    Create it just before the supervisor starts the test (it subscribes at once); ``segments``
    is the list the checked plan fills as it hands segments over (rig.procedure.envelope.guarded),
    for each segment's acquisition rate. Whatever ends the test, :meth:`close` stamps the log
    with its final status and a ``result`` event with the acceptance verdicts.
    """

    def __init__(
        self,
        stream: Stream,
        path: Path,
        info: RunInfo,
        config: RigConfig,
        acceptance: Sequence[Criterion],
        segments: list[Segment],
        *,
        has_truth: bool,
        progress: Progress | None = None,
        interrupts: Interrupts | None = None,
        source: str = "rig run",
        close_at_run_end: bool = False,
    ) -> None:
        from rig.logs import LogWriter

        self.path = path
        self.info = info
        self.source = source
        self.stream = stream
        self.interrupted = ""  # set (to why) when the operator's program ends the test early
        self.outcome: Outcome | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.writer = LogWriter(
            path,
            info,
            channels=CONTROL_CHANNELS,
            truth_channels=TRUTH_CHANNELS if has_truth else None,
            settings=config.logging,
        )
        self.writer.start()
        self.tracker = AcceptanceTracker(tuple(acceptance))
        self.sub = stream.subscribe(f"{source} {info.test_name}", maxsize=SUBSCRIPTION_BLOCKS)
        self.reader = StreamReader(
            self.sub,
            self.writer,
            self.tracker,
            progress,
            segments,
            config.control.rate_Hz,
            interrupts,
            source=source,
            stop_at_run_end=close_at_run_end,
            on_run_end=self._close_at_run_end if close_at_run_end else None,
        )
        self.reader.start()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def wait_closed(self, timeout_s: float | None = None) -> bool:
        return self._closed.wait(timeout_s)

    def stop_reading(self) -> None:
        """Read what the stream holds for this test, then stop reading it."""
        self.reader.finish()
        self.stream.unsubscribe(self.sub)

    def close(
        self,
        run_status: str,
        reason: str,
        duration_s: float,
        *,
        interrupted: bool = False,
        backend_failed: bool = False,
    ) -> Outcome:
        """Stop reading, write the result event and close the log with the run's final status.

        ``run_status`` is the supervisor's (RunResult.status, or 'error'). Closing twice returns
        the first outcome. LogError if the log could not be written or the stream not read.
        """
        with self._lock:
            if self.outcome is not None:
                return self.outcome
            try:
                self.stop_reading()
                verdicts = self.tracker.verdicts() if run_status == "completed" else []
                out = outcome(run_status, reason, duration_s, verdicts, interrupted, backend_failed)
                self.outcome = out
                self.writer.submit(
                    Event(
                        self.reader.last_time,
                        "result",
                        "",
                        f"{self.source}: {out.verdict}: {reason}",
                        {
                            "verdict": out.verdict,
                            "status": out.status,
                            "acceptance": [
                                {
                                    "segment": v.segment,
                                    "passed": v.passed,
                                    "message": v.message,
                                    "residual_force_N": v.residual_force_N,
                                    "rms_force_error_N": v.rms_force_error_N,
                                }
                                for v in verdicts
                            ],
                        },
                    )
                )
                try:
                    self.writer.close(out.log_status, reason)
                finally:
                    if self.reader.error is not None:
                        raise LogError(
                            f"{self.path}: reading the stream failed: {self.reader.error!r}"
                        ) from self.reader.error
                return out
            except BaseException as exc:
                self.error = exc
                raise
            finally:
                self._closed.set()

    def _close_at_run_end(self) -> None:
        """In the reader's thread, after the run's run_end event: close with the status it gives."""
        ev = self.reader.run_end
        assert ev is not None
        data = ev.data or {}
        status, reason = str(data.get("status", "error")), str(data.get("reason", ""))
        why = self.interrupted
        if why and status in ("stopped", "estopped"):
            how = "stopped safely" if status == "stopped" else "emergency stop"
            reason = f"{why}: {how} ({reason})"
        try:
            self.close(status, reason, float(data.get("duration_s", 0.0)), interrupted=bool(why))
        except BaseException:  # noqa: BLE001 - kept in self.error for the caller to show
            pass
