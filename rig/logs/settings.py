"""The ``[logging]`` table of the rig configuration: how the HDF5 writer buffers, flushes and compresses.

Its schema is declared with the rest of the configuration, in rig/config/logs.py; ``config.logging``
is the table. Re-exported here for the writer and its users.
"""

from __future__ import annotations

from rig.config.logs import LoggingSettings

__all__ = ["LoggingSettings"]
