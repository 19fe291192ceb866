"""The virtual rig at the far end of the real drivers' links, in this process.

``can-virtual``: a :class:`~drivers.can_backend.CanBackend` on a private python-can virtual channel whose
other end is the simulated I/O node (sim_backend/virtual_rig.py); ``serial-virtual``: a
:class:`~drivers.serial_backend.SerialBackend` on a pseudo-terminal whose master side is that node. The
node is started on open() and stopped on close(), so a test or a rehearsal exercises the real codecs,
framing, counters and timeouts without hardware. Faults are injected into the node's plant.
"""

from __future__ import annotations

import os
import time
from abc import abstractmethod
from collections.abc import Iterable, Mapping
from typing import Any, Protocol, TypeVar

import can

from drivers.can_backend import CanBackend
from drivers.can_codec import RigCodec
from drivers.link_backend import LinkBackend
from drivers.serial_backend import SerialBackend
from rig.config import RigConfig
from sim_backend.faults import Fault
from sim_backend.virtual_rig import CanNode, PtyPort, RigNode, SerialNode

L = TypeVar("L")
F = TypeVar("F")


class NodeThread(Protocol):
    """The virtual rig serving its end of a link (sim_backend/virtual_rig.py: CanNode, SerialNode)."""

    def start(self) -> None: ...

    def stop(self) -> None: ...


class InProcessNode(LinkBackend[L, F]):
    """A LinkBackend whose node is a virtual rig in this process, started on open() and stopped
    on close(). Mix in before the transport: ``class X(InProcessNode, CanBackend)``."""

    def _attach_node(
        self, config: RigConfig, *, seed: int | None, faults: Iterable[Fault], watchdog_ms: float | None
    ) -> None:
        """Create the virtual rig; call at the end of ``__init__``."""
        self.node = RigNode(
            config,
            lockstep=self.lockstep,
            seed=seed,
            faults=faults,
            watchdog_ms=self.settings.watchdog_ms if watchdog_ms is None else watchdog_ms,
        )
        self._node_thread: NodeThread | None = None

    @abstractmethod
    def _start_node(self) -> NodeThread:
        """Put the node on its end of a fresh link (so that ``_connect`` finds it) and start it."""

    def open(self) -> None:
        if self._link is not None:
            return
        self._node_thread = self._start_node()
        try:
            super().open()
        except BaseException:
            self._stop_node()
            raise

    def _stop_node(self) -> None:
        if self._node_thread is not None:
            self._node_thread.stop()
            self._node_thread = None

    def close(self) -> None:
        super().close()
        if self._node_thread is not None:
            time.sleep(0.002)  # let the node take the disarm frame before it stops
            self._stop_node()

    def inject(self, fault: Fault | Mapping[str, Any]) -> None:
        self.node.rig.inject(fault)


class VirtualRigCanBackend(InProcessNode, CanBackend):
    """A CanBackend wired to an in-process virtual rig on a private python-can virtual channel."""

    name = "can-virtual"

    def __init__(
        self,
        config: RigConfig,
        *,
        lockstep: bool = True,
        channel: str | None = None,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
        watchdog_ms: float | None = None,
        **options: Any,
    ) -> None:
        channel = channel or f"rig-virtual-{os.getpid()}-{id(self):x}"
        super().__init__(config, interface="virtual", channel=channel, lockstep=lockstep, **options)
        self._attach_node(config, seed=seed, faults=faults, watchdog_ms=watchdog_ms)

    def _start_node(self) -> CanNode:
        node_bus = can.Bus(interface="virtual", channel=self.channel)
        thread = CanNode(self.node, node_bus, RigCodec(self.settings.io_node_id, self.settings.supervisor_node_id))
        thread.start()
        return thread


def virtual_rig_backend(config: RigConfig, **options: Any) -> CanBackend:
    """A CanBackend connected to a fresh in-process virtual rig (lockstep unless lockstep=False)."""
    return VirtualRigCanBackend(config, **options)


class VirtualSerialBackend(InProcessNode, SerialBackend):
    """A SerialBackend on a pseudo-terminal whose master side is the virtual rig, in this process."""

    name = "serial-virtual"

    def __init__(
        self,
        config: RigConfig,
        *,
        lockstep: bool = True,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
        watchdog_ms: float | None = None,
        **options: Any,
    ) -> None:
        super().__init__(config, url="<pty>", lockstep=lockstep, **options)
        self._attach_node(config, seed=seed, faults=faults, watchdog_ms=watchdog_ms)

    def _start_node(self) -> SerialNode:
        pty = PtyPort()
        self.url = pty.slave_path
        thread = SerialNode(self.node, pty)
        thread.start()
        return thread


def virtual_serial_backend(config: RigConfig, **options: Any) -> SerialBackend:
    """A SerialBackend connected over a pseudo-terminal to a fresh in-process virtual rig."""
    return VirtualSerialBackend(config, **options)
