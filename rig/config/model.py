"""The whole rig configuration: one typed, frozen section per TOML table, and where each value came from.

``config.can.channel`` or ``config.limits.detector`` are typed attributes (mypy sees their
types), whatever file set them. A configuration also keeps its provenance: ``text``, a complete
TOML text that parses back to the same configuration (the file itself when there was one, else
the merged result with each value's source), ``layers`` (each file or command-line overlay, with
its own text) and ``origins`` (key path -> the layer that set it).
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, get_type_hints

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.config.control import Control, SpeedCompensation
from rig.config.limits import LimitsConfig
from rig.config.links import CanSettings, SerialSettings
from rig.config.logs import LoggingSettings
from rig.config.plant import (
    Actuator,
    Bypass,
    DrivingActuator,
    Hydraulics,
    RigSection,
    Sensors,
    Servovalve,
    ShutoffValve,
    Vehicle,
)
from rig.config.simulation import Simulation
from rig.config.site import SiteSettings, TestMetadata
from rig.config.supervisor import SupervisorSettings
from rig.errors import ConfigError

DEFAULT = "default"  # the origin of a key no layer set: the schema's default
MAX_QUEUE_BYTES = 1 << 30  # the log writer's queue, full: [logging] queue_blocks x [supervisor] block_rows rows


@dataclass(frozen=True)
class ConfigLayer:
    """One file or command-line overlay, as read: merged in order, later layers win."""

    source: str  # a path, or "command line (--can-channel)"
    text: str = field(repr=False)  # its own TOML text (for an overlay built from options, rendered)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode("utf-8")).hexdigest()


def _provenance(**kw: Any) -> Any:
    return field(compare=False, repr=False, metadata={"provenance": True}, **kw)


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
    # Tables a file may leave out: every key has a default.
    logging: LoggingSettings = field(default_factory=LoggingSettings)
    can: CanSettings = field(default_factory=CanSettings)
    serial: SerialSettings = field(default_factory=SerialSettings)
    supervisor: SupervisorSettings = field(default_factory=SupervisorSettings)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    site: SiteSettings = field(default_factory=SiteSettings)
    meta: TestMetadata = field(default_factory=TestMetadata)
    # Provenance (not compared: two configurations are equal when their values are).
    source: str = field(default="<defaults>", compare=False)
    text: str = field(default="", compare=False, repr=False)
    layers: tuple[ConfigLayer, ...] = _provenance(default=())
    origins: Mapping[str, str] = _provenance(default_factory=dict)

    def origin(self, path: str) -> str:
        """The layer that set ``path`` (``can.channel``, ``limits.detector.force_high.high``), or 'default'."""
        return self.origins.get(path, DEFAULT)

    def as_dict(self) -> dict[str, Any]:
        """The values as plain nested dicts and tuples, one entry per table."""
        return {name: dataclasses.asdict(getattr(self, name)) for name in SECTIONS}

    def replace(self, **sections: Any) -> RigConfig:
        """A copy with some sections changed: ``{key: value}`` for a few keys, or a whole section object.

        The copy is checked as a file would be, and its ``text`` and ``origins`` record the
        change (source 'code (RigConfig.replace)'), so a log of a run made with it says what ran.
        """
        from rig.config.loading import replaced

        return replaced(self, sections)


def _sections() -> dict[str, type]:
    hints = get_type_hints(RigConfig)
    return {
        f.name: hints[f.name]
        for f in dataclasses.fields(RigConfig)
        if f.name not in ("source", "text") and not f.metadata.get("provenance")
    }


SECTIONS: dict[str, type] = _sections()  # table name -> its dataclass, in file order
REQUIRED_SECTIONS: tuple[str, ...] = tuple(
    f.name
    for f in dataclasses.fields(RigConfig)
    if f.name in SECTIONS and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
)


def check_consistency(cfg: RigConfig, source_of: Any) -> None:
    """Cross-field checks that one key's range cannot express; ``source_of(path)`` names the file."""

    def refuse(path: str, value: Any, reason: str) -> ConfigError:
        return ConfigError(f"{source_of(path)}: {path} = {value!r}: {reason}")

    h = cfg.hydraulics
    if h.return_pressure_Pa >= h.supply_pressure_Pa:
        raise refuse(
            "hydraulics.return_pressure_Pa",
            h.return_pressure_Pa,
            f"must be below supply_pressure_Pa = {h.supply_pressure_Pa!r}",
        )
    a = cfg.actuator
    if a.stroke_nominal_m > a.stroke_total_m:
        raise refuse(
            "actuator.stroke_nominal_m", a.stroke_nominal_m, f"must not exceed stroke_total_m = {a.stroke_total_m!r}"
        )
    b = cfg.bypass
    if b.pilot_open_Pa >= b.pilot_close_Pa:
        raise refuse("bypass.pilot_open_Pa", b.pilot_open_Pa, f"must be below pilot_close_Pa = {b.pilot_close_Pa!r}")
    sn = cfg.sensors
    if sn.pressure_min_Pa >= sn.pressure_max_Pa:
        raise refuse(
            "sensors.pressure_min_Pa", sn.pressure_min_Pa, f"must be below pressure_max_Pa = {sn.pressure_max_Pa!r}"
        )
    row_bytes = 8 * (len(CONTROL_CHANNELS) + len(TRUTH_CHANNELS))
    queue = cfg.logging.queue_blocks * cfg.supervisor.block_rows * row_bytes
    if queue > MAX_QUEUE_BYTES:
        raise refuse(
            "logging.queue_blocks",
            cfg.logging.queue_blocks,
            f"with supervisor.block_rows = {cfg.supervisor.block_rows} the full queue would take "
            f"{queue / 2**20:.0f} MiB: allowed <= {MAX_QUEUE_BYTES / 2**20:.0f} MiB",
        )
