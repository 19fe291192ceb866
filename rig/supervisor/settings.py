"""The [supervisor] table: arming and disarming sequence, stream blocks and real-time options.

Its schema is declared with the rest of the configuration, in rig/config/supervisor.py (so the
configuration is typed without importing the supervisor); ``config.supervisor`` is the table.
Limits live in [limits] (rig/supervisor/limits.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rig.config.supervisor import SupervisorSettings

if TYPE_CHECKING:
    from rig.config import RigConfig

__all__ = ["SupervisorSettings", "supervisor_settings"]


def supervisor_settings(config: RigConfig) -> SupervisorSettings:
    """The [supervisor] section of ``config``."""
    return config.supervisor
