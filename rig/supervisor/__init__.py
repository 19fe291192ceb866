"""The rig supervisor: lifecycle, limits and interlocks, the control loop, events and the stream.

  loop.py             the Supervisor: open, run, thread, operator commands, runs, events
  kernel.py           the compiled cycle: sequences, procedure setpoint, force law, the row
  outputs.py          the cycle's state as named slots of flat arrays (outputs record, timers, settings)
  lifecycle.py        the states, the transition table and the entry-action table beside it
  interlocks.py       the arming and stopping sequences' interlocks, as the firings their events record
  limits.py           limit detectors, declared in the configuration, checked every cycle
  runs.py             a run's ending and result; the supervisor's statuses
  setpoint_stream.py  a procedure turned into setpoint rows (the front end's side)
  setpoint_ring.py    the ring those rows cross to the cycle
  pacing.py           absolute-deadline pacing and real-time scheduling of a paced loop
  settings.py         the [supervisor] table: arming, disarming, publishing and real-time options
  operator.py         operator commands on a thread-safe queue, answered through futures
  publisher.py        rows into blocks, blocks and events onto the stream in time order

``from rig.supervisor import Supervisor`` imports the loop; its parts (lifecycle, limits, settings)
import alone, so a reader of logs need not load the loop.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rig.supervisor.loop import RunResult, Supervisor
    from rig.supervisor.operator import Operator

__all__ = ["Operator", "RunResult", "Supervisor"]


def __getattr__(name: str) -> Any:
    if name in ("RunResult", "Supervisor"):
        from rig.supervisor import loop

        return getattr(loop, name)
    if name == "Operator":
        from rig.supervisor.operator import Operator

        return Operator
    raise AttributeError(f"module 'rig.supervisor' has no attribute {name!r}")
