"""Input checks and the whole-cycle window that every analysis function shares.

A periodic quantity (amplitude, mean |flow|) is only unbiased over a whole number of cycles, so
each function drops the first ``settle_s`` (the transient) and then keeps the largest whole
number of cycles counted back from the last sample.
"""

from __future__ import annotations

import math

import numpy as np

from rig.errors import RigError

CHUNK_SAMPLES = 1 << 16  # block size for O(n)-time, constant-memory passes over long logs
_CYCLE_TOL = 1e-9  # a window within this many cycles of k counts as k whole cycles


class AnalysisError(RigError, ValueError):
    """A signal cannot be analysed as asked: bad shapes, NaN, too short, bad frequency."""


def check_frequency(frequency_Hz: float, what: str = "frequency_Hz") -> float:
    f = float(frequency_Hz)
    if not math.isfinite(f) or f <= 0.0:
        raise AnalysisError(f"{what} = {frequency_Hz!r}: must be a finite frequency > 0 Hz")
    return f


def check_series(t_s: np.ndarray, *series: np.ndarray, names: tuple[str, ...] = ()) -> tuple[np.ndarray, ...]:
    """Return the arrays as 1-D float arrays after checking equal length, no NaN/inf, and
    strictly increasing time; raise AnalysisError naming the offending array otherwise."""
    names = names or tuple(f"series[{i}]" for i in range(len(series)))
    t = np.asarray(t_s, dtype=float)
    out = [t]
    if t.ndim != 1:
        raise AnalysisError(f"t_s has shape {t.shape}: must be a 1-D array of times in s")
    for name, x in zip(names, series, strict=True):
        a = np.asarray(x, dtype=float)
        if a.shape != t.shape:
            raise AnalysisError(f"{name} has shape {a.shape} but t_s has shape {t.shape}: lengths must match")
        out.append(a)
    for name, a in zip(("t_s", *names), out, strict=True):
        if not np.isfinite(a).all():
            bad = int(np.flatnonzero(~np.isfinite(a))[0])
            raise AnalysisError(f"{name}[{bad}] = {float(a[bad])!r}: samples must be finite (no NaN or inf)")
    if t.size > 1 and not (t[1:] > t[:-1]).all():
        bad = int(np.flatnonzero(t[1:] <= t[:-1])[0]) + 1
        raise AnalysisError(f"t_s[{bad}] = {float(t[bad])!r} <= t_s[{bad - 1}]: times must increase strictly")
    return tuple(out)


def cycle_window_start(
    t_first_s: float, t_kept_s: float, t_last_s: float, n_samples: int, frequency_Hz: float, whole_cycles: bool
) -> tuple[float, float]:
    """Start time of the analysis window and the number of cycles it holds.

    ``t_kept_s`` is the first sample at or after the settling time. Each sample stands for one
    mean sample interval dt, so samples ``t_kept_s..t_last_s`` cover ``t_last - t_kept + dt``.
    With ``whole_cycles`` the window keeps the last k*T of that (k as large as fits) and starts
    half a sample before the first sample inside it, so jitter below dt/2 does not move it.
    """
    period_s = 1.0 / frequency_Hz
    dt_s = (t_last_s - t_first_s) / (n_samples - 1) if n_samples > 1 else math.inf
    cycles = (t_last_s - t_kept_s + dt_s) * frequency_Hz
    if n_samples < 2 or cycles < 1.0 - _CYCLE_TOL:
        span = t_last_s - t_kept_s if n_samples >= 1 else 0.0
        raise AnalysisError(
            f"{n_samples} samples spanning {span:.6g} s after settling hold fewer than one whole cycle "
            f"of {frequency_Hz:.6g} Hz (period {period_s:.6g} s): record longer or reduce settle_s"
        )
    if not whole_cycles:
        return t_kept_s, cycles
    k = math.floor(cycles + _CYCLE_TOL)
    return max(t_last_s - k * period_s + 0.5 * dt_s, t_kept_s), float(k)


def window_slice(
    t_s: np.ndarray, frequency_Hz: float | None, settle_s: float = 0.0, whole_cycles: bool = True
) -> tuple[slice, float]:
    """Index slice of the analysis window in a sorted time array, and its cycle count
    (``nan`` when no frequency is given: then only the settling time is dropped)."""
    if not math.isfinite(settle_s) or settle_s < 0.0:
        raise AnalysisError(f"settle_s = {settle_s!r}: must be >= 0 s")
    if t_s.size == 0:
        raise AnalysisError("t_s is empty: nothing to analyse")
    i_kept = int(np.searchsorted(t_s, t_s[0] + settle_s, side="left"))
    if i_kept >= t_s.size:
        raise AnalysisError(f"settle_s = {settle_s!r} drops every sample (record is {t_s[-1] - t_s[0]:.6g} s long)")
    if frequency_Hz is None:
        return slice(i_kept, t_s.size), math.nan
    f = check_frequency(frequency_Hz)
    t_lo, cycles = cycle_window_start(float(t_s[0]), float(t_s[i_kept]), float(t_s[-1]), t_s.size, f, whole_cycles)
    return slice(max(i_kept, int(np.searchsorted(t_s, t_lo, side="left"))), t_s.size), cycles


def chunks(*arrays: np.ndarray, size: int = CHUNK_SAMPLES):
    """Yield tuples of views, ``size`` samples at a time, so passes stay constant-memory."""
    n = arrays[0].size
    for i in range(0, n, size):
        yield tuple(a[i : i + size] for a in arrays)
