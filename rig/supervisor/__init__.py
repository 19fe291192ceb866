"""The rig supervisor: the control loop in a process of its own, and the front end that drives it.

  frontend.py          Supervisor: starts the loop, streams procedures, operator commands, runs, the stream
  loop_main.py         the loop's process (python -m rig.supervisor.loop_main)
  control_loop.py      the loop: its cycle, commands, runs, events, heartbeat and watch over its peers
  kernel.py            the compiled cycle: sequences, procedure setpoint, force law, the row
  outputs.py           the cycle's state as named slots of flat arrays (outputs record, timers, settings)
  lifecycle.py         the states, the transition table and the entry-action table beside it
  interlocks.py        the arming and stopping sequences' interlocks, as the firings their events record
  limits.py            limit detectors, declared in the configuration, checked every cycle
  runs.py              a run's ending and result; the supervisor's statuses
  setpoint_stream.py   a procedure turned into setpoint rows (the front end's side)
  pacing.py            absolute-deadline pacing and real-time scheduling of a paced loop
  settings.py          the [supervisor] table: arming, disarming, publishing and real-time options
  status.py            the loop's status row (state, counters, limits in warning) for the front end
  channel_set.py       every shared segment of one loop, attached by one name (docs/ipc.md):
    rings.py, ring_kernels.py, record_ring.py, event_ring.py, command_channel.py, heartbeats.py, shared.py

``from rig.supervisor import Supervisor`` imports the front end; its parts (lifecycle, limits,
settings) import alone, so a reader of logs need not load the loop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.supervisor.frontend import Operator, PendingRun, Supervisor
    from rig.supervisor.runs import RunResult

__all__ = ["Operator", "PendingRun", "RunResult", "Supervisor"]


def __getattr__(name: str) -> Any:
    if name in ("Supervisor", "Operator", "PendingRun"):
        from rig.supervisor import frontend

        return getattr(frontend, name)
    if name == "RunResult":
        from rig.supervisor.runs import RunResult

        return RunResult
    raise AttributeError(f"module 'rig.supervisor' has no attribute {name!r}")
