"""HDF5 test logs: complete, crash-safe and self-describing (format in ``docs/log-format.md``).

    from rig.logs import LogWriter, RunInfo, open_log
    writer = LogWriter(path, RunInfo(test_name=...), channels=CONTROL_CHANNELS)
    writer.start(subscription)        # or writer.start() and writer.submit(item)
    writer.close(status="completed")
    log = open_log(path)              # log.channels["force"].values, .unit; log.events; log.metadata
    recover_log(path)                 # clean copy of a log its writer never closed

Names are imported lazily so that loading the configuration (which imports
``rig.logs.settings``) does not pull in h5py.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "LogWriter": "rig.logs.writer",
    "RunInfo": "rig.logs.runinfo",
    "config_as_dict": "rig.logs.runinfo",
    "open_log": "rig.logs.reader",
    "Log": "rig.logs.reader",
    "Channel": "rig.logs.reader",
    "recover_log": "rig.logs.recover:recover",  # the module rig.logs.recover shadows the name 'recover'
    "Recovery": "rig.logs.recover",
    "LoggingSettings": "rig.logs.settings",
    "FINAL_STATUSES": "rig.logs.format",
    "STATUS_RUNNING": "rig.logs.format",
    "STATUS_RECOVERED": "rig.logs.format",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rig.logs' has no attribute {name!r}")
    module, _, attr = module.partition(":")
    return getattr(importlib.import_module(module), attr or name)
