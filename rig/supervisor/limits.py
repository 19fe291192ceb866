"""Limit detectors and interlocks, declared in the rig configuration and checked every cycle.

Each ``[[limits.detector]]`` table names a channel of the control row, a threshold and an
action (indicate, hold, stop, trip), like a commercial controller's limit detectors. One
object, :class:`LimitChecker`, checks all of them on each cycle's row with a handful of numpy
operations and returns the detectors that fired, each naming itself, its value and threshold.

Kinds of detector:
  level     the channel below ``low``, above ``high`` or beyond ``abs_max``
  validity  sensor validity: not a number, outside [``low``, ``high``] (the transducer range),
            a spike (a change larger than ``max_step`` in one cycle and back again by more than
            ``max_step`` in the next: noise, not a flow or a motion, which cannot reverse that
            fast), or stuck (unchanged for ``stuck_cycles``)
  stale     no fresh sample: the channel (default ``seq``) unchanged for ``persistence_cycles``
  tracking  force tracking error ``|force_command - force|`` beyond ``abs_max``
  overrun   a control cycle longer than ``high`` seconds (channel ``period``); a lockstep run
            records the nominal period, so this one only fires when paced to the wall clock
  status    any of ``status_mask``'s bits set in the backend's Sample.status
  oscillation  sustained oscillation: the channel (default force_error) after a causal 4th-order
            Butterworth high-pass, its rms beyond ``abs_max`` in each of the ``window_sections``
            parts of the last ``window_s`` (a single transient fills one or two parts). The
            band starts at max(``band_low_Hz``, ``band_factor`` x the running segment's highest
            commanded frequency; the supervisor tells the checker with set_test_frequency). On a
            change of band (and after reset or a non-finite sample) the filter restarts from the
            steady state of the current value and settles for WARM_PERIODS periods of the band
            edge before its output enters the window; a band above 0.9 x Nyquist watches nothing.
            The offline figure is rig.analysis.oscillation's (zero-phase, whole window)

A detector fires once, on the cycle its condition has held for ``persistence_cycles``
consecutive cycles, and again only after the condition has cleared. ``states`` restricts it to
some supervisor states (empty: every state the loop runs in).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy import signal

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.config.limits import (
    ACTIONS,
    FORCE_ERROR,
    KINDS,
    SEVERITY,
    STATE_LABELS,
    DetectorSpec,
    LimitsConfig,
)
from rig.errors import ConfigError
from rig.supervisor.lifecycle import State

if TYPE_CHECKING:
    from rig.config import RigConfig

# The schema of [[limits.detector]] (DetectorSpec, LimitsConfig, KINDS, ACTIONS) is declared with the
# rest of the configuration, in rig/config/limits.py; it is re-exported here for the checker's users.
__all__ = [
    "ACTIONS",
    "FORCE_ERROR",
    "INF",
    "KINDS",
    "SEVERITY",
    "STATE_LABELS",
    "DetectorSpec",
    "Firing",
    "LimitChecker",
    "LimitsConfig",
    "limits_config",
    "most_severe",
]

INF = math.inf
FILTER_ORDER = 4  # the oscillation detector's Butterworth high-pass: two second-order sections
MAX_BAND_FRACTION = 0.9  # of Nyquist: above it the oscillation detector watches nothing
WARM_PERIODS = 4.0  # periods of the band edge a restarted filter settles before it counts (transient 1e-4)


def limits_config(config: RigConfig) -> LimitsConfig:
    """The [limits] section of ``config``."""
    return config.limits


@dataclass(frozen=True, slots=True)
class Firing:
    """One detector that fired this cycle: what the 'limit' event records."""

    name: str
    kind: str
    channel: str
    action: str
    value: float
    threshold: float
    message: str
    frequency_Hz: float | None = None  # oscillation: the strongest frequency in the window

    def as_data(self) -> dict[str, Any]:
        data: dict[str, Any] = {
            "limit": self.name,
            "kind": self.kind,
            "channel": self.channel,
            "action": self.action,
            "value": self.value,
            "threshold": self.threshold,
        }
        if self.frequency_Hz is not None:
            data["frequency_Hz"] = self.frequency_Hz
        return data


def most_severe(firings: Sequence[Firing]) -> Firing | None:
    """The first of the firings with the most severe action, or None."""
    best: Firing | None = None
    for f in firings:
        if best is None or SEVERITY[f.action] > SEVERITY[best.action]:
            best = f
    return best


class _OscillationWindow:
    """One oscillation detector's causal high-pass (DF2T sections at the control rate) and a ring of
    its last ``window_s`` of output, cut into ``window_sections`` parts with their sums of squares."""

    def __init__(self, spec: DetectorSpec, rate_Hz: float) -> None:
        self.spec = spec
        self.rate_Hz = rate_Hz
        self.sections = spec.window_sections
        self.part = max(1, round(spec.window_s * rate_Hz / self.sections))  # samples per section
        self.ring = np.zeros(self.part * self.sections + 1)  # one more: the sample leaving the window
        self.sums = np.zeros(self.sections)
        self.band_Hz = math.nan
        self.set_band(spec.band_low_Hz)

    def set_band(self, band_Hz: float) -> None:
        if band_Hz == self.band_Hz:
            return
        self.band_Hz = band_Hz
        self.watching = band_Hz < MAX_BAND_FRACTION * 0.5 * self.rate_Hz
        if self.watching:
            self.sos = signal.butter(FILTER_ORDER, band_Hz, btype="highpass", fs=self.rate_Hz, output="sos")
            self.zi = signal.sosfilt_zi(self.sos)
            self.warm_cycles = math.ceil(WARM_PERIODS * self.rate_Hz / band_Hz)
        self.restart()

    def restart(self) -> None:
        """Start again from the next finite value: filter at its steady state, window empty."""
        self.ring[:] = 0.0
        self.sums[:] = 0.0
        self.pos = 0
        self.filled = 0
        self.fresh = True
        self.rms = 0.0

    def step(self, x: float) -> float:
        """This cycle's value in; out the least rms of the window's sections (0 while the filter
        settles, or when the band is above what the rate can show)."""
        if not self.watching:
            return 0.0
        if not math.isfinite(x):
            self.restart()
            return 0.0
        if self.fresh:
            self.state = self.zi * x
            self.warm = self.warm_cycles
            self.fresh = False
        y = x
        for k in range(self.sos.shape[0]):
            b0, b1, b2, _, a1, a2 = self.sos[k]
            s1, s2 = self.state[k]
            out = b0 * y + s1
            self.state[k, 0] = b1 * y - a1 * out + s2
            self.state[k, 1] = b2 * y - a2 * out
            y = out
        if self.warm > 0:
            self.warm -= 1
            return 0.0
        n = self.ring.size
        self.ring[self.pos] = y
        # section i holds the samples pos - i*part - (part - 1) .. pos - i*part: each slides by one
        for i in range(self.sections):
            enter = self.ring[(self.pos - i * self.part) % n]
            leave = self.ring[(self.pos - (i + 1) * self.part) % n]
            self.sums[i] += enter * enter - leave * leave
        self.pos = (self.pos + 1) % n
        if self.pos == 0:  # once per window: sums again from the ring, no drift from the running sums
            for i in range(self.sections):
                idx = (-1 - i * self.part - np.arange(self.part)) % n
                self.sums[i] = float(self.ring[idx] @ self.ring[idx])
        self.filled = min(self.filled + 1, n - 1)
        self.rms = math.sqrt(max(float(self.sums.min()), 0.0) / self.part)
        return self.rms

    def dominant_Hz(self) -> float | None:
        """The strongest frequency above the band edge in the window (resolution 1 / window_s)."""
        w = np.roll(self.ring, -self.pos)[1:]  # oldest first, the sample that left dropped
        spec = np.abs(np.fft.rfft(w * np.hanning(w.size)))
        freqs = np.fft.rfftfreq(w.size, 1.0 / self.rate_Hz)
        band = freqs >= self.band_Hz
        return float(freqs[band][int(np.argmax(spec[band]))]) if band.any() and spec[band].any() else None


@dataclass
class _Arrays:
    idx: np.ndarray
    low: np.ndarray
    high: np.ndarray
    abs_max: np.ndarray
    max_step: np.ndarray
    stuck_cycles: np.ndarray
    persistence: np.ndarray
    check_nan: np.ndarray
    check_unchanged: np.ndarray
    status_mask: np.ndarray
    active: np.ndarray  # (number of states, number of detectors)
    specs: tuple[DetectorSpec, ...] = field(default_factory=tuple)


class LimitChecker:
    """Checks every configured detector on one row per cycle; keeps their counters between cycles."""

    def __init__(self, detectors: Sequence[DetectorSpec], rate_Hz: float | None = None) -> None:
        """``rate_Hz``: the control rate, which the oscillation detectors' filters are discretised at."""
        specs = tuple(detectors)
        osc = [j for j, d in enumerate(specs) if d.kind == "oscillation"]
        if osc and (rate_Hz is None or not rate_Hz > 0.0):
            raise ConfigError(
                f"limits.detector {specs[osc[0]].name!r}: an oscillation detector needs the control rate "
                f"(LimitChecker(..., rate_Hz={rate_Hz!r}))"
            )
        self._osc = {j: _OscillationWindow(specs[j], float(rate_Hz)) for j in osc}  # type: ignore[arg-type]
        self._test_frequency_Hz = 0.0
        n_ch = len(CONTROL_CHANNELS)
        index = {**CONTROL_INDEX, FORCE_ERROR: n_ch}
        n = len(specs)
        active = np.zeros((len(State), n), dtype=bool)
        for j, d in enumerate(specs):
            for s in State:
                active[s.code, j] = not d.states or s.label in d.states
        self._a = _Arrays(
            idx=np.array([index.get(d.channel, 0) for d in specs], dtype=np.intp),
            low=np.array([d.low if d.kind in ("level", "validity", "overrun") else -INF for d in specs]),
            high=np.array([d.high if d.kind in ("level", "validity", "overrun") else INF for d in specs]),
            abs_max=np.array([d.abs_max if d.kind in ("level", "tracking") else INF for d in specs]),
            max_step=np.array([d.max_step for d in specs]),
            stuck_cycles=np.array([d.stuck_cycles for d in specs], dtype=np.int64),
            persistence=np.array([d.persistence_cycles for d in specs], dtype=np.int64),
            check_nan=np.array([d.kind == "validity" for d in specs]),
            check_unchanged=np.array([d.kind == "stale" for d in specs]),
            status_mask=np.array([d.status_mask if d.kind == "status" else 0 for d in specs], dtype=np.int64),
            active=active,
            specs=specs,
        )
        self._ext = np.zeros(n_ch + 1)
        self._fc = CONTROL_INDEX["force_command"]
        self._f = CONTROL_INDEX["force"]
        self._has_status = bool(np.any(self._a.status_mask))
        self.reset()

    @classmethod
    def from_config(cls, config: RigConfig) -> LimitChecker:
        return cls(limits_config(config).detector, rate_Hz=config.control.rate_Hz)

    @property
    def detectors(self) -> tuple[DetectorSpec, ...]:
        return self._a.specs

    def reset(self) -> None:
        """Forget counters and previous values (a fresh run)."""
        n = len(self._a.specs)
        self._prev = np.full(n, np.nan)
        self._delta = np.full(n, np.nan)
        self._big = np.zeros(n, dtype=bool)
        self._same = np.zeros(n, dtype=np.int64)
        self._count = np.zeros(n, dtype=np.int64)
        self._values = np.full(n, np.nan)
        self.set_test_frequency(0.0)
        for w in self._osc.values():
            w.restart()

    def set_test_frequency(self, frequency_Hz: float) -> None:
        """The running segment's highest commanded frequency (0: none): the oscillation detectors'
        band starts at max(band_low_Hz, band_factor x it). The supervisor calls it when a segment
        starts and with 0 when the run ends; a change of band restarts the filter."""
        f = float(frequency_Hz) if math.isfinite(frequency_Hz) and frequency_Hz > 0.0 else 0.0
        self._test_frequency_Hz = f
        for w in self._osc.values():
            w.set_band(max(w.spec.band_low_Hz, w.spec.band_factor * f))

    def band_Hz(self, name: str) -> float:
        """The band edge an oscillation detector watches from now (for events and the UI)."""
        for w in self._osc.values():
            if w.spec.name == name:
                return w.band_Hz
        raise KeyError(name)

    def pending_cycles(self) -> np.ndarray:
        """Consecutive violating cycles per detector, in ``detectors`` order (0: clear; at or beyond
        ``persistence_cycles``: fired and still violated). A copy, safe to take from another thread
        (the loop replaces the array each cycle rather than changing it); the terminal UI shows it."""
        return self._count.copy()

    def last_values(self) -> np.ndarray:
        """Each detector's value on the last checked cycle, in ``detectors`` order: the channel's
        value, or for an oscillation detector its windowed high-frequency rms (a copy)."""
        return self._values.copy()

    def check(self, row: np.ndarray, state: State, status: int = 0) -> list[Firing]:
        """Check all detectors on this cycle's ``row`` (CONTROL_CHANNELS order); return those that fired."""
        a = self._a
        if not a.specs:
            return []
        ext = self._ext
        ext[:-1] = row
        ext[-1] = row[self._fc] - row[self._f]
        v = ext[a.idx]
        prev = self._prev
        delta = v - prev
        delta_before = self._delta
        with np.errstate(invalid="ignore"):
            out = (v < a.low) | (v > a.high) | (np.abs(v) > a.abs_max)
            big = np.abs(delta) > a.max_step
            step = big & self._big & (delta * self._delta < 0.0)  # out and back: a spike
        self._big = big
        self._delta = delta
        active = a.active[state.code]
        same = v == prev
        self._same = np.where(same & active, self._same + 1, 0)  # stuck counts only while checked
        viol = out | step | (a.check_nan & np.isnan(v)) | (a.check_unchanged & same)
        viol |= (a.stuck_cycles > 0) & (self._same >= a.stuck_cycles)
        if self._has_status:
            viol |= (a.status_mask & int(status)) != 0
        if self._osc:
            v = v.copy()
            for j, w in self._osc.items():
                v[j] = w.step(float(v[j]))
                viol[j] = v[j] > a.specs[j].abs_max
        viol &= active
        self._values = v
        self._count = np.where(viol, self._count + 1, 0)
        self._prev = v
        hits = np.flatnonzero(self._count == a.persistence)
        if hits.size == 0:
            return []
        self._delta_before = delta_before
        return [self._firing(int(j), float(v[j]), float(prev[j]), int(status)) for j in hits]

    def _firing(self, j: int, value: float, prev: float, status: int) -> Firing:
        d = self._a.specs[j]
        thr = d.threshold
        n = d.persistence_cycles
        held = f" for {n} cycles" if n > 1 else ""
        ch = d.channel
        if d.kind == "oscillation":
            w = self._osc[j]
            f = w.dominant_Hz()
            at = f" at about {f:.0f} Hz" if f is not None else ""
            part = w.part / w.rate_Hz
            msg = (
                f"{ch} oscillates{at}: rms above {w.band_Hz:g} Hz at least {value:.6g} in each {part:g} s "
                f"of the last {w.sections * part:g} s, beyond {d.abs_max:g}{held}"
            )
            return Firing(d.name, d.kind, ch, d.action, value, d.abs_max, f"{d.name}: {msg} -> {d.action}", f)
        if d.kind == "status":
            value, thr = float(status), float(d.status_mask)
            msg = f"status bits 0x{status:x} include 0x{status & d.status_mask:x} (mask 0x{d.status_mask:x})"
        elif d.kind == "stale":
            thr = float(n)
            msg = f"no fresh {ch}: {value:g} unchanged{held}"
        elif d.kind == "validity":
            if math.isnan(value):
                msg, thr = f"{ch} is not a number", math.nan
            elif value < d.low or value > d.high:
                thr = d.low if value < d.low else d.high
                msg = f"{ch} = {value:.6g} outside the transducer range [{d.low:g}, {d.high:g}]"
            elif self._same[j] >= d.stuck_cycles > 0:
                thr = float(d.stuck_cycles)
                msg = f"{ch} stuck at {value:.6g} for {int(self._same[j])} cycles (stuck_cycles {d.stuck_cycles})"
            else:
                thr = d.max_step
                msg = (
                    f"{ch} spiked: changed {value - prev:+.6g} in one cycle right after "
                    f"{float(self._delta_before[j]):+.6g} (max_step {d.max_step:g}){held}"
                )
        else:
            what = "force tracking error" if d.kind == "tracking" else ch
            if value < d.low:
                thr, rel = d.low, "below"
            elif value > d.high:
                thr, rel = d.high, "above"
            else:
                thr, rel = d.abs_max, "beyond +/-"
            msg = f"{what} = {value:.6g} {rel} {thr:g}{held}"
        return Firing(d.name, d.kind, ch, d.action, value, thr, f"{d.name}: {msg} -> {d.action}")
