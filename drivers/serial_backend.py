"""The serial backend: the rig's serial protocol (docs/protocol.md) through pyserial.

The port is opened with ``serial.serial_for_url`` from the [serial] table, so a device path, a
pseudo-terminal or ``loop://`` all work. Frames are checked by the streaming decoder (garbage is
skipped and counted as resynchronisations, damaged frames as drops); a sample whose sequence
does not move forward is dropped too. A port that does not exist or disappears raises
TransportError naming it. ``virtual_serial_backend`` puts the virtual rig on a pseudo-terminal in
this process and returns a SerialBackend opened on it.
"""

from __future__ import annotations

import select
import time
from collections.abc import Iterable
from itertools import count
from typing import Any

import serial

from drivers.serial_framing import FrameDecoder
from drivers.serial_messages import (
    TYPE_ERROR,
    TYPE_HEARTBEAT,
    TYPE_SAMPLE,
    SerialCodec,
    SerialError,
    SerialHeartbeat,
)
from drivers.settings import SerialSettings
from drivers.virtual_rig import PtyPort, RigNode, SerialNode
from rig.backend import Backend, BackendHealth, Command, Sample
from rig.config import RigConfig
from rig.errors import BackendError, ProtocolError, TransportError
from sim_backend.faults import Fault


def serial_settings(config: RigConfig) -> SerialSettings:
    s = config.extra.get("serial")
    return s if isinstance(s, SerialSettings) else SerialSettings()


class SerialBackend(Backend):
    """The rig reached over a serial link: real time (paced) or stepped by SYNC frames (lockstep)."""

    name = "serial"

    def __init__(self, config: RigConfig, *, url: str | None = None, baudrate: int | None = None,
                 lockstep: bool | None = None, **_: object) -> None:
        s = serial_settings(config)
        self.settings = s
        self.url = url or s.url
        self.baudrate = baudrate or s.baudrate
        self.lockstep = s.lockstep if lockstep is None else bool(lockstep)
        self.paced = not self.lockstep
        self.rate_Hz = float(config.control.rate_Hz)
        self.codec = SerialCodec()
        self._port: Any = None
        self._fd: int | None = None
        self._reset()

    def _where(self) -> str:
        return f"serial port {self.url!r}"

    def _reset(self) -> None:
        self.decoder = FrameDecoder()
        self._last: Sample | None = None
        self._returned_seq: int | None = None
        self._rx = self._tx = self._bad = 0
        self._fault: str | None = None
        self._node_hb: SerialHeartbeat | None = None
        self._node_hb_s = -1e9
        self._error: SerialError | None = None
        self._errors_rx = 0
        self._armed = False
        self._last_cmd = Command(seq=0, valve_command=0.0, solenoid_energise=False, position_setpoint_m=0.0)
        self._cmd = count(1)
        self._sync = count(1)
        self._next_hb_s = 0.0

    # -- link ------------------------------------------------------------------------------

    def open(self) -> None:
        if self._port is not None:
            return
        self._reset()
        try:
            self._port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0, write_timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self._where()}: cannot open: {exc}") from exc
        try:
            self._fd = self._port.fileno()
        except (AttributeError, OSError, serial.SerialException):
            self._fd = None
        deadline = time.monotonic() + self.settings.open_timeout_s
        while self._node_hb is None and self._fault is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._pump(min(left, 0.05))
        if self._node_hb is None:
            why = self._fault or f"no heartbeat from the node within {self.settings.open_timeout_s} s"
            self.close()
            raise TransportError(f"{self._where()}: {why}")
        if self._node_hb.lockstep != self.lockstep:
            self.close()
            mode = {True: "lockstep", False: "real time"}
            raise BackendError(f"{self._where()}: the node runs in {mode[self._node_hb.lockstep]}, "
                               f"this backend in {mode[self.lockstep]}")
        self._send_heartbeat()

    def close(self) -> None:
        port, self._port = self._port, None
        if port is None:
            return
        self._armed = False
        try:
            port.write(self._command_bytes(self._safe_command(), False))
            port.flush()
        except (serial.SerialException, OSError, ValueError):
            pass
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass

    def _require(self) -> Any:
        if self._port is None:
            raise BackendError(f"{self._where()}: not open (call open() first)")
        return self._port

    def _write(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            self._fault = f"write failed: {exc}"
            raise TransportError(f"{self._where()}: write failed: {exc}") from exc
        self._tx += 1

    def _command_bytes(self, command: Command, enable: bool) -> bytes:
        """COMMAND frame; its sequence counts command frames sent (arm and disarm send one too)."""
        c = command
        return self.codec.encode_command(Command(next(self._cmd), c.valve_command, c.solenoid_energise,
                                                 c.position_setpoint_m), enable)

    def _send_heartbeat(self) -> None:
        self._write(self.codec.encode_heartbeat(5 if self._armed else 4, self.lockstep))
        self._next_hb_s = time.monotonic() + self.settings.heartbeat_period_s

    def _wait_readable(self, timeout: float) -> None:
        port = self._port
        if timeout <= 0:
            return
        if self._fd is not None:
            select.select([self._fd], [], [], timeout)
            return
        deadline = time.monotonic() + timeout        # loop:// and other ports without a descriptor
        while port.in_waiting == 0 and time.monotonic() < deadline:
            time.sleep(0.0002)

    def _pump(self, timeout: float) -> None:
        """Take every byte that has arrived, waiting up to ``timeout`` for the first."""
        port = self._require()
        if not port.is_open:
            self._fault = "the port was closed under the backend"
            return
        try:
            if port.in_waiting == 0:
                self._wait_readable(timeout)
            n = port.in_waiting
            data = port.read(n) if n else b""
        except (serial.SerialException, OSError, TypeError, ValueError) as exc:   # TypeError: fd gone
            self._fault = f"read failed: {exc}"
            return
        if not data:
            return
        for f in self.decoder.feed(data):
            self._rx += 1
            try:
                if f.type == TYPE_SAMPLE:
                    s = self.codec.decode_sample(f, self.rate_Hz)
                    if self._last is not None and s.seq <= self._last.seq:
                        raise ProtocolError(f"sample seq {s.seq} after {self._last.seq}: not forward")
                    self._last = s
                elif f.type == TYPE_HEARTBEAT:
                    self._node_hb = self.codec.decode_heartbeat(f)
                    self._node_hb_s = time.monotonic()
                elif f.type == TYPE_ERROR:
                    self._error = self.codec.decode_error(f)
                    self._errors_rx += 1
                else:
                    raise ProtocolError(f"serial frame type {f.type}: not from the node")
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
                self._write(self.codec.encode_sync(next(self._sync)))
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
            raise TransportError(f"{self._where()}: no sample from the node")
        self._returned_seq = self._last.seq
        return self._last

    def write(self, command: Command) -> None:
        self._require()
        self._last_cmd = command
        self._write(self._command_bytes(command, self._armed))
        if time.monotonic() >= self._next_hb_s:
            self._send_heartbeat()

    def _safe_command(self) -> Command:
        c = self._last_cmd
        return Command(seq=c.seq, valve_command=0.0, solenoid_energise=False, position_setpoint_m=c.position_setpoint_m)

    def arm(self) -> None:
        self._require()
        self._armed = True
        self._write(self._command_bytes(self._last_cmd, True))

    def disarm(self) -> None:
        self._armed = False
        if self._port is not None:
            self._write(self._command_bytes(self._safe_command(), False))

    def health(self) -> BackendHealth:
        if self._port is not None and self._fault is None:
            self._pump(0.0)
        now = time.monotonic()
        if self._port is None:
            ok, message = False, "closed"
        elif self._fault is not None:
            ok, message = False, self._fault
        elif now - self._node_hb_s > self.settings.heartbeat_timeout_s:
            ok, message = False, f"no heartbeat from the node for {now - self._node_hb_s:.3g} s"
        else:
            ok, message = True, ""
        details: dict[str, float] = {"bad_frames": float(self.decoder.bad_frames),
                                     "discarded_bytes": float(self.decoder.discarded_bytes),
                                     "node_errors": float(self._errors_rx)}
        if self._error is not None:
            details["error_code"] = float(self._error.error_code)
        return BackendHealth(ok=ok, message=message, frames_rx=self._rx, frames_tx=self._tx,
                             dropped=self._bad + self.decoder.bad_frames, resyncs=self.decoder.resyncs,
                             details=details)


class VirtualSerialBackend(SerialBackend):
    """A SerialBackend on a pseudo-terminal whose master side is the virtual rig, in this process."""

    name = "serial-virtual"

    def __init__(self, config: RigConfig, *, lockstep: bool = True, seed: int | None = None,
                 faults: Iterable[Fault] = (), watchdog_ms: float | None = None, **options: Any) -> None:
        super().__init__(config, url="<pty>", lockstep=lockstep, **options)
        self.node = RigNode(config, lockstep=self.lockstep, seed=seed, faults=faults,
                            watchdog_ms=self.settings.watchdog_ms if watchdog_ms is None else watchdog_ms)
        self._node_thread: SerialNode | None = None

    def open(self) -> None:
        if self._port is not None:
            return
        pty = PtyPort()
        self.url = pty.slave_path
        self._node_thread = SerialNode(self.node, pty)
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
            time.sleep(0.002)
            self._stop_node()

    def inject(self, fault: Fault) -> None:
        self.node.rig.faults.append(fault)


def virtual_serial_backend(config: RigConfig, **options: Any) -> SerialBackend:
    """A SerialBackend connected over a pseudo-terminal to a fresh in-process virtual rig."""
    return VirtualSerialBackend(config, **options)
