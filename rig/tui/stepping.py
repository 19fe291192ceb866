"""A clock that lets a supervisor thread run only as many cycles as it is granted.

The supervisor runs on its own thread, paced by a :class:`rig.supervisor.pacing.Pacer` whose clock and
sleep are this object's: each cycle waits for a grant, then virtual time moves one period on.
Between grants the thread sleeps on a condition, so the process is idle. Headless UI tests use it
to drive the real threaded loop in lockstep (what the loop computes never depends on how fast
the UI is), and snapshots to freeze the feed. :meth:`release` lets it run free (to shut down).
"""

from __future__ import annotations

import threading
import time

from rig.supervisor.pacing import Pacer
from rig.supervisor.settings import SupervisorSettings

# A stepped loop asks the operating system for nothing (no real-time priority, memory lock, gc freeze).
QUIET_SETTINGS = dict(realtime_priority=0, lock_memory=False, freeze_gc=False, spin_s=0.0)


class SteppedClock:
    """Virtual monotonic time in ns that advances one period per granted cycle."""

    def __init__(self, rate_Hz: float) -> None:
        self.rate_Hz = float(rate_Hz)
        self._now = 1_000_000_000
        self._granted = 0
        self._done = 0
        self._free = False
        self._free_waits = 0
        self._waiting = False
        self._cv = threading.Condition()

    def clock_ns(self) -> int:
        return self._now

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if self._free:
            self._free_waits += 1
            if self._free_waits % 10 == 0:
                # running free (shutting down), the loop still sleeps now and then, as a paced loop
                # does: one that never did would keep the GIL from the front end's threads
                time.sleep(5e-5)
        with self._cv:
            while self._done >= self._granted and not self._free:
                self._waiting = True
                self._cv.notify_all()
                self._cv.wait()
            self._waiting = False
            self._done += 1
            self._now = max(self._now, deadline_ns)
            self._cv.notify_all()

    def grant(self, cycles: int) -> int:
        """Let the loop run ``cycles`` more cycles; returns the cycle count it will then have done."""
        with self._cv:
            self._granted = max(self._granted, self._done) + cycles
            self._cv.notify_all()
            return self._granted

    def wait_done(self, target: int, timeout_s: float | None = None) -> bool:
        """Block until the loop has run ``target`` cycles and waits for the next grant (True), or the
        timeout passed. A command sent after this returns is applied in the next granted cycle."""
        with self._cv:
            return self._cv.wait_for(lambda: self._free or (self._done >= target and self._waiting), timeout_s)

    def step(self, cycles: int, timeout_s: float = 30.0) -> None:
        """Grant ``cycles`` and wait until they have run."""
        if not self.wait_done(self.grant(cycles), timeout_s):
            raise TimeoutError(f"the loop did not run {cycles} granted cycles within {timeout_s} s")

    @property
    def cycles_done(self) -> int:
        return self._done

    def release(self) -> None:
        """Run free from now on (grants no longer needed): for shutting the loop down."""
        with self._cv:
            self._free = True
            self._cv.notify_all()

    def pacer(self) -> Pacer:
        """A Pacer on this clock (give ``lambda: clock.pacer()`` as the supervisor's pacer_factory)."""
        return Pacer(self.rate_Hz, spin_s=0.0, clock_ns=self.clock_ns, sleep_until_ns=self.sleep_until_ns)

    def settings(self, base: SupervisorSettings) -> SupervisorSettings:
        """``base`` without the real-time requests a stepped loop does not need."""
        import dataclasses

        return dataclasses.replace(base, **QUIET_SETTINGS)
