"""The virtual rig as a server: one simulated plant reachable over CAN and serial.

``rig sim serve`` runs this in its own process: CAN through an SLCAN adapter emulation on one
pseudo-terminal, the serial protocol on another, and optionally a SocketCAN interface (vcan).
All transports drive the same plant; connect one supervisor at a time.
"""

from __future__ import annotations

from collections.abc import Iterable

import can

from drivers.can_codec import RigCodec
from drivers.settings import can_settings
from rig.config import RigConfig
from sim_backend.faults import Fault
from sim_backend.slcan_adapter import SlcanAdapter
from sim_backend.virtual_rig import CanNode, PtyPort, RigNode, SerialNode


class VirtualRigServer:
    """Start with ``start()``; ``slcan_path`` and ``serial_path`` are the ports to connect to."""

    def __init__(
        self,
        config: RigConfig,
        *,
        lockstep: bool = True,
        seed: int | None = None,
        watchdog_ms: float | None = None,
        faults: Iterable[Fault] = (),
        vcan: str | None = None,
        slcan: bool = True,
        serial: bool = True,
    ) -> None:
        can_s = can_settings(config)
        self.lockstep = lockstep
        self.node = RigNode(
            config,
            lockstep=lockstep,
            seed=seed,
            faults=faults,
            watchdog_ms=can_s.watchdog_ms if watchdog_ms is None else watchdog_ms,
        )
        self.codec = RigCodec(can_s.io_node_id, can_s.supervisor_node_id)
        self.channel = f"rig-serve-{id(self):x}"
        self._parts: list = []
        self.slcan: SlcanAdapter | None = None
        self.serial_node: SerialNode | None = None
        self.vcan = vcan
        self._want_slcan, self._want_serial = slcan, serial

    @property
    def slcan_path(self) -> str | None:
        return self.slcan.path if self.slcan else None

    @property
    def serial_path(self) -> str | None:
        return self.serial_node.port.slave_path if self.serial_node else None

    def start(self) -> None:
        try:
            if self._want_slcan:
                node = CanNode(self.node, can.Bus(interface="virtual", channel=self.channel), self.codec)
                self.slcan = SlcanAdapter(PtyPort(), can.Bus(interface="virtual", channel=self.channel))
                for part in (node, self.slcan):
                    part.start()
                    self._parts.append(part)
            if self.vcan:
                node = CanNode(self.node, can.Bus(interface="socketcan", channel=self.vcan), self.codec)
                node.start()
                self._parts.append(node)
            if self._want_serial:
                self.serial_node = SerialNode(self.node, PtyPort())
                self.serial_node.start()
                self._parts.append(self.serial_node)
        except BaseException:
            self.stop()
            raise

    def stop(self) -> None:
        while self._parts:
            self._parts.pop().stop()

    def __enter__(self) -> VirtualRigServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
