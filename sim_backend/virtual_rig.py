"""The virtual rig: the simulated demonstrator behind the rig's CAN and serial protocols.

:class:`RigNode` is the I/O node's behaviour around the plant (sim_backend's SimulatedRig):
commands take effect at the next control period, outputs follow the Enable bit, and if valve
commands stop for ``watchdog_ms`` the node de-energises the shutoff valve by itself. It runs in
lockstep (one period per SYNC frame, as CANopen's synchronous PDOs) or in real time (its own
1 kHz clock). :class:`CanNode` puts it on a python-can bus, :class:`SerialNode` on a byte port
(the master side of a pseudo-terminal). Each transport runs on its own thread.
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass

import can

from drivers.can_codec import (
    EMCY_COMMAND_TIMEOUT,
    EMCY_NO_ERROR,
    EMCY_PROTOCOL_ERROR,
    EMCY_SENSOR_FAULT,
    RESYNC_AFTER_S,
    STATE_OPERATIONAL,
    STATE_STOPPED,
    CounterCheck,
    Emergency,
    Frame,
    RigCodec,
)
from drivers.serial_framing import FrameDecoder
from drivers.serial_messages import (
    TYPE_COMMAND,
    TYPE_HEARTBEAT,
    TYPE_SYNC,
    SerialCodec,
    SerialError,
)
from rig.backend import STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Command, Sample
from rig.config import RigConfig
from rig.errors import ProtocolError
from sim_backend.faults import Fault
from sim_backend.simulated_rig import SimulatedRig

HEARTBEAT_PERIOD_S = 0.1


@dataclass(frozen=True, slots=True)
class NodeEvent:
    """A fault the node reports (IO_EMCY / serial ERROR): code 0 when faults cleared."""

    error_code: int
    bad_frames: int


class RigNode:
    """The I/O node around the simulated plant, independent of the transport (thread-safe)."""

    def __init__(
        self,
        config: RigConfig,
        *,
        lockstep: bool,
        watchdog_ms: float,
        seed: int | None = None,
        faults: Iterable[Fault] = (),
    ) -> None:
        self.rate_Hz = float(config.control.rate_Hz)
        self.period_s = 1.0 / self.rate_Hz
        self.lockstep = lockstep
        periods = max(1, math.ceil(watchdog_ms * 1e-3 * self.rate_Hz - 1e-9))
        self.rig = SimulatedRig(config, seed=seed, faults=faults, watchdog_periods=periods)
        self._lock = threading.Lock()
        self._pending: Command | None = None
        self._started = False
        self._status = 0
        self.bad_frames = 0
        self.commands = 0
        self.periods = 0
        # Set to a list to record, per period, ns from sending the sample to the next command
        # arriving (bench/transport.py); None costs nothing.
        self.sample_to_command_ns: list[int] | None = None
        self._sample_ns: int | None = None

    @property
    def armed(self) -> bool:
        return self.rig.outputs_enabled

    def on_command(self, command: Command, enable: bool) -> None:
        """A valid command frame arrived: outputs follow Enable now, the command at the next period."""
        with self._lock:
            self.rig.outputs_enabled = enable
            self._pending = command
            self.commands += 1
            if self.sample_to_command_ns is not None and self._sample_ns is not None:
                self.sample_to_command_ns.append(time.perf_counter_ns() - self._sample_ns)
                self._sample_ns = None

    def on_bad_frame(self) -> NodeEvent:
        with self._lock:
            self.bad_frames += 1
            return NodeEvent(EMCY_PROTOCOL_ERROR, self.bad_frames)

    def period(self) -> tuple[Sample | None, list[NodeEvent]]:
        """One control period: apply the latest command (None if none came), step, sample.

        The first call reports the present sample without stepping. Returns (sample or None when
        no fresh sample exists, as in a communication loss, events).
        """
        with self._lock:
            if not self._started:
                self._started = True
                s = self.rig.sample
            else:
                cmd, self._pending = self._pending, None
                before = self.rig.sample.seq
                s = self.rig.step(cmd)
                self.periods += 1
                if s.seq == before:
                    return None, []
            events = []
            faults = s.status & (STATUS_WATCHDOG | STATUS_SENSOR_FAULT)
            if faults != self._status:
                raised = faults & ~self._status
                code = (
                    EMCY_COMMAND_TIMEOUT
                    if raised & STATUS_WATCHDOG
                    else EMCY_SENSOR_FAULT
                    if raised & STATUS_SENSOR_FAULT
                    else EMCY_NO_ERROR
                )
                if code != EMCY_NO_ERROR or faults == 0:
                    events.append(NodeEvent(code, self.bad_frames))
                self._status = faults
            if self.sample_to_command_ns is not None:
                self._sample_ns = time.perf_counter_ns()
            return s, events


class _NodeThread(ABC):
    """Shared clockwork of the transports: real-time ticks, heartbeats, start and stop."""

    def __init__(self, node: RigNode, heartbeat_period_s: float = HEARTBEAT_PERIOD_S) -> None:
        self.node = node
        self.heartbeat_period_s = heartbeat_period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: BaseException | None = None

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._close()

    def _run(self) -> None:
        period = self.node.period_s
        next_tick = time.monotonic() + period
        next_hb = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    self._heartbeat()
                    next_hb = now + self.heartbeat_period_s
                if not self.node.lockstep and now >= next_tick:
                    self._tick()
                    next_tick += period
                    if now - next_tick > 20 * period:  # fell far behind: do not try to catch up
                        next_tick = now + period
                    continue
                wake = next_hb if self.node.lockstep else min(next_hb, next_tick)
                self._receive(max(0.0, min(wake - time.monotonic(), 0.05)))
        except BaseException as exc:  # noqa: BLE001 - kept for the owner to see; the thread must end
            self.error = exc

    def _tick(self) -> None:
        sample, events = self.node.period()
        if sample is not None:
            self._send_sample(sample)
        for e in events:
            self._send_event(e)

    def _state(self) -> int:
        return STATE_OPERATIONAL if self.node.armed else STATE_STOPPED

    # transport hooks
    @abstractmethod
    def _receive(self, timeout: float) -> None:
        """Take what the transport received, waiting up to timeout seconds."""

    @abstractmethod
    def _send_sample(self, sample: Sample) -> None:
        """Send one period's sample."""

    @abstractmethod
    def _send_event(self, event: NodeEvent) -> None:
        """Report a fault (or its clearing)."""

    @abstractmethod
    def _heartbeat(self) -> None:
        """Send the node's heartbeat."""

    def _close(self) -> None:  # noqa: B027 - optional hook: most transports close nothing more
        """Release the transport (optional)."""


class CanNode(_NodeThread):
    """The I/O node on a python-can bus: answers SYNC, takes SV_COMMAND, sends heartbeats."""

    def __init__(
        self,
        node: RigNode,
        bus: can.BusABC,
        codec: RigCodec | None = None,
        *,
        heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
        own_bus: bool = True,
    ) -> None:
        super().__init__(node, heartbeat_period_s)
        self.bus = bus
        self.codec = codec or RigCodec()
        self.own_bus = own_bus
        self._checks = CounterCheck(resync_after_s=RESYNC_AFTER_S)
        self._counters = {"IO_HEARTBEAT": 0, "IO_EMCY": 0}
        self._cmd_id = self.codec.ids["SV_COMMAND"]
        self._sync_id = self.codec.ids["SYNC"]

    def _send(self, frame: Frame) -> None:
        self.bus.send(can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False))

    def _receive(self, timeout: float) -> None:
        msg = self.bus.recv(timeout)
        while msg is not None:
            self._handle(msg)
            msg = self.bus.recv(0.0)

    def _handle(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        arb = msg.arbitration_id
        if arb != self._cmd_id and arb != self._sync_id:
            return  # heartbeats and other nodes' traffic
        try:
            d = self.codec.decode(Frame(arb, bytes(msg.data)))
            self._checks.check(d)
            if arb == self._sync_id:
                if self.node.lockstep:
                    self._tick()
                return
            cmd, enable = self.codec.decode_command(d)
        except ProtocolError:
            self._send_event(self.node.on_bad_frame())
            return
        self.node.on_command(cmd, enable)

    def _send_sample(self, sample: Sample) -> None:
        for f in self.codec.encode_sample(sample):
            self._send(f)

    def _send_event(self, event: NodeEvent) -> None:
        self._counters["IO_EMCY"] += 1
        self._send(
            self.codec.encode_emcy(
                Emergency(event.error_code, 1 if event.error_code else 0, event.bad_frames, 0),
                self._counters["IO_EMCY"],
            )
        )

    def _heartbeat(self) -> None:
        self._counters["IO_HEARTBEAT"] += 1
        self._send(self.codec.encode_heartbeat("io", self._state(), self.node.lockstep, self._counters["IO_HEARTBEAT"]))

    def _close(self) -> None:
        if self.own_bus:
            self.bus.shutdown()


class PtyPort:
    """The master side of a pseudo-terminal: the far end opens ``slave_path`` as a serial port.

    Writes never block: with nobody reading, bytes that do not fit are dropped, as a UART drops
    them when its far end is gone.
    """

    def __init__(self) -> None:
        import tty

        self.master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)  # no CR/NL translation, no echo, before anyone opens it
        os.set_blocking(self.master_fd, False)
        self.slave_path = os.ttyname(self._slave_fd)
        self.dropped_bytes = 0

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.master_fd], [], [], timeout)
        if not r:
            return b""
        try:
            return os.read(self.master_fd, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:  # EIO: no one has the slave open
            time.sleep(min(timeout, 0.01))
            return b""

    def write(self, data: bytes) -> None:
        try:
            n = os.write(self.master_fd, data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError:
            n = 0
        if n < len(data):
            self.dropped_bytes += len(data) - n

    def close(self) -> None:
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


class SerialNode(_NodeThread):
    """The node on a serial byte port: SAMPLE/COMMAND/SYNC/HEARTBEAT/ERROR frames."""

    def __init__(
        self,
        node: RigNode,
        port: PtyPort,
        codec: SerialCodec | None = None,
        *,
        heartbeat_period_s: float = HEARTBEAT_PERIOD_S,
        own_port: bool = True,
    ) -> None:
        super().__init__(node, heartbeat_period_s)
        self.port = port
        self.codec = codec or SerialCodec()
        self.decoder = FrameDecoder()
        self.own_port = own_port

    def _receive(self, timeout: float) -> None:
        data = self.port.read(timeout)
        if not data:
            return
        bad_before = self.decoder.bad_frames
        for f in self.decoder.feed(data):
            try:
                if f.type == TYPE_SYNC:
                    self.codec.decode_sync(f)
                    if self.node.lockstep:
                        self._tick()
                elif f.type == TYPE_COMMAND:
                    self.node.on_command(*self.codec.decode_command(f))
                elif f.type == TYPE_HEARTBEAT:
                    self.codec.decode_heartbeat(f)
                else:
                    raise ProtocolError(f"serial frame type {f.type}: not for the node")
            except ProtocolError:
                self._send_event(self.node.on_bad_frame())
        for _ in range(self.decoder.bad_frames - bad_before):
            self._send_event(self.node.on_bad_frame())

    def _send_sample(self, sample: Sample) -> None:
        self.port.write(self.codec.encode_sample(sample))

    def _send_event(self, event: NodeEvent) -> None:
        self.port.write(self.codec.encode_error(SerialError(event.error_code, event.bad_frames, 0)))

    def _heartbeat(self) -> None:
        self.port.write(self.codec.encode_heartbeat(self._state(), self.node.lockstep))

    def _close(self) -> None:
        if self.own_port:
            self.port.close()
