"""The rig supervisor: lifecycle, limits and interlocks, the control loop, events and the stream.

loop.py       the Supervisor class and its cycle (read, sequence, law, limits, write, publish)
runner.py     a procedure's segments turned into one setpoint pair per cycle
operator.py   operator commands on a thread-safe queue, answered through futures
publisher.py  rows into blocks, blocks and events onto the stream in time order
"""

from rig.supervisor.loop import RunResult, Supervisor
from rig.supervisor.operator import Operator

__all__ = ["Operator", "RunResult", "Supervisor"]
