"""Faults the simulated rig can inject, each scheduled at a time in a run (simulator seconds).

Faults wrap the physics from outside: they alter what the model is fed (a jammed spool, a stuck
bypass, no supply) or what the sensors report (dropout, stuck value, noise), never the equations.
The compiled I/O node (sim_backend.io_node) reads them as a table, one row per fault
(:func:`fault_table`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from rig.channels import SENSOR_CHANNELS
from rig.errors import ConfigError

_SENSOR_KINDS = ("sensor_dropout", "sensor_stuck", "noise_burst")

FAULT_KINDS = {
    "sensor_dropout": "the channel reads NaN and the node flags a sensor fault",
    "sensor_stuck": "the channel keeps the value it had when the fault began",
    "noise_burst": "extra Gaussian noise of standard deviation `value` (SI units) on the channel",
    "valve_jammed": "the servovalve spool sticks at opening `value` (1 open, 0 null)",
    "bypass_stuck_closed": "the bypass valves stay closed whatever the pilot pressure",
    "bypass_stuck_open": "the bypass valves stay open whatever the pilot pressure",
    "supply_loss": "the power unit's pressure decays to return",
    "shutoff_stuck": "the shutoff valve ignores its solenoid and stays as it is",
    "comm_loss": "no fresh samples and no commands reach the node",
}


@dataclass(frozen=True)
class Fault:
    kind: str
    start_s: float
    duration_s: float | None = None
    channel: str | None = None
    value: float | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault kind = {self.kind!r}: expected one of {', '.join(FAULT_KINDS)}")
        if self.kind in _SENSOR_KINDS and self.channel not in SENSOR_CHANNELS:
            raise ConfigError(
                f"fault {self.kind}: channel = {self.channel!r}: expected one of {', '.join(SENSOR_CHANNELS)}"
            )
        if self.kind in ("noise_burst", "valve_jammed") and self.value is None:
            raise ConfigError(f"fault {self.kind}: value: missing")
        if self.start_s < 0 or (self.duration_s is not None and self.duration_s <= 0):
            raise ConfigError(
                f"fault {self.kind}: start_s = {self.start_s!r}, duration_s = {self.duration_s!r}: "
                "start must be >= 0 and duration > 0"
            )

    def active(self, t_s: float) -> bool:
        return t_s >= self.start_s and (self.duration_s is None or t_s < self.start_s + self.duration_s)

    def describe(self) -> str:
        """The fault in words, as its event names it: kind, channel, value, how long, what it does."""
        on = f" on {self.channel}" if self.channel is not None else ""
        value = f", value {self.value:g}" if self.value is not None else ""
        lasting = f" for {self.duration_s:g} s" if self.duration_s is not None else " until the end"
        return f"{self.kind}{on}{value}{lasting} ({FAULT_KINDS[self.kind]})"

    def as_data(self) -> dict[str, object]:
        """The fault's fields, for its event."""
        return {
            "fault": self.kind,
            "start_s": self.start_s,
            "duration_s": self.duration_s,
            "channel": self.channel,
            "value": self.value,
        }


def fault_schedule(faults: Iterable[Fault]) -> list[tuple[float, str, dict[str, object]]]:
    """Each fault's start (simulator seconds), description and fields, in the order they were given: what
    a control loop needs to name a fault in an event when it starts (rig.supervisor.control_loop)."""
    return [(f.start_s, f.describe(), f.as_data()) for f in faults]


# Kind codes of the fault table: the position in FAULT_KINDS. NO_FAULT pads a table to a fixed row count.
NO_FAULT = -1
FK_SENSOR_DROPOUT, FK_SENSOR_STUCK, FK_NOISE_BURST, FK_VALVE_JAMMED = 0, 1, 2, 3
FK_BYPASS_STUCK_CLOSED, FK_BYPASS_STUCK_OPEN, FK_SUPPLY_LOSS, FK_SHUTOFF_STUCK, FK_COMM_LOSS = 4, 5, 6, 7, 8
KIND_CODES: dict[str, int] = {kind: i for i, kind in enumerate(FAULT_KINDS)}

# Columns of the fault table. No duration is +inf, no channel -1, no value NaN.
F_KIND, F_START, F_DURATION, F_CHANNEL, F_VALUE = 0, 1, 2, 3, 4
N_FAULT_COLUMNS = 5


def fault_table(faults: Iterable[Fault], rows: int | None = None) -> np.ndarray:
    """The faults as a float table (one row each, F_* columns), padded with NO_FAULT rows to ``rows``."""
    faults = list(faults)
    n = len(faults) if rows is None else rows
    if n < len(faults):
        raise ConfigError(f"fault table: {len(faults)} faults do not fit in {n} rows")
    table = np.full((n, N_FAULT_COLUMNS), math.nan)
    table[:, F_KIND] = NO_FAULT
    for i, f in enumerate(faults):
        table[i, F_KIND] = KIND_CODES[f.kind]
        table[i, F_START] = f.start_s
        table[i, F_DURATION] = math.inf if f.duration_s is None else f.duration_s
        table[i, F_CHANNEL] = SENSOR_CHANNELS.index(f.channel) if f.kind in _SENSOR_KINDS else -1
        table[i, F_VALUE] = math.nan if f.value is None else f.value
    return table
