"""The [can] and [serial] tables: how the drivers reach the rig's I/O node.

Both tables are optional in a configuration file (every key has a default here); the
demonstrator's values are in rig/data/demonstrator.toml, the hardware set-up in docs/hardware.md.
The keys both links have (mode, timeouts, heartbeats, watchdog) are declared once, in
``LinkSettings``. :data:`CAN_INTERFACES` is the one list of python-can interfaces the rig may be
configured for, and :data:`BITRATE_RULES` says for each what becomes of ``bitrate_bit_s``.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from rig.config.schema import q
from rig.errors import ConfigError

# python-can interfaces the rig may be configured for. udp_multicast is left out on purpose: its
# traffic leaves the loopback interface on these machines.
CAN_INTERFACES: tuple[str, ...] = (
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

# What becomes of [can] bitrate_bit_s on each interface (docs/hardware.md repeats this table).
BITRATE_PASSED = "passed to python-can as bitrate=, which sets it on the adapter when the bus opens"
BITRATE_RULES: dict[str, str] = {
    "virtual": "python-can's in-process virtual bus has no bit timing",
    "socketcan": "python-can's socketcan interface cannot set it: set it with "
    "'ip link set <channel> type can bitrate <bit/s>' (root); at open the rig reads it back "
    "with 'ip -details link show' and refuses a mismatch",
    "socketcand": "python-can's socketcand interface does not pass it: configure it on the daemon's host",
    "serial": "python-can's serial interface has no bit rate: set it on the adapter",
    "slcan": "passed to python-can, which sends the adapter's S command; only the SLCAN standard rates "
    "(10k, 20k, 50k, 83.3k, 100k, 125k, 250k, 500k, 750k, 1M bit/s)",
}
# SLCAN's S0..S8 and S9 rates, as python-can's slcan interface maps them (a test holds them equal).
SLCAN_BITRATES: tuple[int, ...] = (
    10_000,
    20_000,
    50_000,
    83_300,
    100_000,
    125_000,
    250_000,
    500_000,
    750_000,
    1_000_000,
)


def bitrate_rule(interface: str) -> str:
    """What the rig does with the configured bit rate on ``interface``."""
    return BITRATE_RULES.get(interface, BITRATE_PASSED)


def bitrate_applied(interface: str) -> bool:
    """True where python-can is given the bit rate to set."""
    return interface not in ("virtual", "socketcan", "socketcand", "serial")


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

    interface: str = q(
        "", "python-can interface (docs/hardware.md; never udp_multicast)", choices=CAN_INTERFACES, default="socketcan"
    )
    channel: str = q(
        "", "python-can channel: can0, PCAN_USBBUS1, a serial port for slcan, a name for virtual", default="can0"
    )
    bitrate_bit_s: int = q(
        "bit/s",
        "CAN bit rate: passed to python-can, except virtual (none), socketcan (set with ip link, checked "
        "at open), serial and socketcand (set at the adapter); docs/hardware.md",
        10_000,
        1_000_000,
        default=1_000_000,
    )
    io_node_id: int = q(
        "", "Node id of the rig I/O node (CANopen-style id = function code + node id)", 1, 127, default=1
    )
    supervisor_node_id: int = q("", "Node id of the supervisor (its heartbeat id is 0x700 + id)", 1, 127, default=127)


@dataclass(frozen=True)
class CanSettings(LinkSettings, CanBus):
    """[can]: the rig over CAN (drivers/can_backend.py)."""

    open_timeout_s: float = _worded("open_timeout_s", "How long open() waits for the I/O node's first heartbeat")
    watchdog_ms: float = _worded(
        "watchdog_ms", "I/O node de-energises the shutoff valve when valve commands stop this long"
    )

    def __post_init__(self) -> None:
        if self.interface == "slcan" and self.bitrate_bit_s not in SLCAN_BITRATES:
            rates = ", ".join(str(r) for r in SLCAN_BITRATES)
            raise ConfigError(
                f"can.bitrate_bit_s = {self.bitrate_bit_s!r}: an slcan adapter takes only its standard rates ({rates})"
            )
        if self.io_node_id == self.supervisor_node_id:
            raise ConfigError(
                f"can.io_node_id = {self.io_node_id!r}: must differ from "
                f"supervisor_node_id = {self.supervisor_node_id!r}"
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


@dataclass(frozen=True)
class SerialSettings(LinkSettings, SerialPort):
    """[serial]: the rig over a serial link (drivers/serial_backend.py)."""
