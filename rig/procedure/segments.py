"""The segment kinds a procedure is built from, each a frozen dataclass that checks itself.

Every kind implements :class:`rig.procedure.protocol.Segment`: ``setpoints(t_s, start)`` returns the force
command (N) and the driving-actuator position setpoint (m) at times since the segment started,
continuing from the setpoint in force when it starts. Building a segment with a bad value
(negative frequency, not-a-number, unknown choice) raises :class:`~rig.errors.ProcedureError`;
whether it fits the rig (force, stroke, velocity, valve flow) is checked against a
configuration by :mod:`rig.procedure.envelope`.

Kinds: ramp, hold, sine_disturbance, sine_force, sweep, curve (paper section 6).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from rig.errors import ProcedureError
from rig.procedure import schema
from rig.procedure.protocol import Setpoint
from rig.procedure.schema import derived, spec

if TYPE_CHECKING:
    from rig.config import RigConfig

STANDARD_GRAVITY_M_S2 = 9.80665
Fail = Callable[[str, object, str], ProcedureError]


def raised_cosine_taper(t_s: np.ndarray, duration_s: float, taper_s: float, fall_s: float | None = None) -> np.ndarray:
    """Envelope 0 -> 1 over ``taper_s`` at the start and 1 -> 0 over ``fall_s`` (default ``taper_s``)
    at the end.

    Raised cosine, so amplitude and its slope are continuous: the driving actuator starts and
    stops without a velocity step.
    """
    w = np.ones_like(t_s, dtype=float)
    fall_s = taper_s if fall_s is None else fall_s
    if taper_s > 0.0:
        rise = t_s < taper_s
        w[rise] = 0.5 * (1.0 - np.cos(np.pi * t_s[rise] / taper_s))
    if fall_s > 0.0:
        fall = t_s > duration_s - fall_s
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.clip(duration_s - t_s[fall], 0.0, None) / fall_s))
        w[fall] = np.minimum(w[fall], ramp)
    return w


@dataclass(frozen=True, slots=True, kw_only=True)
class SegmentBase(ABC):
    """Fields every kind has; validation on construction."""

    kind: ClassVar[str] = ""
    # envelope quantity -> the key a refusal names (force, position, velocity, flow, frequency)
    envelope_keys: ClassVar[dict[str, str]] = {}

    name: str = spec("", "Name shown in the plan, the UI and the log (default: made from the values)", default="")
    speed_compensation: bool | None = spec(
        "", "Speed compensation on (true) or off (false) during this segment; absent: left as it is", default=None
    )
    acquisition_rate_Hz: float | None = spec(
        "Hz",
        "Log sample rate during this segment; must divide the control rate (absent: control rate)",
        0.0,
        lo_open=True,
        default=None,
    )

    def __post_init__(self) -> None:
        source, prefix = schema.current_location(self.kind)
        schema.validate_fields(self, source, prefix)

        def failure(key: str, value: object, reason: str) -> ProcedureError:
            return schema.fail(source, f"{prefix}.{key}", value, reason)

        self._derive(failure)
        if not self.name:
            object.__setattr__(self, "name", self.default_name())

    # hooks each kind overrides
    def _derive(self, failure: Fail) -> None:  # noqa: B027 - optional hook, most kinds derive nothing
        """Cross-field checks and derived values (duration_s of cycle-based kinds)."""

    def default_name(self) -> str:
        return self.kind

    def describe(self) -> str:
        """The parameters in a few words, for the plan table."""
        return ""

    @property
    def max_frequency_Hz(self) -> float:
        """Highest frequency in the commands (0 for ramps and holds)."""
        return 0.0

    @property
    def taper_s(self) -> float:
        """The segment's own taper of its moving part, s (0: none); a hold tapers over at least this."""
        return 0.0

    @abstractmethod
    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        """Force command (N) and position setpoint (m) at t_s seconds into the segment."""

    def setpoint_parts(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Mean force, moving force (N), mean position, moving position (m): a hold tapers the
        moving parts out and keeps the means. Kinds without an oscillation have no moving part."""
        f, x = self.setpoints(t_s, start)
        zero = np.zeros_like(np.asarray(f, dtype=float))
        return f, zero, x, zero

    def to_table(self) -> dict[str, Any]:
        """The segment as a TOML table (kind first, defaults left out): what a file would say."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in fields(self):
            if not f.init:
                continue
            value = getattr(self, f.name)
            if value is None or (f.name == "name" and value == self.default_name()):
                continue
            if not schema.required(f) and value == f.default:
                continue
            out[f.name] = value
        return out


def _fmt_N(x: float) -> str:
    return f"{x:g} N"


@dataclass(frozen=True, slots=True, kw_only=True)
class Ramp(SegmentBase):
    """Take the force command (and optionally the driving-actuator position) to a value over a time."""

    kind: ClassVar[str] = "ramp"
    envelope_keys: ClassVar[dict[str, str]] = {
        "force": "force_N",
        "position": "position_m",
        "velocity": "duration_s",
        "flow": "duration_s",
    }

    force_N: float = spec("N", "Force command at the end of the ramp (sign: direction)")
    duration_s: float = spec("s", "Time the ramp takes", 0.0, lo_open=True)
    position_m: float | None = spec(
        "m", "Driving-actuator position at the end (absent: stays where it is)", default=None
    )
    shape: str = spec(
        "",
        "linear: constant rate; cosine: smooth start and end (half cosine)",
        choices=("linear", "cosine"),
        default="linear",
    )

    def default_name(self) -> str:
        return f"ramp to {_fmt_N(self.force_N)}"

    def describe(self) -> str:
        pos = "" if self.position_m is None else f", to {self.position_m * 1e3:g} mm"
        return f"to {_fmt_N(self.force_N)} in {self.duration_s:g} s{pos}" + (
            ", cosine" if self.shape == "cosine" else ""
        )

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        s = np.clip(np.asarray(t_s, dtype=float) / self.duration_s, 0.0, 1.0)
        g = s if self.shape == "linear" else 0.5 * (1.0 - np.cos(np.pi * s))
        force = start.force_N + (self.force_N - start.force_N) * g
        end_x = start.position_m if self.position_m is None else self.position_m
        return force, start.position_m + (end_x - start.position_m) * g


@dataclass(frozen=True, slots=True, kw_only=True)
class Hold(SegmentBase):
    """Keep the force command and the position where they are."""

    kind: ClassVar[str] = "hold"
    envelope_keys: ClassVar[dict[str, str]] = {}

    duration_s: float = spec("s", "Time to hold", 0.0, lo_open=True)

    def default_name(self) -> str:
        return f"hold {self.duration_s:g} s"

    def describe(self) -> str:
        return f"{self.duration_s:g} s"

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        return np.full_like(t, start.force_N), np.full_like(t, start.position_m)


def _check_taper(failure: Fail, taper_cycles: float, cycles: float) -> None:
    if 2.0 * taper_cycles > cycles:
        raise failure(
            "taper_cycles",
            taper_cycles,
            f"allowed <= cycles / 2 = {cycles / 2:g} (the taper in and the taper out are part of the cycles)",
        )


@dataclass(frozen=True, slots=True, kw_only=True)
class SineDisturbance(SegmentBase):
    """Drive the bogie side sinusoidally about its present position (Figures 11-14: +/-12.5 mm).

    x = x0 + amplitude * w(t) * sin(2 pi f t), w a raised-cosine taper over ``taper_cycles``
    at each end; the force command holds its present value.
    """

    kind: ClassVar[str] = "sine_disturbance"
    envelope_keys: ClassVar[dict[str, str]] = {
        "position": "amplitude_m",
        "velocity": "frequency_Hz",
        "flow": "frequency_Hz",
        "frequency": "frequency_Hz",
    }

    amplitude_m: float = spec("m", "Amplitude of the driving-actuator sine (peak)", 0.0, lo_open=True)
    frequency_Hz: float = spec("Hz", "Frequency of the sine", 0.0, lo_open=True)
    cycles: float = spec("", "Number of cycles, tapers included", 0.0, lo_open=True)
    taper_cycles: float = spec("", "Cycles of raised-cosine taper in, and again out", 0.0, default=1.0)
    duration_s: float = derived("set by cycles / frequency_Hz")

    def _derive(self, failure: Fail) -> None:  # noqa: B027 - optional hook, most kinds derive nothing
        _check_taper(failure, self.taper_cycles, self.cycles)
        object.__setattr__(self, "duration_s", self.cycles / self.frequency_Hz)

    def default_name(self) -> str:
        return f"disturbance ±{self.amplitude_m * 1e3:g} mm {self.frequency_Hz:g} Hz"

    def describe(self) -> str:
        return (
            f"±{self.amplitude_m * 1e3:g} mm, {self.frequency_Hz:g} Hz, {self.cycles:g} cycles"
            f" (taper {self.taper_cycles:g})"
        )

    @property
    def max_frequency_Hz(self) -> float:
        return self.frequency_Hz

    @property
    def taper_s(self) -> float:
        return self.taper_cycles / self.frequency_Hz

    def setpoint_parts(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        w = raised_cosine_taper(t, self.duration_s, self.taper_s)
        moving = self.amplitude_m * w * np.sin(2.0 * np.pi * self.frequency_Hz * t)
        zero = np.zeros_like(t)
        return np.full_like(t, start.force_N), zero, np.full_like(t, start.position_m), moving

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        fm, _, xm, xo = self.setpoint_parts(t_s, start)
        return fm, xm + xo


@dataclass(frozen=True, slots=True, kw_only=True)
class SineForce(SegmentBase):
    """A sinusoidal force command about a mean, with tapers; the driving actuator holds still."""

    kind: ClassVar[str] = "sine_force"
    envelope_keys: ClassVar[dict[str, str]] = {"force": "amplitude_N", "frequency": "frequency_Hz"}

    amplitude_N: float = spec("N", "Amplitude of the force sine (peak)", 0.0, lo_open=True)
    frequency_Hz: float = spec("Hz", "Frequency of the sine", 0.0, lo_open=True)
    cycles: float = spec("", "Number of cycles, tapers included", 0.0, lo_open=True)
    taper_cycles: float = spec("", "Cycles of raised-cosine taper in, and again out", 0.0, default=1.0)
    mean_N: float | None = spec("N", "Mean force (absent: the force command in force at the start)", default=None)
    duration_s: float = derived("set by cycles / frequency_Hz")

    def _derive(self, failure: Fail) -> None:  # noqa: B027 - optional hook, most kinds derive nothing
        _check_taper(failure, self.taper_cycles, self.cycles)
        object.__setattr__(self, "duration_s", self.cycles / self.frequency_Hz)

    def default_name(self) -> str:
        return f"force sine ±{_fmt_N(self.amplitude_N)} {self.frequency_Hz:g} Hz"

    def describe(self) -> str:
        mean = "" if self.mean_N is None else f" about {_fmt_N(self.mean_N)}"
        return f"±{_fmt_N(self.amplitude_N)}{mean}, {self.frequency_Hz:g} Hz, {self.cycles:g} cycles"

    @property
    def max_frequency_Hz(self) -> float:
        return self.frequency_Hz

    @property
    def taper_s(self) -> float:
        return self.taper_cycles / self.frequency_Hz

    def setpoint_parts(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        mean = start.force_N if self.mean_N is None else self.mean_N
        w = raised_cosine_taper(t, self.duration_s, self.taper_s)
        moving = self.amplitude_N * w * np.sin(2.0 * np.pi * self.frequency_Hz * t)
        zero = np.zeros_like(t)
        return np.full_like(t, mean), moving, np.full_like(t, start.position_m), zero

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        fm, fo, xm, _ = self.setpoint_parts(t_s, start)
        return fm + fo, xm


@dataclass(frozen=True, slots=True, kw_only=True)
class Sweep(SegmentBase):
    """A stepped or swept sine of the force command, for a frequency response (Figure 9).

    stepped: ``steps`` frequencies from start to stop (log or linear spacing), each held for a
    whole number of cycles (``dwell_cycles``, more if ``min_dwell_s`` needs it), so every step
    starts and ends at the mean. swept: one continuous chirp over ``duration_s``.
    """

    kind: ClassVar[str] = "sweep"
    envelope_keys: ClassVar[dict[str, str]] = {"force": "amplitude_N", "frequency": "stop_frequency_Hz"}

    start_frequency_Hz: float = spec("Hz", "First frequency", 0.0, lo_open=True)
    stop_frequency_Hz: float = spec("Hz", "Last frequency", 0.0, lo_open=True)
    amplitude_N: float = spec("N", "Amplitude of the force sine (peak)", 0.0, lo_open=True)
    mean_N: float | None = spec("N", "Mean force (absent: the force command in force at the start)", default=None)
    spacing: str = spec("", "Frequency spacing", choices=("log", "linear"), default="log")
    mode: str = spec(
        "", "stepped: dwell at each frequency; swept: continuous chirp", choices=("stepped", "swept"), default="stepped"
    )
    steps: int | None = spec("", "stepped: number of frequencies (default 10)", 2, 10000, default=None)
    dwell_cycles: int | None = spec("", "stepped: whole cycles at each frequency (default 5)", 1, 1e6, default=None)
    min_dwell_s: float | None = spec("s", "stepped: least time at each frequency (default 0)", 0.0, default=None)
    duration_s: float | None = spec(
        "s", "swept: time of the chirp (stepped: set by the steps)", 0.0, lo_open=True, default=None
    )
    taper_cycles: float | None = spec(
        "",
        "swept: cycles of raised-cosine taper in (at the start frequency) and out (at the stop frequency), "
        "so the chirp starts and ends at the mean with no step (default 1)",
        0.0,
        default=None,
    )

    def _derive(self, failure: Fail) -> None:  # noqa: B027 - optional hook, most kinds derive nothing
        if self.start_frequency_Hz == self.stop_frequency_Hz:
            raise failure(
                "stop_frequency_Hz",
                self.stop_frequency_Hz,
                "must differ from start_frequency_Hz (use sine_force for one frequency)",
            )
        if self.mode == "swept":
            for key in ("steps", "dwell_cycles", "min_dwell_s"):
                if getattr(self, key) is not None:
                    raise failure(key, getattr(self, key), "only for mode = 'stepped'")
            if self.duration_s is None:
                raise failure("duration_s", schema.MISSING_VALUE, "required for mode = 'swept' (s, > 0)")
            rise, fall = self.sweep_tapers_s()
            if rise + fall > self.duration_s:
                raise failure(
                    "taper_cycles",
                    self.taper_cycles,
                    f"the tapers in ({rise:g} s) and out ({fall:g} s) take longer than "
                    f"duration_s = {self.duration_s:g} s",
                )
            return
        if self.taper_cycles is not None:
            raise failure(
                "taper_cycles", self.taper_cycles, "only for mode = 'swept' (each step starts and ends at the mean)"
            )
        if self.duration_s is not None:
            raise failure(
                "duration_s",
                self.duration_s,
                "only for mode = 'swept' (stepped: set by steps, dwell_cycles, min_dwell_s)",
            )
        object.__setattr__(self, "duration_s", float(self.step_bounds_s()[-1]))

    def to_table(self) -> dict[str, Any]:
        out = SegmentBase.to_table(self)
        if self.mode == "stepped":
            out.pop("duration_s", None)  # derived from the steps
        return out

    def frequencies_Hz(self) -> np.ndarray:
        """The step frequencies (stepped) or the end frequencies (swept)."""
        n = self.steps if self.steps is not None else 10
        if self.mode == "swept":
            n = 2
        f0, f1 = self.start_frequency_Hz, self.stop_frequency_Hz
        if self.spacing == "log":
            return np.geomspace(f0, f1, n)
        return np.linspace(f0, f1, n)

    def step_cycles(self) -> np.ndarray:
        """Whole cycles at each step: dwell_cycles, or more to last min_dwell_s."""
        f = self.frequencies_Hz()
        dwell = self.dwell_cycles if self.dwell_cycles is not None else 5
        min_s = self.min_dwell_s if self.min_dwell_s is not None else 0.0
        return np.maximum(float(dwell), np.ceil(min_s * f - 1e-9))

    def step_bounds_s(self) -> np.ndarray:
        """Start time of each step and, last, the end of the sweep (stepped mode)."""
        return np.concatenate([[0.0], np.cumsum(self.step_cycles() / self.frequencies_Hz())])

    def default_name(self) -> str:
        return f"sweep {self.start_frequency_Hz:g}-{self.stop_frequency_Hz:g} Hz ±{_fmt_N(self.amplitude_N)}"

    def describe(self) -> str:
        mean = "" if self.mean_N is None else f" about {_fmt_N(self.mean_N)}"
        if self.mode == "swept":
            return (
                f"±{_fmt_N(self.amplitude_N)}{mean}, {self.start_frequency_Hz:g}-"
                f"{self.stop_frequency_Hz:g} Hz {self.spacing} chirp"
            )
        return (
            f"±{_fmt_N(self.amplitude_N)}{mean}, {len(self.frequencies_Hz())} {self.spacing} steps "
            f"{self.start_frequency_Hz:g}-{self.stop_frequency_Hz:g} Hz"
        )

    @property
    def max_frequency_Hz(self) -> float:
        return max(self.start_frequency_Hz, self.stop_frequency_Hz)

    def phase_rad(self, t_s: np.ndarray) -> np.ndarray:
        """Phase of the sine at ``t_s`` (starts at 0; continuous in both modes)."""
        t = np.asarray(t_s, dtype=float)
        phase: np.ndarray
        if self.mode == "swept":
            T = float(self.duration_s)  # type: ignore[arg-type]
            f0, f1 = self.start_frequency_Hz, self.stop_frequency_Hz
            tc = np.clip(t, 0.0, T)
            if self.spacing == "linear":
                phase = 2.0 * np.pi * (f0 * tc + (f1 - f0) * tc**2 / (2.0 * T))
                return phase
            k = math.log(f1 / f0)
            phase = 2.0 * np.pi * f0 * T / k * np.expm1(k * tc / T)
            return phase
        bounds = self.step_bounds_s()
        f = self.frequencies_Hz()
        i = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(f) - 1)
        phase = 2.0 * np.pi * f[i] * (t - bounds[i])
        return phase

    def sweep_tapers_s(self) -> tuple[float, float]:
        """swept: the taper in (taper_cycles at the start frequency) and out (at the stop frequency), s;
        stepped: none."""
        if self.mode != "swept":
            return 0.0, 0.0
        n = 1.0 if self.taper_cycles is None else float(self.taper_cycles)
        return n / self.start_frequency_Hz, n / self.stop_frequency_Hz

    @property
    def taper_s(self) -> float:
        return max(self.sweep_tapers_s())

    def setpoint_parts(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        mean = start.force_N if self.mean_N is None else self.mean_N
        moving = self.amplitude_N * np.sin(self.phase_rad(t))
        if self.mode == "swept":
            rise, fall = self.sweep_tapers_s()
            moving = moving * raised_cosine_taper(t, float(self.duration_s), rise, fall)  # type: ignore[arg-type]
        return np.full_like(t, mean), moving, np.full_like(t, start.position_m), np.zeros_like(t)

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        fm, fo, xm, _ = self.setpoint_parts(t_s, start)
        return fm + fo, xm


@dataclass(frozen=True, slots=True, kw_only=True)
class Curve(SegmentBase):
    """Curve negotiation: train speed, radius and transitions turned into the lateral force.

    Paper section 6: the force per bogie balances the centrifugal force of its share of the
    car body, F = m / n * a with a = v^2 / R - g * cant / gauge (the uncompensated lateral
    acceleration). 44,000 kg on two bogies at 220 km/h on 1,500 m gives 54,770 N (the paper's
    55,000 N); a = 1.5 m/s^2 gives 33,000 N. Along a transition (clothoid, cant ramped with
    it) the force changes linearly with distance; on the straights it is zero.
    """

    kind: ClassVar[str] = "curve"
    envelope_keys: ClassVar[dict[str, str]] = {"force": "speed_km_h", "frequency": "speed_km_h"}

    speed_km_h: float = spec("km/h", "Train speed (constant through the curve)", 0.0, 600.0, lo_open=True)
    radius_m: float = spec("m", "Radius of the full curve", 0.0, lo_open=True)
    transition_m: float = spec("m", "Length of the entry transition (straight to full curve)", 0.0, lo_open=True)
    curve_length_m: float = spec("m", "Length of the full curve between the transitions", 0.0)
    exit_transition_m: float | None = spec(
        "m", "Length of the exit transition (absent: as the entry)", 0.0, lo_open=True, default=None
    )
    straight_before_m: float = spec("m", "Straight track before the entry transition", 0.0, default=0.0)
    straight_after_m: float = spec("m", "Straight track after the exit transition", 0.0, default=0.0)
    cant_m: float = spec("m", "Applied cant (superelevation) on the full curve", 0.0, 0.25, default=0.0)
    track_gauge_m: float = spec(
        "m", "Distance between the rail centres (cant angle = cant / gauge)", 0.5, 2.5, default=1.5
    )
    car_body_mass_kg: float = spec(
        "kg", "Car body mass (absent: vehicle.car_body_mass_kg of the config)", 0.0, lo_open=True
    )
    bogies_per_car: int = spec("", "Bogies sharing it (absent: vehicle.bogies_per_car of the config)", 1, 8)
    direction: str = spec(
        "", "Sign of the force command on the curve", choices=("positive", "negative"), default="positive"
    )
    duration_s: float = derived("set by the lengths / speed_km_h")

    @classmethod
    def on(cls, config: RigConfig, **values: Any) -> Curve:
        """A curve whose car body mass and bogie count come from the rig configuration."""
        values.setdefault("car_body_mass_kg", config.vehicle.car_body_mass_kg)
        values.setdefault("bogies_per_car", config.vehicle.bogies_per_car)
        return cls(**values)

    @property
    def speed_m_s(self) -> float:
        return self.speed_km_h / 3.6

    @property
    def exit_m(self) -> float:
        return self.transition_m if self.exit_transition_m is None else self.exit_transition_m

    @property
    def lateral_acceleration_m_s2(self) -> float:
        """Uncompensated lateral acceleration on the full curve (cant deficiency times g / gauge)."""
        return self.speed_m_s**2 / self.radius_m - STANDARD_GRAVITY_M_S2 * self.cant_m / self.track_gauge_m

    @property
    def curve_force_N(self) -> float:
        """Force command on the full curve: the car body's share per bogie times the acceleration."""
        sign = 1.0 if self.direction == "positive" else -1.0
        return sign * self.car_body_mass_kg / self.bogies_per_car * self.lateral_acceleration_m_s2

    def _derive(self, failure: Fail) -> None:  # noqa: B027 - optional hook, most kinds derive nothing
        length = self.straight_before_m + self.transition_m + self.curve_length_m + self.exit_m + self.straight_after_m
        object.__setattr__(self, "duration_s", length / self.speed_m_s)

    def default_name(self) -> str:
        return f"curve {self.speed_km_h:g} km/h R {self.radius_m:g} m"

    def describe(self) -> str:
        cant = f", cant {self.cant_m * 1e3:g} mm" if self.cant_m else ""
        return (
            f"{self.speed_km_h:g} km/h, R {self.radius_m:g} m, transition {self.transition_m:g} m"
            f"{cant}: {self.curve_force_N:.0f} N"
        )

    def setpoints(self, t_s: np.ndarray, start: Setpoint) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t_s, dtype=float)
        s = t * self.speed_m_s  # distance travelled
        a = self.straight_before_m
        b = a + self.transition_m
        c = b + self.curve_length_m
        d = c + self.exit_m
        profile = np.interp(s, [a, b, c, d], [0.0, 1.0, 1.0, 0.0], left=0.0, right=0.0)
        return self.curve_force_N * profile, np.full_like(t, start.position_m)


KINDS: dict[str, type[SegmentBase]] = {cls.kind: cls for cls in (Ramp, Hold, SineDisturbance, SineForce, Sweep, Curve)}
