"""The CAN backend: the rig protocol (drivers/rig.dbc) over any python-can interface.

Interface, channel and bit rate come from the [can] table, so socketcan, PCAN, Kvaser, Vector,
slcan or the virtual bus work by configuration. The driver turns frames into Samples and
Commands into frames, checks identifiers, lengths, checksums and counters (a bad frame is
dropped and counted), and raises TransportError when the bus reports error frames or bus-off
or the port fails. It does not decide what a missing sample means: ``read()`` returns the
previous sample, same ``seq``, and the supervisor's stale-data limit judges.

``virtual_rig_backend`` starts the virtual rig (drivers/virtual_rig.py) on a private virtual bus
channel and returns a CanBackend connected to it.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Mapping
from itertools import count
from typing import Any

import can

from drivers.can_codec import (
    IO_MESSAGES,
    CounterCheck,
    Emergency,
    Frame,
    Heartbeat,
    RigCodec,
    SampleAssembler,
)
from drivers.settings import CanSettings
from drivers.virtual_rig import RESYNC_AFTER_S, CanNode, RigNode
from rig.backend import Backend, BackendHealth, Command, Sample
from rig.config import RigConfig
from rig.errors import BackendError, ProtocolError, TransportError
from sim_backend.faults import Fault

# SocketCAN error classes (linux/can/error.h), carried in an error frame's identifier.
_ERROR_CLASSES = ((0x040, "bus-off"), (0x004, "controller problem"), (0x008, "protocol violation"),
                  (0x010, "transceiver fault"), (0x020, "no acknowledgement"), (0x080, "bus error"),
                  (0x001, "transmit timeout"), (0x002, "arbitration lost"), (0x100, "controller restarted"))


def describe_error_frame(msg: can.Message) -> str:
    kinds = [name for bit, name in _ERROR_CLASSES if msg.arbitration_id & bit]
    return f"error frame ({', '.join(kinds) or 'unspecified'}, id 0x{msg.arbitration_id:03X})"


def can_settings(config: RigConfig) -> CanSettings:
    s = config.extra.get("can")
    return s if isinstance(s, CanSettings) else CanSettings()


class CanBackend(Backend):
    """The rig reached over CAN: real time (paced) or stepped by SYNC frames (lockstep)."""

    name = "can"

    def __init__(self, config: RigConfig, *, interface: str | None = None, channel: str | None = None,
                 bitrate_bit_s: int | None = None, lockstep: bool | None = None,
                 bus_options: Mapping[str, Any] | None = None, **_: object) -> None:
        s = can_settings(config)
        self.settings = s
        self.interface = interface or s.interface
        if self.interface == "udp_multicast":
            raise BackendError("CAN interface udp_multicast is not allowed: its traffic leaves loopback")
        self.channel = channel or s.channel
        self.bitrate_bit_s = bitrate_bit_s or s.bitrate_bit_s
        self.lockstep = s.lockstep if lockstep is None else bool(lockstep)
        self.paced = not self.lockstep
        self.rate_Hz = float(config.control.rate_Hz)
        self.bus_options = dict(bus_options or {})
        self.codec = RigCodec(s.io_node_id, s.supervisor_node_id)
        self._bus: can.BusABC | None = None
        self._io_ids = {self.codec.ids[n]: n for n in IO_MESSAGES}
        self._reset()

    def _where(self) -> str:
        return f"CAN {self.interface} channel {self.channel!r}"

    def _reset(self) -> None:
        self._checks = CounterCheck(resync_after_s=RESYNC_AFTER_S)
        self._asm = SampleAssembler(self.codec, self.rate_Hz)
        self._last: Sample | None = None
        self._returned_seq: int | None = None
        self._rx = self._tx = self._bad = self._errors = self._foreign = 0
        self._fault: str | None = None
        self._node_hb: Heartbeat | None = None
        self._node_hb_s = -1e9
        self._emcy: Emergency | None = None
        self._emcy_count = 0
        self._armed = False
        self._last_cmd = Command(seq=0, valve_command=0.0, solenoid_energise=False, position_setpoint_m=0.0)
        self._sync = count(1)
        self._hb = count(1)
        self._cmd = count(1)
        self._next_hb_s = 0.0

    # -- link ------------------------------------------------------------------------------

    def open(self) -> None:
        if self._bus is not None:
            return
        self._reset()
        kwargs: dict[str, Any] = {"interface": self.interface, "channel": self.channel}
        if self.interface not in ("virtual", "socketcan"):
            kwargs["bitrate"] = self.bitrate_bit_s
        if self.interface == "slcan":
            kwargs["sleep_after_open"] = 0.0
        kwargs.update(self.bus_options)
        try:
            self._bus = can.Bus(**kwargs)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise TransportError(f"{self._where()}: cannot open: {exc}") from exc
        deadline = time.monotonic() + self.settings.open_timeout_s
        while self._node_hb is None and self._fault is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._pump(min(left, 0.05))
        if self._node_hb is None:
            why = self._fault or (f"no heartbeat from I/O node {self.settings.io_node_id} (id "
                                  f"0x{self.codec.ids['IO_HEARTBEAT']:03X}) within {self.settings.open_timeout_s} s")
            self.close()
            raise TransportError(f"{self._where()}: {why}")
        if self._node_hb.lockstep != self.lockstep:
            self.close()
            mode = {True: "lockstep", False: "real time"}
            raise BackendError(f"{self._where()}: the I/O node runs in {mode[self._node_hb.lockstep]}, "
                               f"this backend in {mode[self.lockstep]}")
        self._send_heartbeat()

    def close(self) -> None:
        bus, self._bus = self._bus, None
        if bus is None:
            return
        self._armed = False
        try:
            bus.send(self._message(self._command_frame(self._safe_command(), False)))
        except (can.CanError, OSError, ValueError):
            pass
        try:
            bus.shutdown()
        except (can.CanError, OSError):
            pass

    def _require(self) -> can.BusABC:
        if self._bus is None:
            raise BackendError(f"{self._where()}: not open (call open() first)")
        return self._bus

    def _command_frame(self, command: Command, enable: bool) -> Frame:
        """SV_COMMAND; its sequence counts command frames sent (arm and disarm send one too)."""
        c = command
        return self.codec.encode_command(Command(next(self._cmd), c.valve_command, c.solenoid_energise,
                                                 c.position_setpoint_m), enable)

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

    def _send_heartbeat(self) -> None:
        state = 5 if self._armed else 4
        self._send(self.codec.encode_heartbeat("supervisor", state, self.lockstep, next(self._hb)))
        self._next_hb_s = time.monotonic() + self.settings.heartbeat_period_s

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
                self._node_hb = self.codec.decode_heartbeat(d)
                self._node_hb_s = time.monotonic()
            elif name == "IO_EMCY":
                self._emcy = self.codec.decode_emcy(d)
                self._emcy_count += 1
            else:
                s = self._asm.add(d)
                if s is not None:
                    self._last = s
        except ProtocolError:
            self._bad += 1

    # -- the cycle -------------------------------------------------------------------------

    def read(self) -> Sample:
        """Real time: the newest sample, waiting up to read_timeout_s for one not yet returned.
        Lockstep: send SYNC and wait up to sync_timeout_s for the sample that answers it (answers
        to earlier SYNCs that came late are taken first, so they are never mistaken for it).
        If none comes, the previous sample again, with its old seq."""
        self._require()
        if self._fault is None:
            if self.lockstep:
                self._pump(0.0)
                seen = self._last.seq if self._last is not None else None
                self._send(self.codec.encode_sync(next(self._sync)))
                wait = self.settings.sync_timeout_s
            else:
                seen = self._returned_seq
                wait = self.settings.sync_timeout_s if self._last is None else self.settings.read_timeout_s
            deadline = time.monotonic() + wait
            self._pump(0.0)
            while self._fault is None and (self._last is None or self._last.seq == seen):
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._pump(left)
        if self._fault is not None:
            raise TransportError(f"{self._where()}: {self._fault}")
        if self._last is None:
            raise TransportError(f"{self._where()}: no sample from I/O node {self.settings.io_node_id}")
        self._returned_seq = self._last.seq
        return self._last

    def write(self, command: Command) -> None:
        self._require()
        self._last_cmd = command
        self._send(self._command_frame(command, self._armed))
        if time.monotonic() >= self._next_hb_s:
            self._send_heartbeat()

    def _safe_command(self) -> Command:
        c = self._last_cmd
        return Command(seq=c.seq, valve_command=0.0, solenoid_energise=False, position_setpoint_m=c.position_setpoint_m)

    def arm(self) -> None:
        self._require()
        self._armed = True
        self._send(self._command_frame(self._last_cmd, True))

    def disarm(self) -> None:
        self._armed = False
        if self._bus is not None:
            self._send(self._command_frame(self._safe_command(), False))

    def health(self) -> BackendHealth:
        if self._bus is not None and self._fault is None:
            self._pump(0.0)
        now = time.monotonic()
        if self._bus is None:
            ok, message = False, "closed"
        elif self._fault is not None:
            ok, message = False, self._fault
        elif now - self._node_hb_s > self.settings.heartbeat_timeout_s:
            ok, message = False, f"no heartbeat from I/O node for {now - self._node_hb_s:.3g} s"
        else:
            ok, message = True, ""
        details: dict[str, float] = {"lost": float(self._checks.lost), "unpaired": float(self._asm.unpaired),
                                     "foreign": float(self._foreign), "emergencies": float(self._emcy_count)}
        if self._node_hb is not None:
            details["node_state"] = float(self._node_hb.state)
        if self._emcy is not None:
            details["emcy_code"] = float(self._emcy.error_code)
        return BackendHealth(ok=ok, message=message, frames_rx=self._rx, frames_tx=self._tx,
                             dropped=self._bad + self._asm.unpaired, errors=self._errors, details=details)


class VirtualRigCanBackend(CanBackend):
    """A CanBackend wired to an in-process virtual rig on a private python-can virtual channel."""

    name = "can-virtual"

    def __init__(self, config: RigConfig, *, lockstep: bool = True, channel: str | None = None,
                 seed: int | None = None, faults: Iterable[Fault] = (), watchdog_ms: float | None = None,
                 **options: Any) -> None:
        channel = channel or f"rig-virtual-{os.getpid()}-{id(self):x}"
        super().__init__(config, interface="virtual", channel=channel, lockstep=lockstep, **options)
        self.node = RigNode(config, lockstep=self.lockstep, seed=seed, faults=faults,
                            watchdog_ms=self.settings.watchdog_ms if watchdog_ms is None else watchdog_ms)
        self._node_thread: CanNode | None = None

    def open(self) -> None:
        if self._bus is not None:
            return
        node_bus = can.Bus(interface="virtual", channel=self.channel)
        self._node_thread = CanNode(self.node, node_bus, RigCodec(self.settings.io_node_id,
                                                                  self.settings.supervisor_node_id))
        self._node_thread.start()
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
            time.sleep(0.002)           # let the node take the disarm frame before it stops
            self._stop_node()

    def inject(self, fault: Fault) -> None:
        self.node.rig.faults.append(fault)


def virtual_rig_backend(config: RigConfig, **options: Any) -> CanBackend:
    """A CanBackend connected to a fresh in-process virtual rig (lockstep unless lockstep=False)."""
    return VirtualRigCanBackend(config, **options)
