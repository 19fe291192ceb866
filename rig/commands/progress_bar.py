"""Progress of a run on stderr, for `rig run`: test n of m, the segment, and the time left.

On a terminal, one line redrawn at most ten times a second; elsewhere (a pipe, a CI log), one
line per segment, so an unattended run's output says what it was doing. Time left is the
planned rig time still to run, scaled by how fast rig time has passed on the wall clock so
far (a lockstep simulator runs faster than real time, hardware at 1:1).
"""

from __future__ import annotations

import sys
import threading
import time
from typing import TYPE_CHECKING, TextIO

from rig.session.listener import RunListener
from rig.session.results import TestResult, result_line

if TYPE_CHECKING:
    from rig.session.campaign_state import TestRecord
    from rig.session.jobs import Job

BAR_WIDTH = 20
REDRAW_S = 0.1


def _clock(seconds: float) -> str:
    seconds = max(0.0, seconds)
    if seconds < 60:
        return f"{seconds:.0f} s"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Fed by the run's stream reader (rig time) and the campaign loop (tests)."""

    def __init__(
        self, total_tests: int, remaining_after_s: list[float], out: TextIO | None = None, tty: bool | None = None
    ) -> None:
        self.out = out if out is not None else sys.stderr
        self.tty = self.out.isatty() if tty is None else tty
        self.total = total_tests
        self._after = remaining_after_s  # planned rig time of the tests after test n (index n-1)
        self._lock = threading.Lock()
        self._n = 0
        self._name = ""
        self._planned = 0.0
        self._segments = 0
        self._seg = ""
        self._seg_index = -1
        self._t0: float | None = None  # rig time the test's first segment started
        self._t = 0.0
        self._rig_done = 0.0  # rig seconds of earlier tests this session
        self._wall0 = time.monotonic()
        self._last_draw = 0.0
        self._drawn = False

    def test_started(self, n: int, name: str, planned_s: float, segments: int) -> None:
        with self._lock:
            self._n, self._name, self._planned, self._segments = n, name, planned_s, segments
            self._seg, self._seg_index, self._t0, self._t = "", -1, None, 0.0

    def segment_started(self, index: int, name: str, time_s: float) -> None:
        with self._lock:
            if self._t0 is None:
                self._t0 = time_s
            self._seg_index, self._seg, self._t = index, name, time_s
            if not self.tty:
                self.out.write(
                    f"[test {self._n}/{self.total}] {self._name}: segment {index + 1}/{self._segments} "
                    f"{name}; about {_clock(self._left())} left\n"
                )
                self.out.flush()
            else:
                self._draw(force=True)

    def update(self, time_s: float) -> None:
        with self._lock:
            self._t = time_s
            if self.tty:
                self._draw()

    def test_finished(self) -> None:
        with self._lock:
            if self._t0 is not None:
                self._rig_done += max(0.0, self._t - self._t0)
            self._clear()

    def message(self, text: str) -> None:
        """A line of its own (a note), without leaving a half-drawn bar behind."""
        with self._lock:
            self._clear()
            self.out.write(text + "\n")
            self.out.flush()

    def clear(self) -> None:
        """Wipe the bar before another stream (stdout) writes to the same terminal."""
        with self._lock:
            self._clear()

    # -- drawing -----------------------------------------------------------------------------------
    def _elapsed(self) -> float:
        return 0.0 if self._t0 is None else max(0.0, self._t - self._t0)

    def _left(self) -> float:
        """Wall seconds left in the campaign, estimated."""
        rig_left = max(0.0, self._planned - self._elapsed())
        if 0 < self._n <= len(self._after):
            rig_left += self._after[self._n - 1]
        rig_run = self._rig_done + self._elapsed()
        wall = time.monotonic() - self._wall0
        speed = wall / rig_run if rig_run > 1.0 else 1.0
        return rig_left * speed

    def _draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_draw < REDRAW_S:
            return
        self._last_draw = now
        frac = min(1.0, self._elapsed() / self._planned) if self._planned > 0 else 0.0
        full = int(frac * BAR_WIDTH)
        bar = "#" * full + "-" * (BAR_WIDTH - full)
        seg = f"segment {self._seg_index + 1}/{self._segments} {self._seg}" if self._seg_index >= 0 else "arming"
        line = (
            f"\r[test {self._n}/{self.total}] {self._name} | {seg} | [{bar}] {frac * 100:3.0f}% | "
            f"{_clock(self._left())} left"
        )
        self.out.write(line[:160] + "\x1b[K")
        self.out.flush()
        self._drawn = True

    def _clear(self) -> None:
        if self._drawn:
            self.out.write("\r\x1b[K")
            self.out.flush()
            self._drawn = False


class ProgressListener(RunListener):
    """The run engine's listener for `rig run`: the progress bar on stderr, result lines on stdout."""

    def __init__(self, jobs: list[Job], bar: Progress | None, out: TextIO | None = None) -> None:
        self.bar = bar
        self.out = out if out is not None else sys.stdout
        self._jobs = jobs

    def say(self, line: str) -> None:
        if self.bar is not None:
            self.bar.clear()
        print(line, file=self.out, flush=True)

    def test_skipped(self, job: Job, record: TestRecord, total: int) -> None:
        verdict = record.verdict.upper() or "OK"
        self.say(
            f"test {job.number}/{total} {job.name}: SKIPPED (completed in an earlier run: {verdict}; log {record.log})"
        )

    def test_rerun(self, job: Job, why: str, total: int) -> None:
        self.say(f"test {job.number}/{total} {job.name}: {why}: running it again")

    def test_started(self, job: Job, total: int, log: str) -> None:
        if self.bar is not None:
            self.bar.test_started(job.number, job.name, job.plan.duration_s, len(job.plan.segments))

    def segment_started(self, index: int, name: str, time_s: float) -> None:
        if self.bar is not None:
            self.bar.segment_started(index, name, time_s)

    def progress(self, time_s: float) -> None:
        if self.bar is not None:
            self.bar.update(time_s)

    def test_finished(self, result: TestResult, total: int) -> None:
        if self.bar is not None:
            self.bar.test_finished()
        self.say(result_line(result, total))

    def message(self, text: str) -> None:
        self.say(text)
