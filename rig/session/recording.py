"""Recording one test: where its log goes, what the log says the test was, and the reader that feeds
the log from the supervisor's stream until it is closed with how the test ended.

Every test the run engine runs is recorded here, whoever asked for it (`rig run`, `rig tui`, the
Python API), so a log looks the same: the same file name, the same provenance (configuration and
procedure text, operator, backend, seed, campaign, parameters), the same acceptance verdicts in a
closing ``result`` event, and the same final status (a rig.session.status.RunStatus value, with the
reason).

    rec = RunRecording(sup, path, run_info(proc, config, ...), config, proc.acceptance, yielded,
                       has_truth=...)
    ... the supervisor runs the test ...
    rec.stop_reading()                        # after sup.flush(): every row and event is in
    verdicts = rec.close(RunStatus.COMPLETED, reason)
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.channels import CONTROL_INDEX, TRUTH_CHANNELS
from rig.errors import LogError
from rig.procedure.acceptance import AcceptanceTracker, Criterion, Verdict
from rig.procedure.protocol import Segment
from rig.session.status import RunStatus, verdict_for
from rig.stream import Event, SampleBlock, Subscription
from rig.supervisor.lifecycle import State

if TYPE_CHECKING:
    from rig.config import RigConfig
    from rig.logs.runinfo import RunInfo
    from rig.procedure.loader import Procedure
    from rig.session.listener import RunListener
    from rig.supervisor.frontend import Supervisor

I_TIME, I_FC, I_F, I_STATE = (CONTROL_INDEX[n] for n in ("time", "force_command", "force", "state"))
IN_PROCEDURE = (State.RUNNING.code, State.HOLDING.code)
SUBSCRIPTION_BLOCKS = 1_000_000  # the reader keeps up; this only bounds memory if it cannot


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
    from rig.logs.runinfo import RunInfo, config_as_dict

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


class StreamReader(threading.Thread):
    """Drains the supervisor's stream for one test: the acceptance tracker and the listener's
    progress (the log itself is written by the recorder, from the loop's rings)."""

    def __init__(
        self,
        sub: Subscription,
        tracker: AcceptanceTracker,
        listener: RunListener | None,
        segments: list[Segment],
        *,
        source: str = "rig run",
    ) -> None:
        super().__init__(name=f"{source.replace(' ', '-')}-reader", daemon=True)
        self.sub, self.tracker, self.listener = sub, tracker, listener
        self.segments = segments
        self.source = source
        self._stop_flag = threading.Event()
        self.segment = -1
        self.last_time = 0.0
        self.run_end: Event | None = None
        self.error: BaseException | None = None
        self._wake = Event(0.0, "wake", "", "", {})  # put by finish(): the reader reads up to it and stops

    def finish(self) -> None:
        """Read what is queued (through the run's end), then stop (the supervisor flushed its partial
        block before this)."""
        self._stop_flag.set()
        self.sub.put(self._wake)  # behind everything queued: once it is read, all before it is
        if threading.current_thread() is not self:
            self.join()

    def run(self) -> None:
        try:
            while True:
                stopping = self._stop_flag.is_set()
                items = self.sub.get_all(timeout=0.05)
                for item in items:
                    if item is self._wake:
                        return  # what follows it came after the test (a loop on its own thread goes on)
                    self._handle(item)
                if stopping and (not items or self.run_end is not None):  # a loop on its own thread
                    return  # goes on publishing after the run's end: what follows is no part of it
        except BaseException as exc:  # noqa: BLE001 - reported by the caller after the run
            self.error = exc

    def _handle(self, item: Any) -> None:
        if isinstance(item, SampleBlock):
            self._block(item)
            return
        if item.kind == "segment":
            data = item.data or {}
            f_max = data.get("max_frequency_Hz")
            f_max = float(f_max) if isinstance(f_max, (int, float)) and not isinstance(f_max, bool) else None
            self.segment = self.tracker.start_segment(str(data.get("name", "")), item.time_s, f_max)
            index = int(data.get("index", self.segment))
            if self.listener is not None:
                self.listener.segment_started(index, str(data.get("name", "")), item.time_s)
        elif item.kind == "run_end":
            self.run_end = item

    def _block(self, block: SampleBlock) -> None:
        rows = block.rows
        if rows.shape[0] == 0:
            return
        t = rows[:, I_TIME]
        inside = np.isin(rows[:, I_STATE], IN_PROCEDURE)
        if self.segment >= 0 and inside.any():
            self.tracker.add(self.segment, t[inside], rows[inside, I_FC], rows[inside, I_F])
        self.last_time = float(t[-1])
        if self.listener is not None:
            self.listener.progress(self.last_time)


class RunRecording:
    """One test's HDF5 log, written by the supervisor's recorder from now until it is closed.

    Create it just before the supervisor starts the test: the recorder (rig.recorder, a process of
    its own beside the loop's) opens the log and writes every row and event the loop publishes,
    decimated to each segment's acquisition rate; this front end reads the same rows from the
    stream for the acceptance verdicts and the listener's progress. Whatever ends the test,
    :meth:`close` stamps the log with its final status and a ``result`` event with the verdicts.

    If the log is lost during the test (a write failed: disk full, I/O error; the recorder fell
    behind a paced loop, died or went silent), ``on_log_lost(reason)`` is called at once from the
    recorder client's thread (the engine stops the rig from there) and :attr:`lost` holds the
    reason ("log lost (...)"); the test must then end as failed.
    """

    def __init__(
        self,
        supervisor: Supervisor,
        path: Path,
        info: RunInfo,
        config: RigConfig,
        acceptance: Sequence[Criterion],
        segments: list[Segment],
        *,
        has_truth: bool,
        listener: RunListener | None = None,
        source: str = "rig run",
        on_log_lost: Callable[[str], None] | None = None,
        from_loop_start: bool = False,
    ) -> None:
        from rig.recorder.client import recorder_for

        self.path = path
        self.info = info
        self.source = source
        self.supervisor = supervisor
        self.stream = supervisor.stream
        self.verdicts: list[Verdict] | None = None  # set when closed
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        # what the log begins with: what the stream delivers from now on (as a subscriber made now
        # gets); a supervisor opened for this test (``from_loop_start``: by the engine, just before
        # it): everything since its loop began
        start = supervisor.published_counts() if supervisor.is_open and not from_loop_start else (0, 0)
        self.recorder = recorder_for(supervisor)
        self.recorder.open(
            path,
            info,
            config.logging,
            has_truth=has_truth,
            overwrite=path.exists() and path.stat().st_size == 0,  # the empty file reserved for it
            start=start,
            on_lost=on_log_lost,
            time_offset_s=None,  # the test's own time: its first row is t = 0, the loop's clock there kept
        )
        self.tracker = AcceptanceTracker(tuple(acceptance))
        self.sub = self.stream.subscribe(f"{source} {info.test_name}", maxsize=SUBSCRIPTION_BLOCKS)
        self.reader = StreamReader(self.sub, self.tracker, listener, segments, source=source)
        self.reader.start()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    @property
    def lost(self) -> str | None:
        """None while the log is intact; the reason ("log lost (...)") once it is not."""
        return self.recorder.lost

    def note(self, kind: str, message: str, data: dict[str, Any]) -> None:
        """An event of the front end's own (a signal received), in the log at the latest row's time."""
        self.recorder.note(kind, message, data)

    def stop_reading(self) -> None:
        """Read what the stream holds for this test, then stop reading it."""
        self.reader.finish()
        self.stream.unsubscribe(self.sub)

    def close(self, status: RunStatus, reason: str) -> list[Verdict]:
        """Stop reading, have the recorder write the result event and close the log with the test's
        final status once it has every row and event the stream delivered.

        Returns the acceptance verdicts (none unless the test completed). Closing twice returns the
        first verdicts. A log lost during the test or at its close raises nothing: :attr:`lost` says
        so, and the file says "failed" where it still could. LogError if the stream could not be read."""
        with self._lock:
            if self.verdicts is not None:
                return self.verdicts
            try:
                self.supervisor.flush()
                through = self.supervisor.read_counts()
                self.stop_reading()
                verdicts = self.tracker.verdicts() if status is RunStatus.COMPLETED else []
                self.verdicts = verdicts
                passed = all(v.passed for v in verdicts) if verdicts else None
                verdict = verdict_for(status, passed)
                result = Event(
                    self.reader.last_time,
                    "result",
                    "",
                    f"{self.source}: {verdict.value}: {reason}",
                    {
                        "verdict": verdict.value,
                        "status": status.value,
                        "acceptance": [
                            {
                                "segment": v.segment,
                                "passed": v.passed,
                                "message": v.message,
                                "residual_force_N": v.residual_force_N,
                                "rms_force_error_N": v.rms_force_error_N,
                                "raw_half_peak_to_peak_N": v.raw_half_peak_to_peak_N,
                                "hf_rms_N": v.hf_rms_N,
                                "oscillating": v.oscillating,
                                "oscillation_Hz": v.oscillation_Hz,
                            }
                            for v in verdicts
                        ],
                    },
                )
                final = RunStatus.FAILED.value if self.lost else status.value
                try:
                    self.recorder.close(final, self.lost or reason, _jsonable_event(result), through)
                except LogError:
                    self.verdicts = verdicts = []  # lost at close: the caller reads .lost
                finally:
                    if self.reader.error is not None:
                        raise LogError(
                            f"{self.path}: reading the stream failed: {self.reader.error!r}"
                        ) from self.reader.error
                return verdicts
            except BaseException as exc:
                self.error = exc
                raise
            finally:
                self._closed.set()


def _jsonable_event(ev: Event) -> Event:
    """The event with its data made plain JSON values (numpy scalars and arrays as numbers and lists),
    to travel to the recorder."""
    from rig.supervisor.event_ring import _jsonable

    return Event(ev.time_s, ev.kind, ev.state, ev.message, json.loads(json.dumps(ev.data, default=_jsonable)))


__all__ = ["TRUTH_CHANNELS", "RunRecording", "StreamReader", "run_info"]
