"""Limit detectors and interlocks, declared in the rig configuration and checked every cycle.

Each ``[[limits.detector]]`` table names a channel of the control row, a threshold and an
action (indicate, hold, stop, trip), like a commercial controller's limit detectors. One
object, :class:`LimitChecker`, checks all of them on each cycle's row in one compiled kernel
over preallocated arrays (rig.supervisor.limits_kernel: about 1 us for the demonstrator's 33,
bench/limits_speed.py) and returns the detectors that fired, each naming itself, its value and
threshold; nothing is made on a cycle where nothing fires.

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
from dataclasses import dataclass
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
from rig.supervisor import limits_kernel as lk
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


class _NoFirings(list[Firing]):
    """The one empty list :meth:`LimitChecker.check` returns when nothing fires (no list made per
    cycle); shared, so it refuses to be changed."""

    def _refuse(self, *args: Any, **kwargs: Any) -> None:
        raise TypeError("LimitChecker.check's shared empty result cannot be changed; copy it first")

    append = extend = insert = remove = pop = clear = sort = reverse = _refuse  # type: ignore[assignment]
    __setitem__ = __delitem__ = __iadd__ = __imul__ = _refuse  # type: ignore[assignment]


NO_FIRINGS: list[Firing] = _NoFirings()
KIND_CODE = {kind: code for code, kind in enumerate(KINDS)}  # rig.supervisor.limits_kernel K_* codes


class LimitChecker:
    """Checks every configured detector on one row per cycle; keeps their counters between cycles.

    The detectors are laid out in preallocated arrays and checked by one compiled kernel
    (rig.supervisor.limits_kernel): ``kernel(row, state_code, status, *arrays)`` returns how many
    fired and writes their indices into ``fired``. :meth:`check` builds their Firing objects;
    :meth:`check_code` is the kernel alone, for a compiled cycle that calls it with arrays.
    """

    def __init__(self, detectors: Sequence[DetectorSpec], rate_Hz: float | None = None) -> None:
        """``rate_Hz``: the control rate, which the oscillation detectors' filters are discretised at."""
        specs = tuple(detectors)
        osc = [j for j, d in enumerate(specs) if d.kind == "oscillation"]
        if osc and (rate_Hz is None or not rate_Hz > 0.0):
            raise ConfigError(
                f"limits.detector {specs[osc[0]].name!r}: an oscillation detector needs the control rate "
                f"(LimitChecker(..., rate_Hz={rate_Hz!r}))"
            )
        self.rate_Hz = float(rate_Hz) if rate_Hz is not None else math.nan
        self._specs = specs
        n = len(specs)
        n_ch = len(CONTROL_CHANNELS)
        index = {**CONTROL_INDEX, FORCE_ERROR: n_ch}
        ipar = np.zeros((n, lk.N_IPAR), dtype=np.int64)
        fpar = np.zeros((n, lk.N_FPAR))
        size = 0
        for j, d in enumerate(specs):
            ipar[j, lk.I_CH] = index.get(d.channel, 0)
            ipar[j, lk.I_KIND] = KIND_CODE[d.kind]
            ipar[j, lk.I_PERSIST] = d.persistence_cycles
            ipar[j, lk.I_STUCK] = d.stuck_cycles
            ipar[j, lk.I_MASK] = d.status_mask if d.kind == "status" else 0
            ipar[j, lk.I_STATES] = sum(1 << s.code for s in State if not d.states or s.label in d.states)
            ipar[j, lk.I_NAN] = d.kind == "validity"
            ipar[j, lk.I_UNCHANGED] = d.kind == "stale"
            ranged = d.kind in ("level", "validity", "overrun")
            fpar[j, lk.F_LOW] = d.low if ranged else -INF
            fpar[j, lk.F_HIGH] = d.high if ranged else INF
            fpar[j, lk.F_ABS] = d.abs_max if d.kind in ("level", "tracking", "oscillation") else INF
            fpar[j, lk.F_STEP] = d.max_step
            if d.kind == "oscillation":
                part = max(1, round(d.window_s * self.rate_Hz / d.window_sections))
                ipar[j, lk.I_PART] = part
                ipar[j, lk.I_SECTIONS] = d.window_sections
                ipar[j, lk.I_RING] = size
                size += part * d.window_sections + 1
                ipar[j, lk.I_SUMS] = size
                size += d.window_sections
        self.ipar, self.fpar = ipar, fpar
        self.istate = np.zeros((n, lk.N_ISTATE), dtype=np.int64)
        self.fstate = np.zeros((n, lk.N_FSTATE))
        self.buf = np.zeros(size)  # the oscillation detectors' rings and section sums
        self.fired = np.zeros(max(n, 1), dtype=np.int64)
        self.kernel = lk.check_kernel
        self.arrays = (self.ipar, self.fpar, self.istate, self.fstate, self.buf, self.fired)
        self._osc = tuple(osc)
        self._band = dict.fromkeys(osc, math.nan)
        self.reset()

    @classmethod
    def from_config(cls, config: RigConfig) -> LimitChecker:
        return cls(limits_config(config).detector, rate_Hz=config.control.rate_Hz)

    @property
    def detectors(self) -> tuple[DetectorSpec, ...]:
        return self._specs

    def reset(self) -> None:
        """Forget counters and previous values (a fresh run)."""
        self.istate[:] = 0
        self.fstate[:] = 0.0
        for col in (lk.S_PREV, lk.S_DELTA, lk.S_DELTA_BEFORE, lk.S_VALUE):
            self.fstate[:, col] = np.nan
        for j in self._osc:
            self._band[j] = math.nan  # designed again, and restarted, by set_test_frequency
        self.set_test_frequency(0.0)

    def set_test_frequency(self, frequency_Hz: float) -> None:
        """The running segment's highest commanded frequency (0: none): the oscillation detectors'
        band starts at max(band_low_Hz, band_factor x it). The supervisor calls it when a segment
        starts and with 0 when the run ends; a change of band restarts the filter."""
        f = float(frequency_Hz) if math.isfinite(frequency_Hz) and frequency_Hz > 0.0 else 0.0
        for j in self._osc:
            d = self._specs[j]
            band = max(d.band_low_Hz, d.band_factor * f)
            if band != self._band[j]:
                self._design(j, band)

    def _design(self, j: int, band_Hz: float) -> None:
        """Detector j's high-pass for a band from ``band_Hz`` (a Python call, at a segment start)."""
        self._band[j] = band_Hz
        watching = band_Hz < MAX_BAND_FRACTION * 0.5 * self.rate_Hz
        self.ipar[j, lk.I_WATCH] = watching
        if watching:
            sos = signal.butter(FILTER_ORDER, band_Hz, btype="highpass", fs=self.rate_Hz, output="sos")
            zi = signal.sosfilt_zi(sos)
            for k in range(lk.N_SECTIONS_SOS):
                b0, b1, b2, _, a1, a2 = sos[k]
                self.fpar[j, lk.F_SOS + 5 * k : lk.F_SOS + 5 * k + 5] = (b0, b1, b2, a1, a2)
                self.fpar[j, lk.F_ZI + 2 * k : lk.F_ZI + 2 * k + 2] = zi[k]
            self.ipar[j, lk.I_WARM] = math.ceil(WARM_PERIODS * self.rate_Hz / band_Hz)
        lk.restart_oscillation(j, self.ipar, self.istate, self.buf)

    def band_Hz(self, name: str) -> float:
        """The band edge an oscillation detector watches from now (for events and the UI)."""
        for j in self._osc:
            if self._specs[j].name == name:
                return self._band[j]
        raise KeyError(name)

    def pending_cycles(self) -> np.ndarray:
        """Consecutive violating cycles per detector, in ``detectors`` order (0: clear; at or beyond
        ``persistence_cycles``: fired and still violated). A copy: from another thread (the terminal
        UI) each count is whole, though two detectors may come from neighbouring cycles."""
        return self.istate[:, lk.S_COUNT].copy()

    def last_values(self) -> np.ndarray:
        """Each detector's value on the last checked cycle, in ``detectors`` order: the channel's
        value, or for an oscillation detector the least rms of its window's sections (a copy)."""
        return self.fstate[:, lk.S_VALUE].copy()

    def violated(self, name: str) -> bool:
        """Whether detector ``name``'s condition holds on the last checked cycle: its consecutive count
        where it is checked in that state, else its last value against its thresholds (a hold's
        escalation asks this in ``holding``, where a detector may not be checked)."""
        for j, d in enumerate(self._specs):
            if d.name != name:
                continue
            if self.istate[j, lk.S_COUNT] > 0:
                return True
            v = float(self.fstate[j, lk.S_VALUE])
            lo, hi, ab = (float(self.fpar[j, c]) for c in (lk.F_LOW, lk.F_HIGH, lk.F_ABS))
            return v < lo or v > hi or abs(v) > ab
        raise KeyError(name)

    def check_code(self, row: np.ndarray, state_code: int, status: int = 0) -> int:
        """The kernel alone: check this cycle's ``row`` (float64, CONTROL_CHANNELS order) in the state
        of code ``state_code``; returns how many fired, their indices in ``fired[:n]``."""
        return int(
            self.kernel(row, state_code, status, self.ipar, self.fpar, self.istate, self.fstate, self.buf, self.fired)
        )

    def check(self, row: np.ndarray, state: State, status: int = 0) -> list[Firing]:
        """Check all detectors on this cycle's ``row`` (CONTROL_CHANNELS order); return those that
        fired (the shared empty NO_FIRINGS when none did)."""
        n = self.kernel(
            row, state.code, int(status), self.ipar, self.fpar, self.istate, self.fstate, self.buf, self.fired
        )
        if n == 0:
            return NO_FIRINGS
        return [self._firing(int(self.fired[k]), int(status)) for k in range(n)]

    def _firing(self, j: int, status: int) -> Firing:
        d = self._specs[j]
        value = float(self.fstate[j, lk.S_VALUE])
        thr = d.threshold
        n = d.persistence_cycles
        held = f" for {n} cycles" if n > 1 else ""
        ch = d.channel
        if d.kind == "oscillation":
            f = self._dominant_Hz(j)
            at = f" at about {f:.0f} Hz" if f is not None else ""
            part = int(self.ipar[j, lk.I_PART]) / self.rate_Hz
            msg = (
                f"{ch} oscillates{at}: rms above {self._band[j]:g} Hz at least {value:.6g} in each {part:g} s "
                f"of the last {d.window_sections * part:g} s, beyond {d.abs_max:g}{held}"
            )
            return Firing(d.name, d.kind, ch, d.action, value, d.abs_max, f"{d.name}: {msg} -> {d.action}", f)
        if d.kind == "status":
            value, thr = float(status), float(d.status_mask)
            msg = f"status bits 0x{status:x} include 0x{status & d.status_mask:x} (mask 0x{d.status_mask:x})"
        elif d.kind == "stale":
            thr = float(n)
            msg = f"no fresh {ch}: {value:g} unchanged{held}"
        elif d.kind == "validity":
            same = int(self.istate[j, lk.S_SAME])
            if math.isnan(value):
                msg, thr = f"{ch} is not a number", math.nan
            elif value < d.low or value > d.high:
                thr = d.low if value < d.low else d.high
                msg = f"{ch} = {value:.6g} outside the transducer range [{d.low:g}, {d.high:g}]"
            elif same >= d.stuck_cycles > 0:
                thr = float(d.stuck_cycles)
                msg = f"{ch} stuck at {value:.6g} for {same} cycles (stuck_cycles {d.stuck_cycles})"
            else:
                thr = d.max_step
                msg = (
                    f"{ch} spiked: changed {float(self.fstate[j, lk.S_DELTA]):+.6g} in one cycle right after "
                    f"{float(self.fstate[j, lk.S_DELTA_BEFORE]):+.6g} (max_step {d.max_step:g}){held}"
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

    def _dominant_Hz(self, j: int) -> float | None:
        """The strongest frequency above the band edge in detector j's window (resolution 1 / window_s)."""
        part, sections = int(self.ipar[j, lk.I_PART]), int(self.ipar[j, lk.I_SECTIONS])
        ring0, n = int(self.ipar[j, lk.I_RING]), part * sections + 1
        ring = np.roll(self.buf[ring0 : ring0 + n], -int(self.istate[j, lk.S_POS]))[1:]  # oldest first
        spec = np.abs(np.fft.rfft(ring * np.hanning(ring.size)))
        freqs = np.fft.rfftfreq(ring.size, 1.0 / self.rate_Hz)
        band = freqs >= self._band[j]
        return float(freqs[band][int(np.argmax(spec[band]))]) if band.any() and spec[band].any() else None
