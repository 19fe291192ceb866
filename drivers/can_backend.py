"""The CAN backend: the rig protocol (drivers/rig.dbc) over any python-can interface.

Interface, channel and bit rate come from the [can] table, so socketcan, PCAN, Kvaser, Vector,
slcan or the virtual bus work by configuration. The bit rate is passed to python-can where it can
set it; a SocketCAN interface's bit rate is set outside the rig (``ip link``), so it is read back at
open and a mismatch refused (``bitrate_note`` says what was done; docs/hardware.md).

The driver turns frames into Samples and Commands into frames, checks identifiers, lengths,
checksums and counters (a bad frame is dropped and counted), and raises TransportError when the
bus reports error frames or bus-off or the port fails. It does not decide what a missing sample
means: ``read()`` returns the previous sample, same ``seq``, and the supervisor's stale-data
limit judges. The read cycle, heartbeats, arming and health are LinkBackend's
(drivers/link_backend.py); this module keeps the bus: opening it, sending and receiving frames,
and its counters.

The virtual rig on a private virtual bus channel is sim_backend's (sim_backend/virtual_backends.py).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Callable, Mapping
from itertools import count
from typing import Any

import can

from drivers.can_codec import (
    IO_MESSAGES,
    RESYNC_AFTER_S,
    CounterCheck,
    Emergency,
    Frame,
    RigCodec,
    SampleAssembler,
)
from drivers.link_backend import LinkBackend
from drivers.settings import CanSettings, bitrate_applied, bitrate_rule, can_settings
from rig.config import RigConfig
from rig.errors import BackendError, ProtocolError, TransportError

# SocketCAN error classes (linux/can/error.h), carried in an error frame's identifier.
_ERROR_CLASSES = (
    (0x040, "bus-off"),
    (0x004, "controller problem"),
    (0x008, "protocol violation"),
    (0x010, "transceiver fault"),
    (0x020, "no acknowledgement"),
    (0x080, "bus error"),
    (0x001, "transmit timeout"),
    (0x002, "arbitration lost"),
    (0x100, "controller restarted"),
)


def parse_ip_link(text: str) -> tuple[str, int | None]:
    """(link kind, bit rate) from ``ip -details -json link show DEV``: kind 'can', 'vcan', ... ('' if none)."""
    data = json.loads(text)
    link = data[0] if isinstance(data, list) and data else {}
    info = link.get("linkinfo", {}) if isinstance(link, dict) else {}
    kind = str(info.get("info_kind", ""))
    details = info.get("info_data", {}) or {}
    timing = details.get("bittiming", {}) or {}
    rate = timing.get("bitrate", details.get("bitrate"))
    return kind, int(rate) if isinstance(rate, int | float) and not isinstance(rate, bool) else None


def socketcan_bitrate(channel: str, timeout_s: float = 2.0) -> tuple[str, int | None, str]:
    """(kind, bit rate, problem) of a SocketCAN interface, read with iproute2's ``ip``; problem '' when read."""
    ip = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip") if os.path.exists(p)), None)
    if ip is None:
        return "", None, "iproute2's ip is not installed"
    try:
        done = subprocess.run(
            [ip, "-details", "-json", "link", "show", "dev", channel],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    except (OSError, subprocess.SubprocessError) as exc:
        return "", None, f"ip failed: {exc}"
    if done.returncode != 0:
        return "", None, (done.stderr.strip() or f"ip exited with {done.returncode}")
    try:
        kind, rate = parse_ip_link(done.stdout)
    except (ValueError, AttributeError, TypeError) as exc:
        return "", None, f"cannot read ip's answer: {exc}"
    return kind, rate, ""


def bitrate_verdict(interface: str, channel: str, want_bit_s: int, reading: tuple[str, int | None, str] | None) -> str:
    """What the configured bit rate comes to on ``interface``; raises TransportError for a SocketCAN
    interface ``reading`` (from :func:`socketcan_bitrate`) shows at another rate: a log must not say
    1 Mbit/s for a bus that ran at 500 kbit/s, and the I/O node would not answer anyway."""
    if bitrate_applied(interface):
        return f"{want_bit_s} bit/s passed to python-can's {interface} interface"
    if interface != "socketcan" or reading is None:
        return f"{want_bit_s} bit/s not applied: {bitrate_rule(interface)}"
    kind, rate, problem = reading
    if problem:
        return f"{want_bit_s} bit/s not checked on {channel}: {problem}"
    if kind in ("vcan", "vxcan"):
        return f"{channel} is a virtual SocketCAN interface ({kind}): it has no bit rate"
    if not kind:
        return f"{want_bit_s} bit/s not checked: {channel} is not a CAN interface (ip link shows no CAN link kind)"
    if rate is None:
        return f"{want_bit_s} bit/s not checked: {channel} ({kind}) reports no bit rate"
    if rate != want_bit_s:
        raise TransportError(
            f"CAN socketcan channel {channel!r}: runs at {rate} bit/s, configured {want_bit_s} bit/s "
            f"([can] bitrate_bit_s): set the interface (sudo ip link set {channel} down; sudo ip link set "
            f"{channel} type can bitrate {want_bit_s}; sudo ip link set {channel} up) or the configuration "
            f"(--can-bitrate {rate})"
        )
    return f"{channel} runs at {rate} bit/s (set with ip link), as configured"


def describe_error_frame(msg: can.Message) -> str:
    kinds = [name for bit, name in _ERROR_CLASSES if msg.arbitration_id & bit]
    return f"error frame ({', '.join(kinds) or 'unspecified'}, id 0x{msg.arbitration_id:03X})"


class CanBackend(LinkBackend[can.BusABC, Frame]):
    """The rig reached over CAN: real time (paced) or stepped by SYNC frames (lockstep)."""

    name = "can"
    settings: CanSettings
    codec: RigCodec

    def __init__(
        self,
        config: RigConfig,
        *,
        interface: str | None = None,
        channel: str | None = None,
        bitrate_bit_s: int | None = None,
        lockstep: bool | None = None,
        bus_options: Mapping[str, Any] | None = None,
        **_: object,
    ) -> None:
        s = can_settings(config)
        self.interface = interface or s.interface
        if self.interface == "udp_multicast":
            raise BackendError("CAN interface udp_multicast is not allowed: its traffic leaves loopback")
        self.channel = channel or s.channel
        self.bitrate_bit_s = bitrate_bit_s or s.bitrate_bit_s
        self.bus_options = dict(bus_options or {})
        self.bitrate_note = bitrate_rule(self.interface)  # what became of the configured bit rate (at open)
        self.codec = RigCodec(s.io_node_id, s.supervisor_node_id)
        self._io_ids = {self.codec.ids[n]: n for n in IO_MESSAGES}
        # Called with every frame sent or received (arbitration_id, data, rx=..., timestamp=..., ...):
        # the supervisor sets it to feed the recorder's bus capture. It must not block.
        self.frame_tap: Callable[..., None] | None = None
        super().__init__(config, s, lockstep)

    @property
    def _bus(self) -> can.BusABC | None:
        """The open python-can bus (None when closed)."""
        return self._link

    def _where(self) -> str:
        return f"CAN {self.interface} channel {self.channel!r}"

    @property
    def node_name(self) -> str:
        return f"I/O node {self.settings.io_node_id}"

    def _heartbeat_source(self) -> str:
        return f"{self.node_name} (id 0x{self.codec.ids['IO_HEARTBEAT']:03X})"

    def _reset(self) -> None:
        super()._reset()
        self._checks = CounterCheck(resync_after_s=RESYNC_AFTER_S)
        self._asm = SampleAssembler(self.codec, self.rate_Hz)
        self._errors = self._foreign = 0
        self._emcy: Emergency | None = None
        self._emcy_count = 0
        self._hb = count(1)

    # -- transport -------------------------------------------------------------------------

    def _check_bitrate(self) -> str:
        """What becomes of the configured bit rate here (a SocketCAN interface at another rate is refused)."""
        reading = socketcan_bitrate(self.channel) if self.interface == "socketcan" else None
        return bitrate_verdict(self.interface, self.channel, self.bitrate_bit_s, reading)

    def _connect(self) -> can.BusABC:
        self.bitrate_note = self._check_bitrate()
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if bitrate_applied(self.interface):
            kwargs["bitrate"] = self.bitrate_bit_s
        if self.interface == "slcan":
            kwargs["sleep_after_open"] = 0.0
        kwargs.update(self.bus_options)
        try:
            return can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise TransportError(f"{self._where()}: cannot open: {exc} (bit rate: {self.bitrate_note})") from exc

    def _disconnect(self, bus: can.BusABC, last: Frame | None) -> None:
        try:
            if last is not None:
                bus.send(self._message(last))
        except (can.CanError, OSError, ValueError):
            pass
        try:
            bus.shutdown()
        except (can.CanError, OSError):
            pass

    @staticmethod
    def _message(frame: Frame) -> can.Message:
        return can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)

    def _send(self, frame: Frame) -> None:
        bus = self._require()
        try:
            bus.send(self._message(frame), timeout=0.05)
        except (can.CanError, OSError, ValueError) as exc:
            self._errors += 1
            self._fault = f"send failed: {exc}"
            raise TransportError(f"{self._where()}: send failed: {exc}") from exc
        self._tx += 1
        tap = self.frame_tap
        if tap is not None:
            tap(frame.arbitration_id, frame.data, rx=False)

    def _heartbeat_frame(self, state: int) -> Frame:
        return self.codec.encode_heartbeat("supervisor", state, self.lockstep, next(self._hb))

    def _pump(self, timeout: float) -> None:
        """Take every frame that has arrived, waiting up to ``timeout`` for the first."""
        bus = self._require()
        try:
            msg = bus.recv(timeout)
            while msg is not None:
                self._handle(msg)
                msg = bus.recv(0.0)
        except (can.CanError, OSError, ValueError) as exc:
            self._errors += 1
            self._fault = f"receive failed: {exc}"

    def _handle(self, msg: can.Message) -> None:
        tap = self.frame_tap
        if tap is not None:
            tap(
                msg.arbitration_id,
                msg.data,
                rx=True,
                timestamp=msg.timestamp,
                extended=msg.is_extended_id,
                error=msg.is_error_frame,
                remote=msg.is_remote_frame,
            )
        if msg.is_error_frame:
            self._errors += 1
            self._fault = describe_error_frame(msg)
            return
        name = None if msg.is_extended_id or msg.is_remote_frame else self._io_ids.get(msg.arbitration_id)
        if name is None:
            self._foreign += 1
            return
        self._rx += 1
        try:
            d = self.codec.decode(Frame(msg.arbitration_id, bytes(msg.data)))
            self._checks.check(d)
            if name == "IO_HEARTBEAT":
                self._heard(self.codec.decode_heartbeat(d))
            elif name == "IO_EMCY":
                self._emcy = self.codec.decode_emcy(d)
                self._emcy_count += 1
            else:
                s = self._asm.add(d)
                if s is not None:
                    self._last = s
        except ProtocolError:
            self._bad += 1

    def _link_health(self) -> dict[str, Any]:
        details: dict[str, float] = {
            "lost": float(self._checks.lost),
            "unpaired": float(self._asm.unpaired),
            "foreign": float(self._foreign),
            "emergencies": float(self._emcy_count),
        }
        if self._node_hb is not None:
            details["node_state"] = float(self._node_hb.state)
        if self._emcy is not None:
            details["emcy_code"] = float(self._emcy.error_code)
        return {"dropped": self._bad + self._asm.unpaired, "errors": self._errors, "details": details}
