"""The [can] and [serial] tables of the rig configuration: how the drivers reach the rig.

Their schema is declared with the rest of the configuration, in rig/config/links.py (the
configuration is typed without importing the drivers); ``config.can`` and ``config.serial`` are
the tables. The keys both links have (mode, timeouts, heartbeats, watchdog) are declared once,
in ``LinkSettings``; the supported python-can interfaces are ``CAN_INTERFACES`` there.
"""

from __future__ import annotations

from rig.config import RigConfig
from rig.config.links import (
    BITRATE_RULES,
    CAN_INTERFACES,
    SLCAN_BITRATES,
    CanSettings,
    LinkSettings,
    SerialSettings,
    bitrate_applied,
    bitrate_rule,
)

__all__ = [
    "BITRATE_RULES",
    "CAN_INTERFACES",
    "SLCAN_BITRATES",
    "CanSettings",
    "LinkSettings",
    "SerialSettings",
    "bitrate_applied",
    "bitrate_rule",
    "can_settings",
    "serial_settings",
]


def can_settings(config: RigConfig) -> CanSettings:
    """The [can] table of ``config``."""
    return config.can


def serial_settings(config: RigConfig) -> SerialSettings:
    """The [serial] table of ``config``."""
    return config.serial
