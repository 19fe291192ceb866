"""The other process of the cross-process ring tests: ``python tests/ring_children.py <role> <args>``.

Each role attaches to segments the test created, does one thing, and exits (or waits to be killed).
Rows written here carry their row number in every column, so a torn row is visible to the reader.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from numba import njit

from rig.supervisor.channel_set import ChannelSet
from rig.supervisor.ring_kernels import ring_push
from rig.supervisor.rings import RowRing


def attach_and_read(name: str) -> None:
    """Attach, read what is held, print it, exit normally (the resource tracker must not unlink)."""
    ring = RowRing.attach(name)
    rd = ring.reader("probe", start="oldest")
    rows, lost = rd.read()
    print(ring.written, int(rows[:, 0].sum()), lost)
    rd.close()
    ring.close()


def write(name: str, n: str, block: str, lockstep: str = "0") -> None:
    """Write ``n`` rows in blocks; with ``lockstep`` wait for the blocking reader's room first."""
    ring = RowRing.attach(name)
    w = ring.writer()
    total, size = int(n), int(block)
    first = 0
    while first < total:
        k = min(size, total - first)
        if lockstep == "1":
            while not ring.room_for(k):
                time.sleep(0.0002)
        w.write_rows(np.repeat(np.arange(first, first + k, dtype=np.float64)[:, None], ring.width, axis=1))
        first += k
    w.close()
    ring.close()


@njit
def _push_rows(hdr: np.ndarray, data: np.ndarray, n: int) -> None:
    row = np.empty(data.shape[1])
    for i in range(n):
        row[:] = i
        ring_push(hdr, data, row)


def push_compiled(name: str, n: str) -> None:
    """Write ``n`` rows from compiled code, one ring_push per row, as the cycle does."""
    ring = RowRing.attach(name)
    w = ring.writer()
    _push_rows(ring.header, ring.data, int(n))
    w.close()
    ring.close()


def hold_reader(name: str, reader: str) -> None:
    """Claim a blocking reader slot, say so, and never read again (until killed)."""
    ring = RowRing.attach(name)
    ring.reader(reader, blocking=True)
    print("ready", flush=True)
    time.sleep(3600)


def loop_server(description: str) -> None:
    """A stand-in for the loop's command handling: beat, drain, reply; ``quit`` ends, ``hang`` stalls."""
    cs = ChannelSet.attach(description)
    server = cs.commands.server()
    cs.heartbeats.join("loop")
    while True:
        cs.heartbeats.beat("loop")
        for req in server.drain():
            if req.command == "hang":
                print("hanging", flush=True)
                time.sleep(3600)
            ok = req.command in ("arm", "quit")
            server.reply(req.id, ok, f"{req.command} accepted" if ok else f"{req.command} refused in ready")
            if req.command == "quit":
                cs.heartbeats.leave("loop")
                server.close()
                cs.close()
                return
        time.sleep(0.0005)


if __name__ == "__main__":
    globals()[sys.argv[1]](*sys.argv[2:])
