"""The driving actuator's own position loop: proportional with velocity feed-forward.

On the rig this runs in the driving actuator's controller (reached over the serial link); the
simulated rig runs the same law so the bogie motion it reproduces has the real loop's lag.

Holding the force actuator's load, the driving actuator's valve works against its own load
pressure: its flow gain is sqrt(p_s - p_r - p_L) one way and sqrt(p_s - p_r + p_L) the other
(1.5 times apart at 55 kN), so every reversal of the motion puts a kink into the bogie's velocity,
the disturbance the force loop then sees. Given that load pressure (a servo controller's delta-p
input), the loop divides its command by the side's flow gain, as the force law's X does; without it
(``load_pressure_Pa = 0``) the command is unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numba import njit

from rig.config import RigConfig

MIN_DROP_FRACTION = 0.1  # the correction stops growing once the edges keep less than this of p_s - p_r


@dataclass(frozen=True)
class PositionParams:
    period_s: float
    gain_1_m: float
    feedforward_s_m: float
    pressure_span_Pa: float = 0.0  # p_s - p_r the valve's edges share (0: no flow-gain correction)

    @classmethod
    def from_config(cls, cfg: RigConfig) -> PositionParams:
        d, h = cfg.driving_actuator, cfg.hydraulics
        return cls(
            1.0 / cfg.control.rate_Hz,
            d.position_gain_1_m,
            d.velocity_feedforward_s_m,
            h.supply_pressure_Pa - h.return_pressure_Pa,
        )


@njit(cache=True)
def flow_gain_correction(command: float, load_pressure_Pa: float, pressure_span_Pa: float) -> float:
    """sqrt(span / (span - sign(u) p_L)): the factor that gives a symmetric valve under load p_L its
    no-load flow per command on the side ``command`` opens (1 without a span or a load). Compiled,
    so the simulated I/O node's compiled copy of this loop can call it."""
    if pressure_span_Pa <= 0.0 or load_pressure_Pa == 0.0:
        return 1.0
    drop = pressure_span_Pa - math.copysign(1.0, command) * load_pressure_Pa
    return math.sqrt(pressure_span_Pa / max(drop, MIN_DROP_FRACTION * pressure_span_Pa))


class PositionController:
    """u = c (K (r - x) + K_ff dr/dt), clamped to the valve's +/-1; c = flow_gain_correction."""

    def __init__(self, params: PositionParams) -> None:
        self.params = params
        self._r_prev: float | None = None

    def reset(self) -> None:
        self._r_prev = None

    def step(self, setpoint_m: float, measured_m: float, load_pressure_Pa: float = 0.0) -> float:
        p = self.params
        r_prev = setpoint_m if self._r_prev is None else self._r_prev
        self._r_prev = setpoint_m
        u = p.gain_1_m * (setpoint_m - measured_m) + p.feedforward_s_m * (setpoint_m - r_prev) / p.period_s
        u *= flow_gain_correction(u, load_pressure_Pa, p.pressure_span_Pa)
        return max(-1.0, min(1.0, u))
