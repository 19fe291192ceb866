"""An SLCAN adapter emulation: the Lawicel ASCII protocol on a pseudo-terminal, bridged to a bus.

A host opens the pty's slave side as a serial port (python-can: ``interface="slcan",
channel=<path>``) and talks to it as to a USB-CAN adapter: ``C`` close, ``S0``..``S8`` bit rate,
``O`` open, ``L`` listen only, ``V``/``N`` version and serial number, ``F`` status flags,
``tIIIL<data>`` / ``TIIIIIIIIL<data>`` standard / extended frames, ``r``/``R`` remote frames. Each
command is answered with CR (``\\r``) or BEL (``\\a``) for an error, frames sent with ``z\\r`` /
``Z\\r``. Frames from the bus go to the host as ``t``/``T`` lines while the channel is open.
"""

from __future__ import annotations

import threading

import can

from sim_backend.virtual_rig import PtyPort

OK = b"\r"
ERROR = b"\a"
BITRATES = {
    b"S0": 10_000,
    b"S1": 20_000,
    b"S2": 50_000,
    b"S3": 100_000,
    b"S4": 125_000,
    b"S5": 250_000,
    b"S6": 500_000,
    b"S7": 750_000,
    b"S8": 1_000_000,
}
MAX_LINE = 64


def encode_frame(msg: can.Message) -> bytes | None:
    """The SLCAN line for a frame from the bus; None for what SLCAN cannot carry (error, FD)."""
    if msg.is_error_frame or msg.is_fd:
        return None
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc}\r".encode()
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{len(msg.data)}{bytes(msg.data).hex().upper()}\r".encode()


def decode_frame(line: bytes) -> can.Message:
    """A host's ``t``/``T``/``r``/``R`` line as a frame; ValueError if malformed."""
    kind = line[:1]
    extended = kind in (b"T", b"R")
    n = 8 if extended else 3
    if len(line) < 2 + n:
        raise ValueError(f"SLCAN frame {line!r}: too short")
    arb = int(line[1 : 1 + n], 16)
    dlc = int(line[1 + n : 2 + n], 16)
    if dlc > 8 or arb >= (1 << (29 if extended else 11)):
        raise ValueError(f"SLCAN frame {line!r}: bad identifier or length")
    if kind in (b"r", b"R"):
        return can.Message(arbitration_id=arb, is_extended_id=extended, is_remote_frame=True, dlc=dlc)
    hexdata = line[2 + n :]
    if len(hexdata) != 2 * dlc:
        raise ValueError(f"SLCAN frame {line!r}: {len(hexdata) // 2} data bytes, DLC {dlc}")
    return can.Message(arbitration_id=arb, is_extended_id=extended, data=bytes.fromhex(hexdata.decode()))


class SlcanAdapter:
    """The adapter: one thread host -> bus, one bus -> host."""

    def __init__(self, port: PtyPort, bus: can.BusABC) -> None:
        self.port = port
        self.bus = bus
        self.is_open = False
        self.listen_only = False
        self.bitrate_bit_s: int | None = None
        self.frames_to_bus = 0
        self.frames_to_host = 0
        self.bad_lines = 0
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._line = bytearray()

    @property
    def path(self) -> str:
        return self.port.slave_path

    def _reply(self, data: bytes) -> None:
        with self._write_lock:
            self.port.write(data)

    def handle_line(self, line: bytes) -> bytes:
        """Carry out one command (without its CR) and return the answer."""
        cmd = line[:1]
        if line == b"":
            return OK
        if cmd in (b"t", b"T", b"r", b"R"):
            if not self.is_open or self.listen_only:
                return ERROR
            try:
                self.bus.send(decode_frame(line))
            except (ValueError, can.CanError):
                self.bad_lines += 1
                return ERROR
            self.frames_to_bus += 1
            return b"Z\r" if cmd in (b"T", b"R") else b"z\r"
        if cmd in (b"O", b"L") and len(line) == 1:
            self.is_open, self.listen_only = True, cmd == b"L"
            return OK
        if cmd == b"C" and len(line) == 1:
            self.is_open = False
            return OK
        if line in BITRATES:
            if self.is_open:
                return ERROR
            self.bitrate_bit_s = BITRATES[line]
            return OK
        if cmd == b"s" or (cmd == b"Z" and line[1:] in (b"0", b"1")) or cmd == b"Y":
            return OK
        if line == b"V":
            return b"V1013\r"
        if line == b"N":
            return b"NRIG1\r"
        if line == b"F":
            return b"F00\r"
        self.bad_lines += 1
        return ERROR

    def _host_to_bus(self) -> None:
        while not self._stop.is_set():
            data = self.port.read(0.05)
            for b in data:
                if b == 0x0D:
                    self._reply(self.handle_line(bytes(self._line)))
                    self._line.clear()
                elif b == 0x0A and not self._line:
                    continue
                else:
                    self._line.append(b)
                    if len(self._line) > MAX_LINE:
                        self._line.clear()
                        self.bad_lines += 1

    def _bus_to_host(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is None or not self.is_open:
                continue
            line = encode_frame(msg)
            if line is not None:
                self._reply(line)
                self.frames_to_host += 1

    def start(self) -> None:
        for target in (self._host_to_bus, self._bus_to_host):
            t = threading.Thread(target=target, name=f"slcan-{target.__name__}", daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self.bus.shutdown()
        self.port.close()
