"""Operator commands, safe to send from any thread (the terminal UI's, a script's).

A command is put on a thread-safe queue that the control loop drains at the start of every
cycle, so it takes effect within one period and never races the loop. Each call returns a
:class:`concurrent.futures.Future`: its result is the acceptance message, or it raises the
:class:`~rig.errors.TransitionError` saying why the command was refused.
"""

from __future__ import annotations

import queue
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from rig.errors import TransitionError
from rig.supervisor.lifecycle import OPERATOR_TRIGGERS

# Requests a front end (not an operator's button) sends the loop: "start_run" runs a procedure,
# arming first if the rig is ready (what Supervisor.run asks of a loop on its own thread).
FRONT_END_REQUESTS: tuple[str, ...] = ("start_run",)


@dataclass(frozen=True, slots=True)
class OperatorRequest:
    command: str
    procedure: Any = None
    source: str = "operator"
    future: Future[str] = field(default_factory=Future)


class CommandQueue:
    """Requests waiting for the loop; ``put`` never blocks."""

    def __init__(self) -> None:
        self._q: queue.SimpleQueue[OperatorRequest] = queue.SimpleQueue()

    def put(self, command: str, procedure: Any = None, source: str = "operator") -> Future[str]:
        if command not in OPERATOR_TRIGGERS and command not in FRONT_END_REQUESTS:
            raise TransitionError(f"unknown operator command {command!r} (known: {', '.join(OPERATOR_TRIGGERS)})")
        req = OperatorRequest(command, procedure, source)
        self._q.put(req)
        return req.future

    @property
    def pending(self) -> bool:
        """True when a request waits (a cheap check the loop makes every cycle)."""
        return not self._q.empty()

    def drain(self) -> list[OperatorRequest]:
        if self._q.empty():
            return []
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out


class Operator:
    """The operator's buttons. Each returns a Future; ``.result(timeout)`` raises if refused.
    ``source`` names who pressed it (the UI, a signal, a script) in the event the loop records."""

    def __init__(self, commands: CommandQueue) -> None:
        self._commands = commands

    def arm(self, source: str = "operator") -> Future[str]:
        """Energise the shutoff valve and close the force loop at zero force (from ready)."""
        return self._commands.put("arm", source=source)

    def run(self, procedure: Any, source: str = "operator") -> Future[str]:
        """Start a procedure (from armed): force command ramps in from zero."""
        return self._commands.put("run", procedure, source=source)

    def hold(self, source: str = "operator") -> Future[str]:
        """Freeze the running procedure at its present commands."""
        return self._commands.put("hold", source=source)

    def resume(self, source: str = "operator") -> Future[str]:
        """Continue a held procedure from where it was frozen."""
        return self._commands.put("resume", source=source)

    def stop(self, source: str = "operator") -> Future[str]:
        """End the procedure: ramp force to zero, then de-energise (from arming, armed, running, holding)."""
        return self._commands.put("stop", source=source)

    def disarm(self, source: str = "operator") -> Future[str]:
        """Leave armed without running: ramp to zero (it is zero), then de-energise."""
        return self._commands.put("disarm", source=source)

    def reset(self, source: str = "operator") -> Future[str]:
        """Clear a trip or emergency stop once the rig is depressurised with the bypass open."""
        return self._commands.put("reset", source=source)

    def estop(self, source: str = "operator") -> Future[str]:
        """Emergency stop from any state: solenoid off and valve zero at the next cycle."""
        return self._commands.put("estop", source=source)
