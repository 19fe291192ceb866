"""The rig configuration: one schema, loaded from TOML into frozen dataclasses.

Every section is a frozen dataclass whose fields carry their unit, allowed range and meaning
as metadata; the values themselves live in one file, ``rig/data/demonstrator.toml``, whose
sources are given in ``docs/parameters.md``. A configuration file must be complete: a missing
key, an unknown key, a wrong type, not-a-number or a value out of range is refused with a
message naming the file, the key path, the value and the allowed range.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from importlib import resources
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from rig.errors import ConfigError


def q(
    unit: str,
    doc: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    choices: tuple[str, ...] | None = None,
    default: Any = MISSING,
) -> Any:
    """Declare a schema field: unit, meaning, range [lo, hi] (lo excluded when lo_open)."""
    md = {"unit": unit, "doc": doc, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    if default is MISSING:
        return field(metadata=md)
    return field(default=default, metadata=md)


POS = dict(lo=0.0, lo_open=True)  # strictly positive


@dataclass(frozen=True)
class RigSection:
    name: str = q("", "Name of this rig configuration")
    mode: str = q(
        "",
        "rig: car-body side fixed (Figure 10); vehicle: car body on the passive suspension",
        choices=("rig", "vehicle"),
    )


@dataclass(frozen=True)
class Hydraulics:
    supply_pressure_Pa: float = q("Pa", "Supply pressure p_s (gauge)", **POS)
    return_pressure_Pa: float = q("Pa", "Return line pressure (gauge)", 0.0, 5e6)
    bulk_modulus_Pa: float = q("Pa", "Effective fluid bulk modulus, hoses included", **POS)
    orifice_transition_Pa: float = q("Pa", "Pressure below which orifice flow turns laminar", **POS)
    min_pressure_Pa: float = q("Pa", "Lowest line pressure (cavitation floor, gauge)", -1e5, 1e6)


@dataclass(frozen=True)
class Actuator:
    area_m2: float = q("m^2", "Combined balanced area A of the opposed pair", **POS)
    stroke_total_m: float = q("m", "Total available stroke (end stop to end stop)", **POS)
    stroke_nominal_m: float = q("m", "Nominal travel (peak to peak)", **POS)
    dead_volume_per_line_m3: float = q("m^3", "Oil volume per control line outside the chambers", **POS)
    piston_mass_kg: float = q("kg", "Mass m of the actuator pistons and rods", **POS)
    coulomb_friction_N: float = q("N", "Seal Coulomb friction of the pair", 0.0)
    viscous_friction_N_s_m: float = q("N s/m", "Seal viscous friction of the pair", 0.0)
    friction_velocity_m_s: float = q("m/s", "Velocity over which Coulomb friction builds up", **POS)
    end_stop_stiffness_N_m: float = q("N/m", "Stiffness of the mechanical end stops", **POS)
    end_stop_damping_N_s_m: float = q("N s/m", "Damping of the mechanical end stops", 0.0)
    max_force_N: float = q("N", "Maximum force of the pair (paper section 4)", **POS)


@dataclass(frozen=True)
class Servovalve:
    rated_flow_m3_s: float = q("m^3/s", "Rated flow at the rated valve pressure drop", **POS)
    rated_pressure_drop_Pa: float = q("Pa", "Rated total valve drop (both metering edges)", **POS)
    natural_frequency_Hz: float = q("Hz", "Spool natural frequency", **POS)
    damping_ratio: float = q("", "Spool damping ratio", **POS)
    spool_stop: float = q("", "Spool end stop, in units of rated opening", 1.0, 2.0)
    null_leakage_m3_s: float = q("m^3/s", "Internal leakage at null with supply pressure on", 0.0)


@dataclass(frozen=True)
class Bypass:
    orifice_rated_flow_m3_s: float = q("m^3/s", "Fixed bypass orifice flow at its rated drop", 0.0)
    orifice_rated_pressure_Pa: float = q("Pa", "Fixed bypass orifice rated pressure drop", **POS)
    valve_rated_flow_m3_s: float = q("m^3/s", "Bypass valves (pair) flow when open", **POS)
    valve_rated_pressure_drop_Pa: float = q("Pa", "Bypass valves (pair) drop at rated flow", **POS)
    valve_transition_Pa: float = q("Pa", "Laminar transition pressure of the bypass valves", **POS)
    pilot_close_Pa: float = q("Pa", "Pilot pressure at which the bypass valves are fully closed", **POS)
    pilot_open_Pa: float = q("Pa", "Pilot pressure below which the bypass valves are fully open", 0.0)
    valve_time_constant_s: float = q("s", "Bypass valve poppet time constant", **POS)


@dataclass(frozen=True)
class ShutoffValve:
    time_constant_s: float = q("s", "Solenoid shutoff valve response (supply port and pilots)", **POS)


@dataclass(frozen=True)
class DrivingActuator:
    area_m2: float = q("m^2", "Driving actuator piston area (symmetric)", **POS)
    moving_mass_kg: float = q("kg", "Moving mass: driving piston, rod and fixture", **POS)
    volume_per_chamber_m3: float = q("m^3", "Oil volume per chamber at mid stroke", **POS)
    valve_rated_flow_m3_s: float = q("m^3/s", "Driving servovalve rated flow", **POS)
    valve_rated_pressure_drop_Pa: float = q("Pa", "Driving servovalve rated total drop", **POS)
    valve_time_constant_s: float = q("s", "Driving servovalve first-order time constant", **POS)
    viscous_friction_N_s_m: float = q("N s/m", "Driving actuator viscous friction", 0.0)
    stroke_half_m: float = q("m", "Driving actuator hard stops at +/- this position", **POS)
    position_gain_1_m: float = q("1/m", "Position controller proportional gain (valve per metre)", **POS)
    velocity_feedforward_s_m: float = q("s/m", "Position controller velocity feedforward", 0.0)


@dataclass(frozen=True)
class Vehicle:
    car_body_mass_kg: float = q("kg", "Car body mass on the fixture (section 4)", **POS)
    lateral_stiffness_N_m: float = q("N/m", "Passive lateral suspension stiffness k", 0.0)
    lateral_damping_N_s_m: float = q("N s/m", "Passive lateral suspension damping c", 0.0)
    bogies_per_car: int = q("", "Bogies sharing the car body's lateral force", 1, 4)


@dataclass(frozen=True)
class Sensors:
    pressure_min_Pa: float = q("Pa", "Pressure transducer range, low end", -1e6, 1e6)
    pressure_max_Pa: float = q("Pa", "Pressure transducer range, high end", **POS)
    pressure_natural_frequency_Hz: float = q("Hz", "Pressure transducer and filter resonance", **POS)
    pressure_damping_ratio: float = q("", "Pressure transducer filter damping", **POS)
    pressure_noise_Pa: float = q("Pa", "Pressure noise, one standard deviation", 0.0)
    velocity_max_m_s: float = q("m/s", "Velocity transducer range (+/-)", **POS)
    velocity_bandwidth_Hz: float = q("Hz", "Velocity transducer first-order bandwidth", **POS)
    velocity_noise_m_s: float = q("m/s", "Velocity noise, one standard deviation", 0.0)
    position_max_m: float = q("m", "Driving actuator position transducer range (+/-)", **POS)
    position_bandwidth_Hz: float = q("Hz", "Position transducer first-order bandwidth", **POS)
    position_noise_m: float = q("m", "Position noise, one standard deviation", 0.0)
    adc_bits: int = q("bit", "A/D converter resolution", 8, 24)
    dac_bits: int = q("bit", "D/A converter resolution on the valve command", 8, 24)


@dataclass(frozen=True)
class Control:
    rate_Hz: float = q("Hz", "Controller recursion rate", **POS)
    dead_band_N: float = q("N", "Dead band on the force error", 0.0)
    integrator_gain_1_N_s: float = q("1/(N s)", "Integrator gain G_p", **POS)
    integrator_limit: float = q("", "Saturation of the integrator output V_I (valve units)", **POS)
    proportional_gain_1_N: float = q("1/N", "Proportional feedback gain H_p", 0.0)
    lag_zero_time_constant_s: float = q("s", "Lag network zero tau_z3", **POS)
    lag_pole_ratio: float = q("", "tau_p3 / tau_z3 (paper: 3)", 1.0)
    derivative_gain_s_N: float = q("s/N", "Derivative feedback gain H_D", 0.0)
    derivative_filter_s: float = q("s", "First-order filter on the derivative feedback", **POS)
    x_delta_Pa: float = q("Pa", "Constant pressure term Delta in X, equation (2)", **POS)
    x_load_coefficient: float = q("", "Load pressure coefficient k_x in X, equation (2)", 0.0, 1.0)
    valve_command_limit: float = q("", "Limit of the valve command V_A (D/A full scale)", **POS)


@dataclass(frozen=True)
class SpeedCompensation:
    enabled: bool = q("", "Speed compensation on at start")
    gain_s_m: float = q("s/m", "H_s = A / G_Q, equation (4)", 0.0)
    lead_time_constant_s: float = q("s", "tau_z5, equation (5)", 0.0)
    velocity_filter_s: float = q("s", "Low-pass on the velocity signal (keeps the structure's resonance out)", **POS)
    acceleration_filter_s: float = q("s", "Filter on the derivative of the velocity signal", **POS)
    y_delta_Pa: float = q("Pa", "Pressure term Delta in Y, equation (6) as read here", 0.0)
    y_coefficient: float = q("", "Coefficient of the load term in Y", 0.0)
    y_exponent: float = q("", "Exponent of the load term in Y", **POS)


@dataclass(frozen=True)
class Simulation:
    seed: int = q("", "Seed of the noise generator", 0)
    substeps: int = q("", "Minimum integration substeps per control period", 1, 1000)
    stability_margin: float = q("", "Largest |eigenvalue| * substep allowed before adding substeps", 0.1, 2.7)
    command_delay_s: float = q("s", "From sampling to the new command reaching the valve (I/O latency)", 0.0, 0.01)


@dataclass(frozen=True)
class RigConfig:
    """The whole rig configuration, one frozen dataclass per TOML table."""

    rig: RigSection
    hydraulics: Hydraulics
    actuator: Actuator
    servovalve: Servovalve
    bypass: Bypass
    shutoff_valve: ShutoffValve
    driving_actuator: DrivingActuator
    vehicle: Vehicle
    sensors: Sensors
    control: Control
    speed_compensation: SpeedCompensation
    simulation: Simulation
    extra: dict[str, Any] = field(default_factory=dict, compare=False)
    source: str = field(default="<defaults>", compare=False)
    text: str = field(default="", compare=False, repr=False)

    def replace(self, **sections: Any) -> RigConfig:
        """A copy with some sections replaced; nested values as {section: {key: value}}."""
        import dataclasses

        new = {}
        for name, values in sections.items():
            current = getattr(self, name)
            new[name] = dataclasses.replace(current, **values) if isinstance(values, dict) else values
        return dataclasses.replace(self, **new)


# Sections other modules own (limits, can, serial, logging, supervisor) register here: their
# schema still lives in one table, checked the same way.
EXTRA_SECTIONS: dict[str, type] = {}


def register_section(name: str):
    """Class decorator: add a frozen dataclass to the schema as an optional table ``name``."""

    def deco(cls: type) -> type:
        EXTRA_SECTIONS[name] = cls
        return cls

    return deco


def _check_value(source: str, path: str, value: Any, ftype: Any, md: dict) -> Any:
    origin = get_origin(ftype)
    if ftype is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{source}: {path} = {value!r}: expected true or false")
        return value
    if ftype is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{source}: {path} = {value!r}: expected an integer")
    elif ftype is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{source}: {path} = {value!r}: expected a number ({md.get('unit') or 'no unit'})")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{source}: {path} = {value!r}: expected a finite number")
    elif ftype is str:
        if not isinstance(value, str):
            raise ConfigError(f"{source}: {path} = {value!r}: expected a string")
        choices = md.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{source}: {path} = {value!r}: expected one of {', '.join(choices)}")
        return value
    elif origin is tuple or origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{source}: {path} = {value!r}: expected an array")
        (inner, *_) = get_args(ftype) or (Any,)
        return tuple(_check_value(source, f"{path}[{i}]", v, inner, md) for i, v in enumerate(value))
    elif is_dataclass(ftype):
        return _build(source, path, value, ftype)
    lo, hi = md.get("lo"), md.get("hi")
    unit = md.get("unit") or ""
    unit_s = f" {unit}" if unit and unit != "" else ""
    if lo is not None and (value < lo or (md.get("lo_open") and value == lo)):
        rel = ">" if md.get("lo_open") else ">="
        rng = f"allowed {rel} {lo:g}{unit_s}" + (f" and <= {hi:g}{unit_s}" if hi is not None else "")
        raise ConfigError(f"{source}: {path} = {value!r}: {rng}")
    if hi is not None and value > hi:
        raise ConfigError(f"{source}: {path} = {value!r}: allowed <= {hi:g}{unit_s}")
    return value


def _build(source: str, path: str, table: Any, cls: type) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{source}: {path} = {table!r}: expected a table")
    hints = get_type_hints(cls)
    known = {f.name: f for f in fields(cls) if f.init}
    for key in table:
        if key not in known:
            raise ConfigError(f"{source}: {path}.{key}: unknown key (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, f in known.items():
        key_path = f"{path}.{name}" if path else name
        if name not in table:
            if f.default is not MISSING or f.default_factory is not MISSING:  # type: ignore[misc]
                continue
            raise ConfigError(f"{source}: {key_path}: missing ({f.metadata.get('doc', '')})")
        kwargs[name] = _check_value(source, key_path, table[name], hints[name], dict(f.metadata))
    try:
        return cls(**kwargs)
    except ConfigError as exc:  # a section's own cross-checks: make sure the message names the file
        msg = str(exc)
        if msg.startswith(f"{source}:"):
            raise
        raise ConfigError(f"{source}: {msg}") from exc


CORE_SECTIONS = [f.name for f in fields(RigConfig) if f.name not in ("extra", "source", "text")]


def parse_config(text: str, source: str = "<string>") -> RigConfig:
    """Parse and validate configuration text; ``source`` names it in every error."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML: {exc}") from exc
    _import_section_owners()
    hints = get_type_hints(RigConfig)
    allowed = set(CORE_SECTIONS) | set(EXTRA_SECTIONS)
    for key in data:
        if key not in allowed:
            raise ConfigError(f"{source}: {key}: unknown table (known: {', '.join(sorted(allowed))})")
    core = {}
    for name in CORE_SECTIONS:
        if name not in data:
            raise ConfigError(f"{source}: [{name}]: missing table")
        core[name] = _build(source, name, data[name], hints[name])
    extra = {}
    for name, cls in EXTRA_SECTIONS.items():
        extra[name] = _build(source, name, data.get(name, {}), cls)
    cfg = RigConfig(**core, extra=extra, source=source, text=text)
    check_consistency(cfg)
    return cfg


def check_consistency(cfg: RigConfig) -> None:
    """Cross-field checks that one key's range cannot express."""
    s = cfg.source
    h = cfg.hydraulics
    if h.return_pressure_Pa >= h.supply_pressure_Pa:
        raise ConfigError(
            f"{s}: hydraulics.return_pressure_Pa = {h.return_pressure_Pa!r}: "
            f"must be below supply_pressure_Pa = {h.supply_pressure_Pa!r}"
        )
    a = cfg.actuator
    if a.stroke_nominal_m > a.stroke_total_m:
        raise ConfigError(
            f"{s}: actuator.stroke_nominal_m = {a.stroke_nominal_m!r}: "
            f"must not exceed stroke_total_m = {a.stroke_total_m!r}"
        )
    b = cfg.bypass
    if b.pilot_open_Pa >= b.pilot_close_Pa:
        raise ConfigError(
            f"{s}: bypass.pilot_open_Pa = {b.pilot_open_Pa!r}: must be below pilot_close_Pa = {b.pilot_close_Pa!r}"
        )
    sn = cfg.sensors
    if sn.pressure_min_Pa >= sn.pressure_max_Pa:
        raise ConfigError(
            f"{s}: sensors.pressure_min_Pa = {sn.pressure_min_Pa!r}: must be below "
            f"pressure_max_Pa = {sn.pressure_max_Pa!r}"
        )


_OWNERS = ("rig.supervisor.limits", "rig.supervisor.settings", "drivers.settings", "rig.logs.settings")


def _import_section_owners() -> None:
    import importlib

    for mod in _OWNERS:
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name is None or not mod.startswith(exc.name):
                raise


DEFAULT_CONFIG_NAME = "demonstrator.toml"


def default_config_text() -> str:
    return resources.files("rig.data").joinpath(DEFAULT_CONFIG_NAME).read_text(encoding="utf-8")


def load_config(path: str | Path | None = None) -> RigConfig:
    """Load a configuration file, or the paper's demonstrator when ``path`` is None."""
    if path is None:
        return parse_config(default_config_text(), source=f"rig/data/{DEFAULT_CONFIG_NAME}")
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: configuration file not found") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read configuration: {exc}") from exc
    return parse_config(text, source=str(p))


def schema_rows() -> list[tuple[str, str, str, str]]:
    """(key path, unit, allowed range, meaning) for every key: feeds docs and `rig config schema`."""
    _import_section_owners()
    rows = []
    hints = get_type_hints(RigConfig)
    tables = [(n, hints[n]) for n in CORE_SECTIONS] + list(EXTRA_SECTIONS.items())
    for name, cls in tables:
        for f in fields(cls):
            md = f.metadata
            lo, hi = md.get("lo"), md.get("hi")
            rng = (
                md.get("choices")
                and "|".join(md["choices"])
                or (
                    ("(" if md.get("lo_open") else "[")
                    + (f"{lo:g}" if lo is not None else "-inf")
                    + ", "
                    + (f"{hi:g}" if hi is not None else "inf")
                    + "]"
                )
            )
            rows.append((f"{name}.{f.name}", md.get("unit", ""), rng, md.get("doc", "")))
    return rows
