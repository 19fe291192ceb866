"""Binary framing of the serial link to the driving actuator's position controller.

A frame on the wire (docs/protocol.md, "Serial framing")::

    0xA5 0x5A | LEN (1 byte) | TYPE (1 byte) | PAYLOAD (LEN bytes) | CRC-16 (2 bytes, big-endian)

LEN counts the payload only (0..MAX_PAYLOAD); the CRC is CRC-16/CCITT-FALSE (polynomial 0x1021,
initial 0xFFFF, no reflection, no final XOR; check "123456789" = 0x29B1) over LEN, TYPE and
PAYLOAD. :class:`FrameDecoder` takes bytes as they arrive, in any chunks, and returns whole
frames; after garbage or a damaged frame it resynchronises on the next start sequence and counts
``resyncs`` (times it had to throw bytes away) and ``bad_frames`` (candidates whose checksum or
length was wrong).
"""

from __future__ import annotations

import binascii
from dataclasses import dataclass

from rig.errors import ProtocolError

SOF = b"\xa5\x5a"
HEADER_BYTES = len(SOF) + 2  # start sequence, LEN, TYPE
CRC_BYTES = 2
MAX_PAYLOAD = 64
MAX_FRAME_BYTES = HEADER_BYTES + MAX_PAYLOAD + CRC_BYTES


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (check "123456789" = 0x29B1)."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class SerialFrame:
    type: int
    payload: bytes


def encode_frame(frame_type: int, payload: bytes) -> bytes:
    """The bytes of one frame. Raises ProtocolError for a type or payload that cannot be framed."""
    if not 0 <= frame_type <= 0xFF:
        raise ProtocolError(f"serial frame type {frame_type!r}: allowed 0..255")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"serial frame type {frame_type}: payload {len(payload)} bytes, at most {MAX_PAYLOAD}")
    body = bytes((len(payload), frame_type)) + bytes(payload)
    return SOF + body + crc16_ccitt_false(body).to_bytes(2, "big")


class FrameDecoder:
    """Streaming decoder: ``feed(chunk)`` returns the frames completed by that chunk.

    A candidate frame whose tail has not arrived yet is given up early if a complete frame with a
    good checksum already follows inside the buffer: the candidate was then a start sequence in
    garbage, and waiting for its tail would hold back the valid frames behind it.
    """

    def __init__(self, max_payload: int = MAX_PAYLOAD) -> None:
        if not 0 <= max_payload <= 255:
            raise ValueError(f"max_payload = {max_payload!r}: allowed 0..255")
        self.max_payload = max_payload
        self._buf = bytearray()
        self._in_sync = True
        self.frames = 0
        self.resyncs = 0
        self.bad_frames = 0
        self.discarded_bytes = 0

    @property
    def buffered(self) -> int:
        """Bytes held back waiting for the rest of a frame."""
        return len(self._buf)

    def reset(self) -> None:
        """Forget buffered bytes (after reopening the port); counters are kept."""
        self._buf.clear()
        self._in_sync = True

    def feed(self, data: bytes) -> list[SerialFrame]:
        self._buf += data
        out: list[SerialFrame] = []
        while True:
            frame = self._next()
            if frame is None:
                return out
            out.append(frame)

    def _discard(self, n: int) -> None:
        del self._buf[:n]
        self.discarded_bytes += n
        if self._in_sync:
            self._in_sync = False
            self.resyncs += 1

    def _candidate(self, start: int) -> tuple[int, bool] | None:
        """(frame length, checksum ok) of a complete candidate at ``start``; None if incomplete.

        A length byte above max_payload gives (0, False): not a frame.
        """
        buf = self._buf
        if len(buf) < start + HEADER_BYTES:
            return None
        length = buf[start + 2]
        if length > self.max_payload:
            return 0, False
        total = HEADER_BYTES + length + CRC_BYTES
        if len(buf) < start + total:
            return None
        body = bytes(buf[start + 2 : start + HEADER_BYTES + length])
        crc = int.from_bytes(buf[start + HEADER_BYTES + length : start + total], "big")
        return total, crc16_ccitt_false(body) == crc

    def _valid_frame_after(self, start: int) -> int | None:
        buf = self._buf
        k = buf.find(SOF, start)
        while k >= 0:
            c = self._candidate(k)
            if c is not None and c[1]:
                return k
            k = buf.find(SOF, k + 1)
        return None

    def _next(self) -> SerialFrame | None:
        buf = self._buf
        while True:
            i = buf.find(SOF)
            if i < 0:
                keep = 1 if buf and buf[-1] == SOF[0] else 0
                if len(buf) > keep:
                    self._discard(len(buf) - keep)
                return None
            if i > 0:
                self._discard(i)
            c = self._candidate(0)
            if c is None:
                j = self._valid_frame_after(1)
                if j is None:
                    return None
                self.bad_frames += 1
                self._discard(j)
                continue
            total, ok = c
            if not ok:
                self.bad_frames += 1
                self._discard(1)
                continue
            frame = SerialFrame(buf[3], bytes(buf[HEADER_BYTES : total - CRC_BYTES]))
            del buf[:total]
            self._in_sync = True
            self.frames += 1
            return frame
