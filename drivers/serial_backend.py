"""The serial backend: the rig's serial protocol (docs/protocol.md) through pyserial.

The port is opened with ``serial.serial_for_url`` from the [serial] table, so a device path, a
pseudo-terminal or ``loop://`` all work. Frames are checked by the streaming decoder (garbage is
skipped and counted as resynchronisations, damaged frames as drops); a sample whose sequence
does not move forward is dropped too. A port that does not exist or disappears raises
TransportError naming it. The read cycle, heartbeats, arming and
health are LinkBackend's (drivers/link_backend.py); this module keeps the port.
"""

from __future__ import annotations

import select
import time
from typing import Any

import serial

from drivers.link_backend import LinkBackend
from drivers.serial_framing import FrameDecoder
from drivers.serial_messages import (
    TYPE_ERROR,
    TYPE_HEARTBEAT,
    TYPE_SAMPLE,
    SerialCodec,
    SerialError,
)
from drivers.settings import SerialSettings, serial_settings
from rig.config import RigConfig
from rig.errors import ProtocolError, TransportError


class SerialBackend(LinkBackend[Any, bytes]):
    """The rig reached over a serial link: real time (paced) or stepped by SYNC frames (lockstep)."""

    name = "serial"
    node_name = "the node"
    settings: SerialSettings
    codec: SerialCodec

    def __init__(
        self,
        config: RigConfig,
        *,
        url: str | None = None,
        baudrate: int | None = None,
        lockstep: bool | None = None,
        **_: object,
    ) -> None:
        s = serial_settings(config)
        self.url = url or s.url
        self.baudrate = baudrate or s.baudrate
        self.codec = SerialCodec()
        self._fd: int | None = None
        super().__init__(config, s, lockstep)

    @property
    def _port(self) -> Any:
        """The open pyserial port (None when closed)."""
        return self._link

    def _where(self) -> str:
        return f"serial port {self.url!r}"

    def _reset(self) -> None:
        super()._reset()
        self.decoder = FrameDecoder()
        self._error: SerialError | None = None
        self._errors_rx = 0

    # -- transport -------------------------------------------------------------------------

    def _connect(self) -> Any:
        try:
            port = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0, write_timeout=0.1)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise TransportError(f"{self._where()}: cannot open: {exc}") from exc
        try:
            self._fd = port.fileno()
        except (AttributeError, OSError, serial.SerialException):
            self._fd = None
        return port

    def _disconnect(self, port: Any, last: bytes | None) -> None:
        try:
            if last is not None:
                port.write(last)
                port.flush()
        except (serial.SerialException, OSError, ValueError):
            pass
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass

    def _send(self, data: bytes) -> None:
        port = self._require()
        try:
            port.write(data)
        except (serial.SerialException, OSError) as exc:
            self._fault = f"write failed: {exc}"
            raise TransportError(f"{self._where()}: write failed: {exc}") from exc
        self._tx += 1

    def _heartbeat_frame(self, state: int) -> bytes:
        return self.codec.encode_heartbeat(state, self.lockstep)

    def _wait_readable(self, timeout: float) -> None:
        port = self._port
        if timeout <= 0:
            return
        if self._fd is not None:
            select.select([self._fd], [], [], timeout)
            return
        deadline = time.monotonic() + timeout  # loop:// and other ports without a descriptor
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
        except (serial.SerialException, OSError, TypeError, ValueError) as exc:  # TypeError: fd gone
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
                    self._heard(self.codec.decode_heartbeat(f))
                elif f.type == TYPE_ERROR:
                    self._error = self.codec.decode_error(f)
                    self._errors_rx += 1
                else:
                    raise ProtocolError(f"serial frame type {f.type}: not from the node")
            except ProtocolError:
                self._bad += 1

    def _link_health(self) -> dict[str, Any]:
        details: dict[str, float] = {
            "bad_frames": float(self.decoder.bad_frames),
            "discarded_bytes": float(self.decoder.discarded_bytes),
            "node_errors": float(self._errors_rx),
        }
        if self._error is not None:
            details["error_code"] = float(self._error.error_code)
        return {"dropped": self._bad + self.decoder.bad_frames, "resyncs": self.decoder.resyncs, "details": details}
