"""The [can] and [serial] tables of the rig configuration: how the drivers reach the rig.

Both tables are optional in a configuration file (every key has a default here); the
demonstrator's values are in rig/data/demonstrator.toml. Read them with ``can_settings(config)``
and ``serial_settings(config)``. The keys both links have (mode, timeouts, heartbeats, watchdog)
are declared once, in ``LinkSettings``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from rig.config import RigConfig, q, register_section

# python-can interfaces the rig may be configured for. udp_multicast is left out on purpose: its
# traffic leaves the loopback interface on these machines.
CAN_INTERFACES = (
    "virtual",
    "socketcan",
    "slcan",
    "pcan",
    "kvaser",
    "vector",
    "ixxat",
    "neovi",
    "gs_usb",
    "serial",
    "socketcand",
    "cantact",
    "nican",
    "nixnet",
    "systec",
    "usb2can",
)


@dataclass(frozen=True)
class LinkSettings:
    """The keys every framed link to the rig's I/O node has: its mode, timeouts and heartbeats."""

    lockstep: bool = q("", "Step the rig with a SYNC frame per read() instead of running in real time", default=False)
    read_timeout_s: float = q(
        "s",
        "Real time: how long read() waits for a fresh sample before returning the previous one",
        0.0,
        1.0,
        default=0.002,
    )
    sync_timeout_s: float = q("s", "Lockstep: how long read() waits for the answer to a SYNC", 0.001, 10.0, default=0.2)
    open_timeout_s: float = q("s", "How long open() waits for the node's first heartbeat", 0.0, 30.0, default=1.0)
    heartbeat_period_s: float = q("s", "Period of the supervisor's heartbeat", 0.01, 10.0, default=0.1)
    heartbeat_timeout_s: float = q(
        "s", "Node heartbeat silence after which the link is unhealthy", 0.02, 60.0, default=0.5
    )
    watchdog_ms: float = q(
        "ms", "Node de-energises the shutoff valve when commands stop this long", 0.5, 1000.0, default=5.0
    )


def _worded(name: str, doc: str) -> Any:
    """LinkSettings' field ``name`` with its own meaning text (same unit, range and default)."""
    f = next(f for f in fields(LinkSettings) if f.name == name)
    md = f.metadata
    return q(md["unit"], doc, md["lo"], md["hi"], lo_open=md["lo_open"], choices=md["choices"], default=f.default)


# The transport's own keys sit in a base of their own, listed after LinkSettings: dataclasses take
# fields from the bases in reverse order, so each table keeps its keys in the order of the TOML file
# (transport first), as schema_rows() and the settings' repr show them.


@dataclass(frozen=True)
class CanBus:
    """The [can] table's own keys: which bus, and the node ids on it."""

    interface: str = q("", "python-can interface", choices=CAN_INTERFACES, default="socketcan")
    channel: str = q(
        "", "python-can channel: can0, PCAN_USBBUS1, a serial port for slcan, a name for virtual", default="can0"
    )
    bitrate_bit_s: int = q(
        "bit/s", "CAN bit rate (ignored by virtual and socketcan)", 10_000, 1_000_000, default=1_000_000
    )
    io_node_id: int = q(
        "", "Node id of the rig I/O node (CANopen-style id = function code + node id)", 1, 127, default=1
    )
    supervisor_node_id: int = q("", "Node id of the supervisor (its heartbeat id is 0x700 + id)", 1, 127, default=127)


@register_section("can")
@dataclass(frozen=True)
class CanSettings(LinkSettings, CanBus):
    """[can]: the rig over CAN (drivers/can_backend.py)."""

    open_timeout_s: float = _worded("open_timeout_s", "How long open() waits for the I/O node's first heartbeat")
    watchdog_ms: float = _worded(
        "watchdog_ms", "I/O node de-energises the shutoff valve when valve commands stop this long"
    )


@dataclass(frozen=True)
class SerialPort:
    """The [serial] table's own keys: which port, at what rate."""

    url: str = q(
        "",
        "pyserial URL or device: /dev/ttyUSB0, /dev/pts/3, loop://, rfc2217://127.0.0.1:port",
        default="/dev/ttyUSB0",
    )
    baudrate: int = q(
        "bit/s", "Line rate, 8N1 (ignored by pseudo-terminals and loop://)", 9600, 12_000_000, default=921_600
    )


@register_section("serial")
@dataclass(frozen=True)
class SerialSettings(LinkSettings, SerialPort):
    """[serial]: the rig over a serial link (drivers/serial_backend.py)."""


def can_settings(config: RigConfig) -> CanSettings:
    """The [can] table of ``config`` (its defaults when the config was built without one)."""
    s = config.extra.get("can")
    return s if isinstance(s, CanSettings) else CanSettings()


def serial_settings(config: RigConfig) -> SerialSettings:
    """The [serial] table of ``config`` (its defaults when the config was built without one)."""
    s = config.extra.get("serial")
    return s if isinstance(s, SerialSettings) else SerialSettings()
