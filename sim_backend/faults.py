"""Faults the simulated rig can inject, each scheduled at a time in a run (simulator seconds).

Faults wrap the physics from outside: they alter what the model is fed (a jammed spool, a stuck
bypass, no supply) or what the sensors report (dropout, stuck value, noise), never the equations.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.errors import ConfigError

SENSOR_CHANNELS = ("p1", "p2", "velocity", "position", "supply_pressure")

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
        if self.kind in ("sensor_dropout", "sensor_stuck", "noise_burst") and self.channel not in SENSOR_CHANNELS:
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
