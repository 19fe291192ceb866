"""The CAN backend: the rig protocol (drivers/rig.dbc) over any python-can interface.

Interface, channel and bit rate come from the [can] table, so socketcan, PCAN, Kvaser, Vector,
slcan or the virtual bus work by configuration. The driver turns frames into Samples and
Commands into frames, checks identifiers, lengths, checksums and counters (a bad frame is
dropped and counted), and raises TransportError when the bus reports error frames or bus-off
or the port fails. It does not decide what a missing sample means: ``read()`` returns the
previous sample, same ``seq``, and the supervisor's stale-data limit judges. The read cycle,
heartbeats, arming and health are LinkBackend's (drivers/link_backend.py); this module keeps the
bus: opening it, sending and receiving frames, and its counters.

The virtual rig on a private virtual bus channel is sim_backend's (sim_backend/virtual_backends.py).
"""

from __future__ import annotations

from collections.abc import Mapping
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
from drivers.settings import CanSettings, can_settings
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


def describe_error_frame(msg: can.Message) -> str:
    kinds = [name for bit, name in _ERROR_CLASSES if msg.arbitration_id & bit]
    return f"error frame ({', '.join(kinds) or 'unspecified'}, id 0x{msg.arbitration_id:03X})"


class CanBackend(LinkBackend[can.BusABC, Frame]):
    """The rig reached over CAN: real time (paced) or stepped by SYNC frames (lockstep)."""

    name = "can"
    settings: CanSettings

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
        self.codec = RigCodec(s.io_node_id, s.supervisor_node_id)
        self._io_ids = {self.codec.ids[n]: n for n in IO_MESSAGES}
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

    def _connect(self) -> can.BusABC:
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface not in ("virtual", "socketcan"):
            kwargs["bitrate"] = self.bitrate_bit_s
        if self.interface == "slcan":
            kwargs["sleep_after_open"] = 0.0
        kwargs.update(self.bus_options)
        try:
            return can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise TransportError(f"{self._where()}: cannot open: {exc}") from exc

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
