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

A detector fires once, on the cycle its condition has held for ``persistence_cycles``
consecutive cycles, and again only after the condition has cleared. ``states`` restricts it to
some supervisor states (empty: every state the loop runs in).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.config import q, register_section
from rig.errors import ConfigError
from rig.supervisor.lifecycle import State

if TYPE_CHECKING:
    from rig.config import RigConfig

KINDS: tuple[str, ...] = ("level", "validity", "stale", "tracking", "overrun", "status")
ACTIONS: tuple[str, ...] = ("indicate", "hold", "stop", "trip")  # in rising severity
SEVERITY: dict[str, int] = {a: i for i, a in enumerate(ACTIONS)}
STATE_LABELS: tuple[str, ...] = tuple(s.label for s in State)

# The tracking detector looks at a channel the row does not hold: force_command - force.
FORCE_ERROR = "force_error"
_DEFAULT_CHANNEL = {"stale": "seq", "tracking": FORCE_ERROR, "overrun": "period", "status": ""}
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
INF = math.inf


@dataclass(frozen=True)
class DetectorSpec:
    """One limit detector: what it watches, when it fires and what then happens."""

    name: str = q("", "Detector name, given in every event it raises (letters, digits, _)")
    action: str = q(
        "",
        "What firing does: indicate (event only), hold (freeze the procedure), "
        "stop (ramp force to zero and disarm), trip (hydraulics off now)",
        choices=ACTIONS,
    )
    kind: str = q(
        "", "level, validity, stale, tracking, overrun or status (see the module)", choices=KINDS, default="level"
    )
    channel: str = q("", "Control channel watched (rig.channels); thresholds are in its unit", default="")
    low: float = q("channel unit", "Fires below this (validity: low end of the transducer range)", default=-INF)
    high: float = q("channel unit", "Fires above this (validity: high end of the transducer range)", default=INF)
    abs_max: float = q("channel unit", "Fires when |value| exceeds this", lo=0.0, lo_open=True, default=INF)
    persistence_cycles: int = q("cycles", "Consecutive violating cycles before it fires", 1, 1_000_000, default=1)
    stuck_cycles: int = q(
        "cycles", "validity: value unchanged this many cycles counts as stuck (0 off)", 0, 1_000_000, default=0
    )
    max_step: float = q(
        "channel unit",
        "validity: a change beyond this in one cycle, reversed beyond it "
        "in the next, is a spike (noise), not a real change",
        lo=0.0,
        lo_open=True,
        default=INF,
    )
    status_mask: int = q("", "status: Sample.status bits that fire it (rig.backend STATUS_*)", 0, 2**31 - 1, default=0)
    states: tuple[str, ...] = q(
        "", "Supervisor states in which it is checked (empty: all)", choices=STATE_LABELS, default=()
    )

    def __post_init__(self) -> None:
        where = f"limits.detector {self.name!r}"
        if not _NAME_RE.match(self.name):
            raise ConfigError(f"{where}: name = {self.name!r}: expected letters, digits and _ starting with a letter")
        if not self.channel and self.kind in _DEFAULT_CHANNEL:
            object.__setattr__(self, "channel", _DEFAULT_CHANNEL[self.kind])
        known = (*CONTROL_INDEX, FORCE_ERROR)
        if self.kind != "status" and self.channel not in known:
            raise ConfigError(f"{where}: channel = {self.channel!r}: expected one of {', '.join(known)}")
        if self.kind == "tracking" and self.channel != FORCE_ERROR:
            raise ConfigError(
                f"{where}: channel = {self.channel!r}: a tracking detector watches "
                f"{FORCE_ERROR} (force_command - force); leave channel out"
            )
        if self.low >= self.high:
            raise ConfigError(f"{where}: low = {self.low!r}: must be below high = {self.high!r}")
        thresholds = any(math.isfinite(x) for x in (self.low, self.high, self.abs_max))
        if self.kind in ("level", "tracking", "overrun") and not thresholds:
            need = {"level": "low, high or abs_max", "tracking": "abs_max", "overrun": "high"}[self.kind]
            raise ConfigError(f"{where}: a {self.kind} detector needs {need}")
        if self.kind == "tracking" and not math.isfinite(self.abs_max):
            raise ConfigError(f"{where}: a tracking detector needs abs_max (N)")
        if self.kind == "overrun" and not math.isfinite(self.high):
            raise ConfigError(f"{where}: an overrun detector needs high (s)")
        if self.kind == "status" and self.status_mask == 0:
            raise ConfigError(f"{where}: a status detector needs status_mask (bits of Sample.status)")
        if self.kind != "validity" and (self.stuck_cycles or math.isfinite(self.max_step)):
            raise ConfigError(f"{where}: stuck_cycles and max_step only apply to validity detectors")

    @property
    def threshold(self) -> float:
        """The figure events quote as the threshold (the first finite one)."""
        for x in (self.abs_max, self.high, self.low):
            if math.isfinite(x):
                return x
        return math.nan


@register_section("limits")
@dataclass(frozen=True)
class LimitsConfig:
    """All limit detectors of a rig, in the order their events are reported."""

    detector: tuple[DetectorSpec, ...] = q("", "Limit detectors ([[limits.detector]] tables)", default=())

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for d in self.detector:
            if d.name in seen:
                raise ConfigError(f"limits.detector {d.name!r}: name used twice (names must be unique)")
            seen.add(d.name)


def limits_config(config: RigConfig) -> LimitsConfig:
    """The [limits] section of ``config`` (empty when the configuration was built in code)."""
    section = config.extra.get("limits")
    return section if isinstance(section, LimitsConfig) else LimitsConfig()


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

    def as_data(self) -> dict[str, Any]:
        return {
            "limit": self.name,
            "kind": self.kind,
            "channel": self.channel,
            "action": self.action,
            "value": self.value,
            "threshold": self.threshold,
        }


def most_severe(firings: Sequence[Firing]) -> Firing | None:
    """The first of the firings with the most severe action, or None."""
    best: Firing | None = None
    for f in firings:
        if best is None or SEVERITY[f.action] > SEVERITY[best.action]:
            best = f
    return best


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

    def __init__(self, detectors: Sequence[DetectorSpec]) -> None:
        specs = tuple(detectors)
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
        return cls(limits_config(config).detector)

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

    def pending_cycles(self) -> np.ndarray:
        """Consecutive violating cycles per detector, in ``detectors`` order (0: clear; at or beyond
        ``persistence_cycles``: fired and still violated). A copy, safe to take from another thread
        (the loop replaces the array each cycle rather than changing it); the terminal UI shows it."""
        return self._count.copy()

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
        viol &= active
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
