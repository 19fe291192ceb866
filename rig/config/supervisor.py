"""The [supervisor] table: arming and disarming sequence, stream blocks and real-time options.

Used by rig.supervisor (states and arming sequence in docs/lifecycle.md). Limits live in
[limits]; the no-fresh-data count is the ``stale`` detector's ``persistence_cycles`` there, so it
is set in one place only. Every key has a default, so a configuration file may leave the table out.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.schema import POS, q

DAY_S = 86_400.0


@dataclass(frozen=True)
class SupervisorSettings:
    """How the supervisor arms, disarms, publishes and paces; defaults are the demonstrator's."""

    arm_timeout_s: float = q(
        "s",
        "Time allowed from energising the shutoff valve to line pressures up and bypass closed; else trip",
        **POS,
        hi=600.0,
        default=2.0,
    )
    arm_min_line_pressure_Pa: float = q(
        "Pa", "Both control-line pressures must reach this to arm", **POS, hi=1e8, default=5.0e6
    )
    arm_min_supply_pressure_Pa: float = q(
        "Pa", "Servovalve supply port pressure needed to arm", **POS, hi=1e8, default=20.0e6
    )
    force_ramp_rate_N_s: float = q(
        "N/s",
        "Rate limit on the force command from zero when a procedure starts, until it has caught up with the procedure",
        **POS,
        hi=1e9,
        default=50_000.0,
    )
    disarm_ramp_rate_N_s: float = q(
        "N/s", "Rate at which stop and disarm ramp the force command to zero", **POS, hi=1e9, default=50_000.0
    )
    disarm_settle_s: float = q(
        "s", "Time at zero force command before the solenoid is de-energised", 0.0, 10.0, default=0.05
    )
    disarm_timeout_s: float = q(
        "s",
        "Time allowed after de-energising for bypass open and supply pressure down; else trip",
        **POS,
        hi=600.0,
        default=1.0,
    )
    safe_supply_pressure_Pa: float = q(
        "Pa",
        "Supply port pressure below which the rig counts as depressurised (ready, reset)",
        **POS,
        hi=1e8,
        default=2.0e6,
    )
    hold_timeout_s: float = q(
        "s", "A hold longer than this stops the run (0: wait for the operator)", 0.0, DAY_S, default=0.0
    )
    hold_escalation_s: float = q(
        "s",
        "A hold made by a limit whose action is hold becomes a stop when the limit's condition still holds "
        "this long after the hold's taper has ended",
        0.0,
        DAY_S,
        default=1.0,
    )
    block_rows: int = q("rows", "Rows per sample block published on the stream", 1, 10_000, default=50)
    realtime_priority: int = q("", "SCHED_FIFO priority of a paced loop (0: do not ask)", 0, 99, default=80)
    lock_memory: bool = q("", "mlockall() a paced loop's memory where allowed", default=True)
    cpu_affinity: int = q("", "CPU to pin a paced loop's thread to (-1: leave to the OS)", -1, 1023, default=-1)
    timer_slack_ns: int = q("ns", "Timer slack asked for a paced loop (Linux prctl)", 1, 1_000_000, default=1)
    spin_s: float = q(
        "s", "A paced loop sleeps until this long before each deadline, then spins", 0.0, 0.001, default=5.0e-5
    )
    freeze_gc: bool = q("", "Freeze the garbage collector's heap before a paced loop starts", default=True)
    paced_warmup_s: float = q(
        "s",
        "A paced script run first loops this long in ready, so one-time costs "
        "(compiled code loading, first page faults) are paid de-energised",
        0.0,
        10.0,
        default=0.2,
    )
    gil_switch_interval_s: float = q(
        "s",
        "Python's thread switch interval while a paced loop runs: how long "
        "another thread may hold the GIL the loop is waiting for (0: leave "
        "Python's 5 ms)",
        0.0,
        0.01,
        default=1.0e-4,
    )
    front_end_grace_s: float = q(
        "s",
        "The loop process stops the rig safely on its own when the front end (rig run, rig tui, the Python "
        "API) has given no sign of life for this long",
        0.05,
        60.0,
        default=1.0,
    )
    recorder_grace_s: float = q(
        "s",
        "A recorded run is stopped safely (its log lost) when the recorder has given no sign of life for this long",
        0.05,
        60.0,
        default=2.0,
    )
    loop_timeout_s: float = q(
        "s",
        "The front end counts the loop process as hung when its heartbeat is older than this (a loop "
        "process that exits is seen at once; on hardware the I/O node's watchdog has dropped the "
        "solenoid long before): 2 s, since a loaded machine can keep a process off the CPU for a "
        "good part of a second",
        0.05,
        60.0,
        default=2.0,
    )
    trip_tail_s: float = q(
        "s",
        "After a run ends the loop goes on this long (recorded) so the log shows the depressurisation to "
        "the safe state",
        0.0,
        60.0,
        default=2.0,
    )
