"""Mean actuator flow over whole cycles, and flow from piston velocity.

The paper (section 4) sizes the supply from the mean continuous flow of an oscillation
(+/-20 mm at 0.5 Hz draws 6.7 l/min): that is the mean of |Q| over whole cycles, which for a
sine is 2/pi times its peak.
"""

from __future__ import annotations

import math

import numpy as np

from rig.analysis.window import AnalysisError, check_series, chunks, window_slice


def _window_mean(
    t_s: np.ndarray,
    flow_m3_s: np.ndarray,
    frequency_Hz: float | None,
    settle_s: float,
    whole_cycles: bool,
    absolute: bool,
) -> float:
    t, q = check_series(t_s, flow_m3_s, names=("flow_m3_s",))
    sl, _ = window_slice(t, frequency_Hz, settle_s, whole_cycles)
    total = 0.0
    for (part,) in chunks(q[sl]):
        total += float(np.abs(part).sum() if absolute else part.sum())
    return total / (sl.stop - sl.start)


def mean_flow(
    t_s: np.ndarray,
    flow_m3_s: np.ndarray,
    frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
) -> float:
    """Signed mean flow (m^3/s): net volume per time, near zero for a symmetric oscillation.
    With ``frequency_Hz`` the mean is over whole cycles after ``settle_s``; without, over all
    samples after ``settle_s``. Samples are assumed evenly spaced."""
    return _window_mean(t_s, flow_m3_s, frequency_Hz, settle_s, whole_cycles, absolute=False)


def mean_abs_flow(
    t_s: np.ndarray,
    flow_m3_s: np.ndarray,
    frequency_Hz: float | None = None,
    settle_s: float = 0.0,
    whole_cycles: bool = True,
) -> float:
    """Mean of |flow| (m^3/s): what the servovalve draws from the supply on average."""
    return _window_mean(t_s, flow_m3_s, frequency_Hz, settle_s, whole_cycles, absolute=True)


def flow_from_velocity(velocity_m_s: np.ndarray | float, area_m2: float) -> np.ndarray:
    """Actuator flow Q = A * v (m^3/s), ignoring leakage and compressibility."""
    if not math.isfinite(area_m2) or area_m2 <= 0.0:
        raise AnalysisError(f"area_m2 = {area_m2!r}: must be a finite area > 0 m^2")
    return np.asarray(velocity_m_s, dtype=float) * area_m2
