"""A backend over a framed link to the rig's I/O node: what CAN and serial share.

The read cycle (lockstep: send SYNC and wait for the sample that answers it; real time: wait a
little for a sample not yet returned), the supervisor's heartbeat, the command frames that arm
and disarm, the safe command sent on close, and health from the node's heartbeat are the same
whatever carries the frames. A transport (drivers/can_backend.py, drivers/serial_backend.py)
keeps only what is its own: opening and closing the bus or port, sending one frame, pumping
what has arrived into ``_last`` / ``_heard()``, and its counters in health.

The virtual rig's in-process backends (sim_backend/virtual_backends.py) put the simulated node at
the far end of these same links, for tests and rehearsals without hardware.
"""

from __future__ import annotations

import time
from abc import abstractmethod
from collections.abc import Mapping
from itertools import count
from typing import Any, Generic, Protocol, TypeVar

from drivers.can_codec import STATE_OPERATIONAL, STATE_STOPPED
from drivers.settings import LinkSettings
from rig.backend import Backend, BackendHealth, Command, Sample
from rig.config import RigConfig
from rig.errors import BackendError, TransportError

L = TypeVar("L")  # the open link: a python-can bus, a pyserial port
F = TypeVar("F")  # one encoded frame, as the link sends it
F_co = TypeVar("F_co", covariant=True)

_MODE = {True: "lockstep", False: "real time"}


class LinkCodec(Protocol[F_co]):
    """The two encoders the shared cycle needs; both protocols' codecs have them."""

    def encode_command(self, c: Command, enable: bool) -> F_co: ...

    def encode_sync(self, counter: int) -> F_co: ...


class NodeHeartbeat(Protocol):
    """What a node's heartbeat says, in either protocol."""

    @property
    def state(self) -> int: ...

    @property
    def lockstep(self) -> bool: ...


class LinkBackend(Backend, Generic[L, F]):
    """The rig reached over a framed link: real time (paced) or stepped by SYNC frames (lockstep).

    A subclass sets ``codec`` (and whatever its ``_reset`` needs) before calling
    ``super().__init__``, and implements the transport hooks below.
    """

    codec: LinkCodec[F]

    def __init__(self, config: RigConfig, settings: LinkSettings, lockstep: bool | None) -> None:
        self.settings = settings
        self.lockstep = settings.lockstep if lockstep is None else bool(lockstep)
        self.paced = not self.lockstep
        self.rate_Hz = float(config.control.rate_Hz)
        self._link: L | None = None
        self._reset()

    # -- transport hooks -------------------------------------------------------------------

    @abstractmethod
    def _where(self) -> str:
        """The bus or port, as every message names it."""

    @property
    @abstractmethod
    def node_name(self) -> str:
        """The node at the far end, as the messages name it ("the node", "I/O node 1")."""

    def _heartbeat_source(self) -> str:
        """Whose heartbeat open() waits for, as its error names it."""
        return self.node_name

    @abstractmethod
    def _connect(self) -> L:
        """Open the bus or port; raise TransportError naming it if that fails."""

    @abstractmethod
    def _disconnect(self, link: L, last: F | None) -> None:
        """Send ``last`` (the safe command, if it could be encoded) while it still can, then
        close the link; never raise."""

    @abstractmethod
    def _send(self, frame: F) -> None:
        """Send one frame (counting it in ``_tx``); raise TransportError if the link fails."""

    @abstractmethod
    def _pump(self, timeout: float) -> None:
        """Take everything that has arrived, waiting up to ``timeout`` for the first: samples
        into ``_last``, node heartbeats through ``_heard()``, link failures into ``_fault``."""

    @abstractmethod
    def _heartbeat_frame(self, state: int) -> F:
        """The supervisor's heartbeat in this protocol."""

    @abstractmethod
    def _link_health(self) -> Mapping[str, Any]:
        """This transport's counters, as BackendHealth keywords (dropped, errors, details...)."""

    # -- state -----------------------------------------------------------------------------

    def _reset(self) -> None:
        """Forget everything of the previous connection (open() starts from here)."""
        self._last: Sample | None = None
        self._returned_seq: int | None = None
        self._rx = self._tx = self._bad = 0
        self._fault: str | None = None
        self._node_hb: NodeHeartbeat | None = None
        self._node_hb_s = -1e9
        self._armed = False
        self._last_cmd = Command(seq=0, valve_command=0.0, solenoid_energise=False, position_setpoint_m=0.0)
        self._cmd = count(1)
        self._sync = count(1)
        self._next_hb_s = 0.0

    def _heard(self, heartbeat: NodeHeartbeat) -> None:
        """The node's heartbeat arrived: it is alive now."""
        self._node_hb = heartbeat
        self._node_hb_s = time.monotonic()

    def _require(self) -> L:
        if self._link is None:
            raise BackendError(f"{self._where()}: not open (call open() first)")
        return self._link

    # -- link ------------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, wait for the node's first heartbeat, check it runs in the same mode."""
        if self._link is not None:
            return
        self._reset()
        self._link = self._connect()
        deadline = time.monotonic() + self.settings.open_timeout_s
        while self._node_hb is None and self._fault is None:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            self._pump(min(left, 0.05))
        if self._node_hb is None:
            why = self._fault or f"no heartbeat from {self._heartbeat_source()} within {self.settings.open_timeout_s} s"
            self.close()
            raise TransportError(f"{self._where()}: {why}")
        if self._node_hb.lockstep != self.lockstep:
            self.close()
            raise BackendError(
                f"{self._where()}: {self.node_name} runs in {_MODE[self._node_hb.lockstep]}, "
                f"this backend in {_MODE[self.lockstep]}"
            )
        self._send_heartbeat()

    def close(self) -> None:
        """Disarm with a last safe command frame and close; safe to call twice."""
        link, self._link = self._link, None
        if link is None:
            return
        self._armed = False
        last: F | None
        try:
            last = self._command_frame(self._safe_command(), False)
        except ValueError:  # a non-finite setpoint cannot be encoded: close all the same
            last = None
        self._disconnect(link, last)

    def _command_frame(self, command: Command, enable: bool) -> F:
        """The command frame; its sequence counts command frames sent (arm and disarm send one too)."""
        c = command
        return self.codec.encode_command(
            Command(next(self._cmd), c.valve_command, c.solenoid_energise, c.position_setpoint_m), enable
        )

    def _send_heartbeat(self) -> None:
        self._send(self._heartbeat_frame(STATE_OPERATIONAL if self._armed else STATE_STOPPED))
        self._next_hb_s = time.monotonic() + self.settings.heartbeat_period_s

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
            raise TransportError(f"{self._where()}: no sample from {self.node_name}")
        self._returned_seq = self._last.seq
        return self._last

    def write(self, command: Command) -> None:
        self._require()
        self._last_cmd = command
        self._send(self._command_frame(command, self._armed))
        if time.monotonic() >= self._next_hb_s:
            self._send_heartbeat()

    def _safe_command(self) -> Command:
        """The last command with the valve at null and the solenoid off (setpoint kept)."""
        c = self._last_cmd
        return Command(seq=c.seq, valve_command=0.0, solenoid_energise=False, position_setpoint_m=c.position_setpoint_m)

    def arm(self) -> None:
        self._require()
        self._armed = True
        self._send(self._command_frame(self._last_cmd, True))

    def disarm(self) -> None:
        self._armed = False
        if self._link is not None:
            self._send(self._command_frame(self._safe_command(), False))

    def health(self) -> BackendHealth:
        """Unhealthy when closed, when the link failed, or when the node's heartbeat went silent."""
        if self._link is not None and self._fault is None:
            self._pump(0.0)
        now = time.monotonic()
        if self._link is None:
            ok, message = False, "closed"
        elif self._fault is not None:
            ok, message = False, self._fault
        elif now - self._node_hb_s > self.settings.heartbeat_timeout_s:
            ok, message = False, f"no heartbeat from {self.node_name} for {now - self._node_hb_s:.3g} s"
        else:
            ok, message = True, ""
        return BackendHealth(ok=ok, message=message, frames_rx=self._rx, frames_tx=self._tx, **self._link_health())
