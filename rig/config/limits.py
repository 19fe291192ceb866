"""The [limits] table: the limit detectors ``[[limits.detector]]`` the supervisor checks every cycle.

The detectors' behaviour (what each kind watches, how they fire) is rig.supervisor.limits'; this
module declares the schema, so that the configuration is typed without importing the
supervisor. An overlay file matches detectors by ``name``: it amends one of that name, appends
a new one, replaces one whole (``replace = true``) or removes one (``remove = true``); see
docs/parameters.md.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from rig.channels import CONTROL_INDEX
from rig.config.schema import MAX_ITEMS, q
from rig.errors import ConfigError

KINDS: tuple[str, ...] = ("level", "validity", "stale", "tracking", "overrun", "status", "oscillation")
ACTIONS: tuple[str, ...] = ("indicate", "hold", "stop", "trip")  # in rising severity
SEVERITY: dict[str, int] = {a: i for i, a in enumerate(ACTIONS)}
# The supervisor's state labels (rig.supervisor.lifecycle.State, in code order; a test holds the
# two together): listed here so that the configuration needs nothing of the supervisor.
STATE_LABELS: tuple[str, ...] = (
    "off",
    "ready",
    "arming",
    "armed",
    "running",
    "holding",
    "stopping",
    "tripped",
    "estopped",
)

# The tracking detector looks at a channel the row does not hold: force_command - force.
FORCE_ERROR = "force_error"
DEFAULT_CHANNEL = {
    "stale": "seq",
    "tracking": FORCE_ERROR,
    "overrun": "period",
    "status": "",
    "oscillation": FORCE_ERROR,
}
# the oscillation detector's defaults (rig.supervisor.limits; rig.analysis.oscillation is its offline form)
BAND_LOW_HZ = 30.0
BAND_FACTOR = 5.0
WINDOW_S = 0.2
WINDOW_SECTIONS = 4
MAX_WINDOW_S = 10.0
MAX_BAND_HZ = 1e5  # far above any control rate's Nyquist frequency
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
MAX_NAME_CHARS = 64
INF = math.inf


@dataclass(frozen=True)
class DetectorSpec:
    """One limit detector: what it watches, when it fires and what then happens."""

    name: str = q("", "Detector name, given in every event it raises (letters, digits, _; at most 64)")
    action: str = q(
        "",
        "What firing does: indicate (event only), hold (freeze the procedure), "
        "stop (ramp force to zero and disarm), trip (hydraulics off now)",
        choices=ACTIONS,
    )
    kind: str = q(
        "",
        "level, validity, stale, tracking, overrun, status or oscillation (rig.supervisor.limits)",
        choices=KINDS,
        default="level",
    )
    channel: str = q("", "Control channel watched (rig.channels); thresholds are in its unit", default="")
    low: float = q("channel unit", "Fires below this (validity: low end of the transducer range)", default=-INF)
    high: float = q("channel unit", "Fires above this (validity: high end of the transducer range)", default=INF)
    abs_max: float = q(
        "channel unit",
        "Fires when |value| exceeds this (oscillation: when the high-frequency rms of every part of the window does)",
        lo=0.0,
        lo_open=True,
        default=INF,
    )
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
    band_low_Hz: float = q(
        "Hz",
        "oscillation: lowest edge of the high-pass band (above 0.9 x Nyquist it watches nothing)",
        0.0,
        MAX_BAND_HZ,
        lo_open=True,
        default=BAND_LOW_HZ,
    )
    band_factor: float = q(
        "",
        "oscillation: the band starts at this multiple of the running segment's highest commanded "
        "frequency when that is above band_low_Hz",
        0.0,
        100.0,
        default=BAND_FACTOR,
    )
    window_s: float = q(
        "s", "oscillation: length of the moving rms window", 0.0, MAX_WINDOW_S, lo_open=True, default=WINDOW_S
    )
    window_sections: int = q(
        "",
        "oscillation: the window is cut into this many equal parts and every part's rms must pass abs_max, "
        "so a single transient (a step of force) is not taken for a sustained oscillation",
        1,
        50,
        default=WINDOW_SECTIONS,
    )
    states: tuple[str, ...] = q(
        "", "Supervisor states in which it is checked (empty: all)", choices=STATE_LABELS, default=()
    )

    def __post_init__(self) -> None:
        where = f"limits.detector {self.name!r}"
        if len(self.name) > MAX_NAME_CHARS or not NAME_RE.match(self.name):
            raise ConfigError(
                f"{where}: name = {self.name!r}: expected letters, digits and _ starting with a letter "
                f"(at most {MAX_NAME_CHARS})"
            )
        if not self.channel and self.kind in DEFAULT_CHANNEL:
            object.__setattr__(self, "channel", DEFAULT_CHANNEL[self.kind])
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
        if self.kind == "oscillation":
            if not math.isfinite(self.abs_max):
                raise ConfigError(f"{where}: an oscillation detector needs abs_max (the rms, channel unit)")
            if math.isfinite(self.low) or math.isfinite(self.high):
                raise ConfigError(
                    f"{where}: an oscillation detector fires on its rms beyond abs_max; leave low and high out"
                )
        elif (self.band_low_Hz, self.band_factor, self.window_s, self.window_sections) != (
            BAND_LOW_HZ,
            BAND_FACTOR,
            WINDOW_S,
            WINDOW_SECTIONS,
        ):
            raise ConfigError(
                f"{where}: band_low_Hz, band_factor, window_s and window_sections only apply to oscillation detectors"
            )

    @property
    def threshold(self) -> float:
        """The figure events quote as the threshold (the first finite one)."""
        for x in (self.abs_max, self.high, self.low):
            if math.isfinite(x):
                return x
        return math.nan


@dataclass(frozen=True)
class LimitsConfig:
    """All limit detectors of a rig, in the order their events are reported."""

    detector: tuple[DetectorSpec, ...] = q(
        "", f"Limit detectors ([[limits.detector]] tables, at most {MAX_ITEMS})", default=(), key="name"
    )

    def __post_init__(self) -> None:
        seen: set[str] = set()
        for d in self.detector:
            if d.name in seen:
                raise ConfigError(f"limits.detector {d.name!r}: name used twice (names must be unique)")
            seen.add(d.name)
