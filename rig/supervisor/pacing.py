"""Wall-clock pacing of the control loop: absolute deadlines, real-time scheduling where allowed.

A paced loop sleeps to absolute deadlines on CLOCK_MONOTONIC (``clock_nanosleep`` with
``TIMER_ABSTIME``, so sleeping never accumulates drift), wakes ``spin_s`` early and spins the
last few microseconds. Real-time scheduling (SCHED_FIFO), memory locking, a CPU pin, a 1 ns
timer slack and a short GIL switch interval (so another Python thread cannot hold the loop off
for Python's default 5 ms) are asked for where the operating system allows them; each refusal comes back as a
:class:`RealtimeNote` that the supervisor records as an event, never silently.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from rig.supervisor.settings import SupervisorSettings

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
MCL_CURRENT = 1
MCL_FUTURE = 2

ClockNs = Callable[[], int]
SleepUntilNs = Callable[[int], None]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _libc() -> ctypes.CDLL | None:
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError:
        return None


def absolute_sleeper() -> tuple[SleepUntilNs, str]:
    """A function sleeping until an absolute CLOCK_MONOTONIC time in ns, and how it does it."""
    native = getattr(time, "clock_nanosleep", None)  # not in CPython 3.11; use it if it ever is
    if native is not None and hasattr(time, "TIMER_ABSTIME"):

        def sleep_native(deadline_ns: int) -> None:
            native(time.CLOCK_MONOTONIC, time.TIMER_ABSTIME, deadline_ns / 1e9)  # type: ignore[attr-defined]

        return sleep_native, "time.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)"
    libc = _libc()
    fn = getattr(libc, "clock_nanosleep", None) if libc is not None else None
    if fn is not None:
        fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
        fn.restype = ctypes.c_int
        ts = _Timespec()
        ref = ctypes.byref(ts)

        def sleep_libc(deadline_ns: int) -> None:
            ts.tv_sec, ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
            while fn(CLOCK_MONOTONIC, TIMER_ABSTIME, ref, None) == errno.EINTR:
                pass

        return sleep_libc, "libc clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) via ctypes"

    def sleep_relative(deadline_ns: int) -> None:
        dt = deadline_ns - time.monotonic_ns()
        if dt > 0:
            time.sleep(dt / 1e9)

    return sleep_relative, "time.sleep to the deadline (no clock_nanosleep here)"


@dataclass(frozen=True, slots=True)
class PacerStats:
    cycles: int
    overruns: int  # cycles that ended after the next deadline, or started after it
    skipped_deadlines: int  # deadlines given up because a cycle ran past them entirely
    max_lateness_s: float
    max_period_s: float
    max_compute_s: float


class Pacer:
    """Absolute-deadline pacing at ``rate_Hz``; counts overruns and keeps the worst figures."""

    def __init__(
        self,
        rate_Hz: float,
        *,
        spin_s: float = 5.0e-5,
        clock_ns: ClockNs | None = None,
        sleep_until_ns: SleepUntilNs | None = None,
    ) -> None:
        self.period_ns = round(1e9 / rate_Hz)
        self.spin_ns = round(spin_s * 1e9)
        self._clock = clock_ns or time.monotonic_ns
        if sleep_until_ns is None:
            sleep_until_ns, self.method = absolute_sleeper()
        else:
            self.method = "injected sleeper"
        self._sleep_until = sleep_until_ns
        self._deadline = 0
        self._last_start = 0
        self._start = 0
        self._started = False
        self.period_s = 0.0  # of the last cycle started: its start minus the previous start
        self.lateness_s = 0.0  # of the last cycle started: its start minus its deadline
        self.cycles = 0
        self.overruns = 0
        self.skipped_deadlines = 0
        self.max_lateness_s = 0.0
        self.max_period_s = 0.0
        self.max_compute_s = 0.0

    def wait(self) -> None:
        """Sleep to the next deadline; this cycle's start, period and lateness are then in ``start_ns``,
        ``period_s`` and ``lateness_s`` (attributes, so a cycle creates no object)."""
        clock = self._clock
        if not self._started:
            self._started = True
            now = clock()
            self._deadline = now
            self._last_start = now - self.period_ns
        target = self._deadline
        if clock() < target - self.spin_ns:
            self._sleep_until(target - self.spin_ns)
        while clock() < target:
            pass
        start = clock()
        lateness = start - target
        period = start - self._last_start
        self._last_start = self._start = start
        nxt = target + self.period_ns
        if start >= nxt:  # ran past whole periods: resume on the grid rather than catch up in a burst
            missed = (start - target) // self.period_ns
            self.skipped_deadlines += missed
            self.overruns += 1
            nxt = target + (missed + 1) * self.period_ns
        self._deadline = nxt
        self.cycles += 1
        lat_s, per_s = lateness / 1e9, period / 1e9
        if lat_s > self.max_lateness_s:
            self.max_lateness_s = lat_s
        if per_s > self.max_period_s and self.cycles > 1:
            self.max_period_s = per_s
        self.period_s = per_s
        self.lateness_s = lat_s

    @property
    def start_ns(self) -> int:
        """When the last cycle started (the pacer's clock, ns)."""
        return self._start

    def cycle_done(self) -> float:
        """Mark the end of this cycle's work; returns its compute time in seconds."""
        end = self._clock()
        compute = (end - self._start) / 1e9
        if end > self._deadline:
            self.overruns += 1
        if compute > self.max_compute_s:
            self.max_compute_s = compute
        return compute

    def stats(self) -> PacerStats:
        return PacerStats(
            self.cycles,
            self.overruns,
            self.skipped_deadlines,
            self.max_lateness_s,
            self.max_period_s,
            self.max_compute_s,
        )


@dataclass(frozen=True, slots=True)
class RealtimeNote:
    """What the operating system granted or refused, for the event log."""

    feature: str
    granted: bool
    message: str


class RealtimeSession:
    """Real-time settings applied to the calling thread (and process memory); undone by restore()."""

    def __init__(self, notes: list[RealtimeNote], restore: list[Callable[[], None]]) -> None:
        self.notes = notes
        self._restore = restore

    def restore(self) -> None:
        while self._restore:
            try:
                self._restore.pop()()
            except OSError:
                pass


def enter_realtime(settings: SupervisorSettings) -> RealtimeSession:
    """Ask for everything ``settings`` wants for a paced loop on this thread; note what was refused."""
    notes: list[RealtimeNote] = []
    undo: list[Callable[[], None]] = []
    libc = _libc()

    if libc is not None and hasattr(libc, "prctl"):
        old = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
        if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(settings.timer_slack_ns), 0, 0, 0) == 0:
            notes.append(RealtimeNote("timer_slack", True, f"timer slack {settings.timer_slack_ns} ns"))
            if old > 0:
                undo.append(lambda: libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(old), 0, 0, 0))
        else:
            notes.append(
                RealtimeNote("timer_slack", False, f"timer slack not changed: {os.strerror(ctypes.get_errno())}")
            )

    if settings.cpu_affinity >= 0 and hasattr(os, "sched_setaffinity"):
        before = os.sched_getaffinity(0)
        try:
            os.sched_setaffinity(0, {settings.cpu_affinity})
            notes.append(RealtimeNote("cpu_affinity", True, f"loop pinned to CPU {settings.cpu_affinity}"))
            undo.append(lambda: os.sched_setaffinity(0, before))
        except OSError as exc:
            notes.append(RealtimeNote("cpu_affinity", False, f"CPU {settings.cpu_affinity} pin refused: {exc}"))

    if settings.realtime_priority > 0:
        if hasattr(os, "sched_setscheduler"):
            policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.realtime_priority))
                notes.append(RealtimeNote("sched_fifo", True, f"SCHED_FIFO priority {settings.realtime_priority}"))
                undo.append(lambda: os.sched_setscheduler(0, policy, param))
            except OSError as exc:
                notes.append(
                    RealtimeNote(
                        "sched_fifo",
                        False,
                        (
                            f"SCHED_FIFO priority {settings.realtime_priority} not permitted ({exc.strerror}); "
                            "running at normal priority: expect more lateness under load (grant CAP_SYS_NICE or "
                            "an rtprio limit in /etc/security/limits.conf)"
                        ),
                    )
                )
        else:
            notes.append(RealtimeNote("sched_fifo", False, "no sched_setscheduler on this system"))

    if settings.lock_memory:
        mlockall = getattr(libc, "mlockall", None) if libc is not None else None
        if mlockall is None:
            notes.append(RealtimeNote("mlockall", False, "no mlockall on this system"))
        elif mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            notes.append(RealtimeNote("mlockall", True, "memory locked (MCL_CURRENT | MCL_FUTURE)"))
            undo.append(lambda: libc.munlockall())
        else:
            err = ctypes.get_errno()
            notes.append(
                RealtimeNote(
                    "mlockall",
                    False,
                    (
                        f"memory not locked ({os.strerror(err)}; RLIMIT_MEMLOCK too low or no CAP_IPC_LOCK): "
                        "page faults may add lateness"
                    ),
                )
            )

    if settings.gil_switch_interval_s > 0:
        old_interval = sys.getswitchinterval()
        sys.setswitchinterval(settings.gil_switch_interval_s)
        notes.append(
            RealtimeNote(
                "gil_switch_interval",
                True,
                f"GIL switch interval {settings.gil_switch_interval_s * 1e6:g} us (was {old_interval * 1e6:g} us)",
            )
        )
        undo.append(lambda: sys.setswitchinterval(old_interval))

    if settings.freeze_gc:
        gc.collect()
        gc.freeze()
        notes.append(RealtimeNote("gc_freeze", True, "garbage collector heap frozen before the loop"))
        undo.append(gc.unfreeze)
    return RealtimeSession(notes, undo)
