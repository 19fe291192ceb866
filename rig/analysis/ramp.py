"""Ramp-response metrics: tracking error, overshoot, 2 % settling time and lag (paper figure 8:
force command ramped from 0 to 55 kN in 1.63 s)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.analysis.window import AnalysisError, check_series


@dataclass(frozen=True, slots=True)
class RampMetrics:
    """Errors are |command - response| in the signal's units, from the ramp start until the
    response settles (or the window ends); ``settling_time_s`` counts from the ramp end and is
    ``None`` if the response is still outside the band at the end of the window."""

    max_error: float
    rms_error: float
    overshoot_pct: float
    settling_time_s: float | None
    lag_s: float
    step_height: float


def ramp_metrics(
    t_s: np.ndarray,
    command: np.ndarray,
    response: np.ndarray,
    t_ramp_start_s: float,
    t_ramp_end_s: float,
    final_value: float,
    settle_window_s: float | None = None,
    band_fraction: float = 0.02,
    initial_value: float | None = None,
) -> RampMetrics:
    """Metrics of ``response`` following a ramp of ``command`` from ``initial_value`` (default:
    the command at the ramp start) to ``final_value`` over ``t_ramp_start_s..t_ramp_end_s``.

    - overshoot: peak of the response beyond ``final_value`` (in the ramp's direction), from
      the ramp start to the window end, in % of the step height; 0 if it never passes it;
    - settling: the response stays within ``band_fraction`` * |step height| of ``final_value``
      from then until the window end (``t_ramp_end_s + settle_window_s``, default the log end);
    - lag: least-squares time shift tau in response(t) ~= command(t - tau) ~= command -
      tau * d(command)/dt over the second half of the ramp, after the start-up transient.
    """
    t, c, y = check_series(t_s, command, response, names=("command", "response"))
    if not (t[0] <= t_ramp_start_s < t_ramp_end_s < t[-1]):
        raise AnalysisError(
            f"ramp {t_ramp_start_s!r}..{t_ramp_end_s!r} s: must satisfy "
            f"{t[0]:.6g} <= start < end < {t[-1]:.6g} s (the log's span)"
        )
    if not 0.0 < band_fraction < 1.0:
        raise AnalysisError(f"band_fraction = {band_fraction!r}: must lie in (0, 1)")
    t_win_end = t[-1] if settle_window_s is None else t_ramp_end_s + float(settle_window_s)
    if settle_window_s is not None and not settle_window_s > 0.0:
        raise AnalysisError(f"settle_window_s = {settle_window_s!r}: must be > 0 s")
    start = float(np.interp(t_ramp_start_s, t, c)) if initial_value is None else float(initial_value)
    height = float(final_value) - start
    if height == 0.0:
        raise AnalysisError(f"final_value = {final_value!r} equals the initial value: no step to measure")

    i_start = int(np.searchsorted(t, t_ramp_start_s, side="left"))
    i_end = int(np.searchsorted(t, t_ramp_end_s, side="left"))
    i_win = int(np.searchsorted(t, t_win_end, side="right"))
    outside = np.flatnonzero(np.abs(y[i_end:i_win] - final_value) > band_fraction * abs(height))
    if outside.size == 0:
        settling_s: float | None = max(float(t[i_end]) - t_ramp_end_s, 0.0)
        i_settled = i_end
    elif i_end + int(outside[-1]) + 1 >= i_win:
        settling_s, i_settled = None, i_win
    else:
        i_settled = i_end + int(outside[-1]) + 1
        settling_s = float(t[i_settled]) - t_ramp_end_s

    err = c[i_start : max(i_settled, i_end + 1)] - y[i_start : max(i_settled, i_end + 1)]
    beyond = math.copysign(1.0, height) * (y[i_start:i_win] - final_value)

    i_mid = int(np.searchsorted(t, 0.5 * (t_ramp_start_s + t_ramp_end_s), side="left"))
    if i_end - i_mid < 3:
        raise AnalysisError(f"ramp {t_ramp_start_s!r}..{t_ramp_end_s!r} s holds too few samples for a lag")
    rate = np.gradient(c[i_mid:i_end], t[i_mid:i_end])
    denom = float(rate @ rate)
    if denom == 0.0:
        raise AnalysisError("command does not change during the ramp: no lag to measure")
    lag_s = float((c[i_mid:i_end] - y[i_mid:i_end]) @ rate) / denom

    return RampMetrics(
        max_error=float(np.abs(err).max()),
        rms_error=float(math.sqrt(err @ err / err.size)),
        overshoot_pct=100.0 * max(float(beyond.max()), 0.0) / abs(height),
        settling_time_s=settling_s,
        lag_s=lag_s,
        step_height=height,
    )
