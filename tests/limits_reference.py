"""The limit detectors of rig.supervisor.limits in plain Python, one detector at a time: the
statement the compiled kernel is held to cycle by cycle (tests/test_limits_kernel.py) and timed
beside (bench/limits_speed.py). Nothing here is shared with the kernel but the DetectorSpec; the
oscillation filter runs through scipy.signal.sosfilt, its window from the filtered history.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import signal

from rig.channels import CONTROL_INDEX
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec


class _Oscillation:
    def __init__(self, d: DetectorSpec, rate_Hz: float) -> None:
        self.d, self.rate = d, rate_Hz
        self.part = max(1, round(d.window_s * rate_Hz / d.window_sections))
        self.band = math.nan
        self.set_band(d.band_low_Hz)

    def set_band(self, band: float) -> None:
        if band == self.band:
            return
        self.band = band
        self.watching = band < 0.9 * 0.5 * self.rate
        if self.watching:
            self.sos = signal.butter(4, band, btype="highpass", fs=self.rate, output="sos")
            self.warm_cycles = math.ceil(4.0 * self.rate / band)
        self.restart()

    def restart(self) -> None:
        self.history: list[float] = []  # filtered outputs since the filter settled
        self.zf: np.ndarray | None = None  # None: start from the next finite value

    def step(self, x: float) -> float:
        if not self.watching:
            return 0.0
        if not math.isfinite(x):
            self.restart()
            return 0.0
        if self.zf is None:
            self.zf = signal.sosfilt_zi(self.sos) * x
            self.warm = self.warm_cycles
        y, self.zf = signal.sosfilt(self.sos, [x], zi=self.zf)
        if self.warm > 0:
            self.warm -= 1
            return 0.0
        self.history.append(float(y[0]))
        n = self.part * self.d.window_sections
        last = np.concatenate([np.zeros(max(0, n - len(self.history))), self.history[-n:]])
        parts = last.reshape(self.d.window_sections, self.part)
        return math.sqrt(float(np.min(np.sum(parts * parts, axis=1))) / self.part)


class _Detector:
    def __init__(self, d: DetectorSpec, rate_Hz: float | None) -> None:
        self.d = d
        self.osc = _Oscillation(d, float(rate_Hz)) if d.kind == "oscillation" else None  # type: ignore[arg-type]
        self.reset()

    def reset(self) -> None:
        self.prev = math.nan
        self.delta = math.nan
        self.big = False
        self.same = 0
        self.count = 0
        self.value = math.nan

    def check(self, row: np.ndarray, state: State, status: int) -> bool:
        d = self.d
        if d.channel == "force_error":
            v = float(row[CONTROL_INDEX["force_command"]] - row[CONTROL_INDEX["force"]])
        else:
            v = float(row[CONTROL_INDEX.get(d.channel, 0)])
        active = not d.states or state.label in d.states
        ranged = d.kind in ("level", "validity", "overrun")
        low, high = (d.low, d.high) if ranged else (-math.inf, math.inf)
        abs_max = d.abs_max if d.kind in ("level", "tracking") else math.inf
        delta = v - self.prev
        viol = v < low or v > high or abs(v) > abs_max
        big = abs(delta) > d.max_step
        if big and self.big and delta * self.delta < 0.0:
            viol = True
        same = v == self.prev
        self.same = self.same + 1 if same and active else 0
        if d.kind == "validity" and math.isnan(v):
            viol = True
        if d.kind == "stale" and same:
            viol = True
        if d.stuck_cycles > 0 and self.same >= d.stuck_cycles:
            viol = True
        if d.kind == "status" and d.status_mask & status:
            viol = True
        value = v
        if self.osc is not None:
            value = self.osc.step(v)
            viol = value > d.abs_max
        self.big, self.delta, self.prev, self.value = big, delta, v, value
        self.count = self.count + 1 if viol and active else 0
        return self.count == d.persistence_cycles


class ReferenceChecker:
    """``check(row, state, status)`` -> the names of the detectors that fired, in order."""

    def __init__(self, detectors: Sequence[DetectorSpec], rate_Hz: float | None = None) -> None:
        self.detectors = [_Detector(d, rate_Hz) for d in detectors]

    def reset(self) -> None:
        for det in self.detectors:
            det.reset()
            if det.osc is not None:
                det.osc.band = math.nan
        self.set_test_frequency(0.0)

    def set_test_frequency(self, f: float) -> None:
        f = f if math.isfinite(f) and f > 0.0 else 0.0
        for det in self.detectors:
            if det.osc is not None:
                det.osc.set_band(max(det.d.band_low_Hz, det.d.band_factor * f))

    def check(self, row: np.ndarray, state: State, status: int = 0) -> list[str]:
        return [det.d.name for det in self.detectors if det.check(row, state, status)]

    def counts(self) -> list[int]:
        return [det.count for det in self.detectors]

    def values(self) -> list[float]:
        return [det.value for det in self.detectors]
