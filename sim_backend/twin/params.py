"""Twin parameters by name: the configuration keys a sweep varies and a fit identifies.

A parameter is any numeric key of the rig configuration, named by its path (``hydraulics.bulk_modulus_Pa``)
or by one of the short names of :data:`ALIASES`. :func:`with_values` makes the configuration of a case:
``checked`` (the default) goes through RigConfig.replace, so the copy is validated as a file and its
text records the change (what a case's log stores); ``checked=False`` checks each value against its
key's declared type and range and the cross-field rules, and skips re-reading the whole file: about
a hundred times cheaper, for the thousands of cases of a sweep whose configurations only feed the
twin's arrays.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, get_type_hints

from rig.config import SECTIONS, RigConfig, check_consistency
from rig.config.schema import Locator, check_value, input_fields
from rig.config.toml_text import render_data
from rig.errors import ConfigError

# Short names for the parameters a lab asks about most (paper section 4's servovalve, oil, seals, I/O).
ALIASES: dict[str, str] = {
    "bulk_modulus": "hydraulics.bulk_modulus_Pa",
    "valve_flow_gain": "servovalve.rated_flow_m3_s",
    "valve_bandwidth": "servovalve.natural_frequency_Hz",
    "valve_damping": "servovalve.damping_ratio",
    "leakage": "servovalve.null_leakage_m3_s",
    "coulomb_friction": "actuator.coulomb_friction_N",
    "viscous_friction": "actuator.viscous_friction_N_s_m",
    "dead_volume": "actuator.dead_volume_per_line_m3",
    "orifice_flow": "bypass.orifice_rated_flow_m3_s",
    "io_delay": "simulation.command_delay_s",
    "drive_position_gain": "driving_actuator.position_gain_1_m",
    "moving_mass": "driving_actuator.moving_mass_kg",
    "fixture_stiffness": "rig.fixture_stiffness_N_m",
    "fixture_mass": "rig.fixture_mass_kg",
    "fixture_damping": "rig.fixture_damping_N_s_m",
}
# Names the twin does not model, and why (none at present: kept so a refusal can say why).
NOT_MODELLED: dict[str, str] = {}


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One twin parameter: the name it was asked by, and its configuration key."""

    name: str
    section: str
    key: str
    unit: str
    doc: str

    @property
    def path(self) -> str:
        return f"{self.section}.{self.key}"

    def value(self, cfg: RigConfig) -> float:
        return float(getattr(getattr(cfg, self.section), self.key))


def parameter(name: str) -> Parameter:
    """The parameter called ``name`` (a short name or a key path); a clear error for anything else."""
    name = name.strip()
    if name in NOT_MODELLED:
        raise ConfigError(f"parameter {name!r}: {NOT_MODELLED[name]}")
    path = ALIASES.get(name, name)
    section, _, key = path.partition(".")
    if section not in SECTIONS or not key:
        known = ", ".join(sorted(ALIASES))
        raise ConfigError(
            f"parameter {name!r}: not a short name ({known}) or a key path such as hydraulics.bulk_modulus_Pa"
        )
    cls = SECTIONS[section]
    fields = {f.name: f for f in input_fields(cls)}
    hints = get_type_hints(cls)
    if key not in fields:
        raise ConfigError(f"parameter {name!r}: [{section}] has no key {key!r} (known: {', '.join(sorted(fields))})")
    if hints[key] not in (float, int):
        raise ConfigError(f"parameter {name!r}: {path} is not a number, it cannot be swept or fitted")
    md = fields[key].metadata
    return Parameter(name, section, key, str(md.get("unit", "")), str(md.get("doc", "")))


def parameters(names: str | list[str]) -> list[Parameter]:
    """Parameters from a comma-separated list or a list of names; each at most once."""
    items = [n for n in (names.split(",") if isinstance(names, str) else names) if n.strip()]
    if not items:
        raise ConfigError("parameters: none named")
    out = [parameter(n) for n in items]
    paths = [p.path for p in out]
    dup = sorted({p for p in paths if paths.count(p) > 1})
    if dup:
        raise ConfigError(f"parameters: {', '.join(dup)} named more than once")
    return out


def _by_section(values: Mapping[Parameter, float]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for prm, v in values.items():
        hint = get_type_hints(SECTIONS[prm.section])[prm.key]
        out.setdefault(prm.section, {})[prm.key] = int(round(v)) if hint is int else float(v)
    return out


def with_values(cfg: RigConfig, values: Mapping[Parameter, float], *, checked: bool = True) -> RigConfig:
    """``cfg`` with the parameters set (see the module docstring for ``checked``)."""
    if not values:
        return cfg
    sections = _by_section(values)
    if checked:
        return cfg.replace(**sections)
    locate = Locator("twin parameters")
    new = {}
    for section, table in sections.items():
        cls = SECTIONS[section]
        hints = get_type_hints(cls)
        md = {f.name: f.metadata for f in input_fields(cls)}
        for key, v in table.items():
            table[key] = check_value(locate, f"{section}.{key}", v, hints[key], md[key])
        new[section] = dataclasses.replace(getattr(cfg, section), **table)
    out = dataclasses.replace(cfg, **new)
    check_consistency(out, lambda path: "twin parameters")
    return out


def overlay_text(values: Mapping[Parameter, float], header: str = "") -> str:
    """A configuration overlay that sets only these keys (load it over the base: rig config show --config)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    body = render_data(_by_section(values))
    return ("\n".join(lines) + "\n" if lines else "") + body
