"""The rig configuration: one schema, typed sections, files merged over the packaged default.

    from rig.config import load_config
    cfg = load_config(["lab.toml"])         # the demonstrator with lab.toml merged over it
    cfg.can.channel, cfg.limits.detector   # typed sections
    cfg.origin("can.channel")              # 'lab.toml': the layer that set it

Modules: ``schema`` (how a key is declared and checked), one module per group of tables
(``plant``, ``control``, ``simulation``, ``limits``, ``supervisor``, ``logs``, ``links``),
``model`` (RigConfig), ``loading`` (files, overlays, merging), ``toml_text`` (writing it back),
``reference`` (the schema as a table). The values live in rig/data/demonstrator.toml, their
sources in docs/parameters.md.
"""

from __future__ import annotations

from rig.config.control import Control, SpeedCompensation
from rig.config.limits import DetectorSpec, LimitsConfig
from rig.config.links import CAN_INTERFACES, CanSettings, LinkSettings, SerialSettings
from rig.config.loading import (
    DEFAULT_CONFIG_NAME,
    DEFAULT_SOURCE,
    ConfigSelection,
    default_config_text,
    load_config,
    merged_text,
    parse_config,
)
from rig.config.logs import LoggingSettings
from rig.config.model import SECTIONS, ConfigLayer, RigConfig, check_consistency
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
from rig.config.reference import SchemaKey, schema_keys, schema_rows
from rig.config.schema import POS, q
from rig.config.simulation import Simulation
from rig.config.supervisor import SupervisorSettings

__all__ = [
    "CAN_INTERFACES",
    "DEFAULT_CONFIG_NAME",
    "DEFAULT_SOURCE",
    "POS",
    "SECTIONS",
    "Actuator",
    "Bypass",
    "CanSettings",
    "ConfigLayer",
    "ConfigSelection",
    "Control",
    "DetectorSpec",
    "DrivingActuator",
    "Hydraulics",
    "LimitsConfig",
    "LinkSettings",
    "LoggingSettings",
    "RigConfig",
    "RigSection",
    "SchemaKey",
    "Sensors",
    "SerialSettings",
    "Servovalve",
    "ShutoffValve",
    "Simulation",
    "SpeedCompensation",
    "SupervisorSettings",
    "Vehicle",
    "check_consistency",
    "default_config_text",
    "load_config",
    "merged_text",
    "parse_config",
    "q",
    "schema_keys",
    "schema_rows",
]
