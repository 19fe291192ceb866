"""How long a hold's taper takes in a stretch of a segment, so the driving actuator stays within limits.

On a hold the cycle (rig.supervisor.kernel) scales the moving part of the setpoints by a raised-cosine
gain g = cos^2(pi s / 2T) and reads the stream at the same rate g, so the mean comes to a halt with no
velocity step and the moving part fades out; a resume is the same backwards. T is at least half a
cycle of the segment's highest frequency and at least the segment's own taper, and long enough that
the commanded velocity and acceleration of the driving actuator stay within
``sensors.velocity_max_m_s`` (the envelope's velocity limit) and ``driving_actuator.max_acceleration_m_s2``.

With m the mean position and o the moving part (peaks Vm, Am of m' and m'', A, Vo, Ao of o, o', o''),
and r = g the rate the stream is read at, the commanded position is m(tau) + g o(tau) with
tau' = r, so

  v = r m' + g r o' + g' o
  a = r^2 m'' + r' m' + g^3 o'' + 3 g g' o' + g'' o

bounded on a grid of the taper's phase with o' in quadrature with o and o'' (exact for a sine, the
built-in kinds; an estimate for a custom segment's moving part). Where a segment itself runs beyond a
limit (it passed the envelope, which checks velocity only) the taper is held to the segment's own peak.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rig.config import RigConfig

MAX_TAPER_S = 10.0  # no taper is made longer than this, whatever the limits ask
_GROWTH = 1.15  # the search lengthens the taper by this factor a step
_THETA = np.linspace(0.0, 0.5 * math.pi, 181)
_C = np.cos(_THETA)
_S = np.sin(_THETA)
_COS2 = np.abs(np.cos(2.0 * _THETA))


@dataclass(frozen=True, slots=True)
class TaperLimits:
    """The driving actuator's commanded velocity and acceleration a hold's taper must stay within."""

    velocity_m_s: float
    acceleration_m_s2: float

    @classmethod
    def from_config(cls, config: RigConfig) -> TaperLimits:
        return cls(float(config.sensors.velocity_max_m_s), float(config.driving_actuator.max_acceleration_m_s2))


def _peaks(x: np.ndarray, dt: float) -> tuple[float, float, float]:
    """Largest |x|, |x'| and |x''| of samples dt apart (finite differences)."""
    if x.size == 0:
        return 0.0, 0.0, 0.0
    a = float(np.max(np.abs(x)))
    v = float(np.max(np.abs(np.diff(x)))) / dt if x.size > 1 else 0.0
    acc = float(np.max(np.abs(np.diff(x, 2)))) / (dt * dt) if x.size > 2 else 0.0
    return a, v, acc


def taper_peaks(duration_s: float, vm: float, am: float, amp: float, vo: float, ao: float) -> tuple[float, float]:
    """Bounds on |v| and |a| of the commanded position through a taper of ``duration_s``."""
    w = 0.5 * math.pi / duration_s
    g = _C * _C
    gp = w * 2.0 * _S * _C
    gpp = 2.0 * w * w * _COS2
    v = g * vm + np.sqrt((g * g * vo) ** 2 + (gp * amp) ** 2)
    a = g * g * am + gp * vm + np.sqrt((gpp * amp + g**3 * ao) ** 2 + (3.0 * g * gp * vo) ** 2)
    return float(v.max()), float(a.max())


def hold_taper_s(
    mean_position_m: np.ndarray, moving_position_m: np.ndarray, dt_s: float, least_s: float, limits: TaperLimits
) -> float:
    """The shortest taper >= ``least_s`` whose commanded velocity and acceleration stay within
    ``limits`` for positions like these (samples ``dt_s`` apart), at most MAX_TAPER_S."""
    _, vm, am = _peaks(np.asarray(mean_position_m, dtype=float), dt_s)
    amp, vo, ao = _peaks(np.asarray(moving_position_m, dtype=float), dt_s)
    if vm == 0.0 and amp == 0.0:
        return min(least_s, MAX_TAPER_S)  # the driving actuator does not move here
    v_lim = max(limits.velocity_m_s, vm + vo)
    a_lim = max(limits.acceleration_m_s2, am + ao)
    taper = max(least_s, dt_s)
    while taper < MAX_TAPER_S:
        v, a = taper_peaks(taper, vm, am, amp, vo, ao)
        if v <= v_lim and a <= a_lim:
            return taper
        taper *= _GROWTH
    return MAX_TAPER_S
