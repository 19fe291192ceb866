"""The rig supervisor: lifecycle, limits and interlocks, the control loop, events and the stream.

  loop.py       the Supervisor class and its cycle (read, sequence, law, limits, write, publish)
  lifecycle.py  the states and the one table of transitions between them
  limits.py     limit detectors and interlocks, declared in the configuration, checked every cycle
  pacing.py     absolute-deadline pacing and real-time scheduling of a paced loop
  settings.py   the [supervisor] table: arming, disarming, publishing and real-time options
  runner.py     a procedure's segments turned into one setpoint pair per cycle
  operator.py   operator commands on a thread-safe queue, answered through futures
  publisher.py  rows into blocks, blocks and events onto the stream in time order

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
