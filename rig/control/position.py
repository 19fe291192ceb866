"""The driving actuator's own position loop: proportional with velocity feed-forward.

On the rig this runs in the driving actuator's controller (reached over the serial link); the
simulated rig runs the same law so the bogie motion it reproduces has the real loop's lag.
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config import RigConfig


@dataclass(frozen=True)
class PositionParams:
    period_s: float
    gain_1_m: float
    feedforward_s_m: float

    @classmethod
    def from_config(cls, cfg: RigConfig) -> PositionParams:
        d = cfg.driving_actuator
        return cls(1.0 / cfg.control.rate_Hz, d.position_gain_1_m, d.velocity_feedforward_s_m)


class PositionController:
    """u = K (r - x) + K_ff dr/dt, clamped to the valve's +/-1."""

    def __init__(self, params: PositionParams) -> None:
        self.params = params
        self._r_prev: float | None = None

    def reset(self) -> None:
        self._r_prev = None

    def step(self, setpoint_m: float, measured_m: float) -> float:
        p = self.params
        r_prev = setpoint_m if self._r_prev is None else self._r_prev
        self._r_prev = setpoint_m
        u = p.gain_1_m * (setpoint_m - measured_m) + p.feedforward_s_m * (setpoint_m - r_prev) / p.period_s
        return max(-1.0, min(1.0, u))
