"""The rings' hot path: header layout and the numba kernels that push, pop, read and check room.

Each kernel takes a ring's numpy views (``header``: int64 words, ``data``: ``capacity x width``)
so the compiled control cycle writes and reads rings without a Python or numpy call per row. The
layout, the seqlock publication and the memory-ordering assumption are in rig.supervisor.rings and
docs/ipc.md.
"""

from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

# -- header layout (int64 words; words 0..7 are rig.supervisor.shared's common header) ---------------
R_WIDTH, R_CAPACITY, R_SLOTS, R_DTYPE, R_RECORD_BYTES = 8, 9, 10, 11, 12  # line 1: sizes
W_BEGUN, W_WRITTEN, W_PID, W_CLOSED = 16, 17, 18, 19  # line 2: the writer's words
SLOT0, SLOT_WORDS = 24, 8  # then one cache line per reader slot:
S_READ, S_LOST, S_STAMP_NS, S_PID, S_BLOCKING, S_IN_USE, S_CLAIMS = range(7)
DTYPE_CODES = {np.dtype(np.float64): 1, np.dtype(np.uint8): 2}


@intrinsic
def _fence(typingctx):  # type: ignore[no-untyped-def]
    """LLVM ``fence acq_rel``: no instruction on x86-64, a barrier on weakly ordered CPUs; never moved."""

    def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
        builder.fence("acq_rel")
        return context.get_dummy_value()

    return types.void(), codegen


# -- compiled kernels: the hot path, callable from other njit code with the ring's numpy views --------
@njit(cache=True, nogil=True)
def ring_push(hdr: np.ndarray, data: np.ndarray, row: np.ndarray) -> int:
    """Append one row (``row.shape == (width,)``); returns the new write count. Never waits."""
    k = hdr[W_WRITTEN]
    if hdr[W_BEGUN] < k + 1:
        hdr[W_BEGUN] = k + 1
    _fence()
    j = k % data.shape[0]
    for c in range(data.shape[1]):
        data[j, c] = row[c]
    _fence()
    hdr[W_WRITTEN] = k + 1
    return k + 1


@njit(cache=True, nogil=True)
def ring_write(hdr: np.ndarray, data: np.ndarray, block: np.ndarray) -> int:
    """Append a block of rows (``block.shape == (n, width)``); returns the new write count."""
    n = block.shape[0]
    cap = data.shape[0]
    k = hdr[W_WRITTEN]
    if hdr[W_BEGUN] < k + n:
        hdr[W_BEGUN] = k + n
    _fence()
    first = max(0, n - cap)  # of a block longer than the ring only the last ``cap`` rows survive
    for i in range(first, n):
        j = (k + i) % cap
        for c in range(data.shape[1]):
            data[j, c] = block[i, c]
    _fence()
    hdr[W_WRITTEN] = k + n
    return k + n


@njit(cache=True, nogil=True)
def ring_copy(hdr: np.ndarray, data: np.ndarray, r: int, out: np.ndarray) -> tuple[int, int, int, int]:
    """Copy up to ``len(out)`` rows from read count ``r``; returns (new read count, rows lost,
    index of the first valid row in ``out``, rows copied). Rows before that index were overwritten."""
    cap = data.shape[0]
    w = hdr[W_WRITTEN]
    _fence()
    lost = 0
    if w - r > cap:
        lost = w - cap - r
        r = w - cap
    n = min(w - r, out.shape[0])
    for i in range(n):
        j = (r + i) % cap
        for c in range(data.shape[1]):
            out[i, c] = data[j, c]
    _fence()
    oldest_valid = hdr[W_BEGUN] - cap
    start = 0
    if oldest_valid > r:
        start = min(oldest_valid - r, n)
        lost += start
    return r + n, lost, start, n


@njit(cache=True, nogil=True)
def ring_read(hdr: np.ndarray, data: np.ndarray, slot: int, out: np.ndarray, now_ns: int) -> tuple[int, int, int]:
    """:func:`ring_copy` for reader slot ``slot``, publishing its read count, lost count and stamp;
    returns (first valid row in ``out``, rows copied, rows lost)."""
    b = SLOT0 + slot * SLOT_WORDS
    r, lost, start, n = ring_copy(hdr, data, hdr[b + S_READ], out)
    hdr[b + S_LOST] += lost
    hdr[b + S_STAMP_NS] = now_ns
    _fence()  # the copy's loads complete before the writer may reuse their places
    hdr[b + S_READ] = r
    return start, n, lost


@njit(cache=True, nogil=True)
def ring_pop(hdr: np.ndarray, data: np.ndarray, slot: int, out_row: np.ndarray, now_ns: int) -> int:
    """Take the next row for reader slot ``slot`` into ``out_row``: 1 if a row was taken, 0 if the
    ring is empty (the caller holds its last value). Never waits. Losses go to the slot's lost count."""
    b = SLOT0 + slot * SLOT_WORDS
    cap = data.shape[0]
    hdr[b + S_STAMP_NS] = now_ns
    r = hdr[b + S_READ]
    got = 0
    for _attempt in range(4):  # a row overwritten while copied is lost; try the next one
        w = hdr[W_WRITTEN]
        _fence()
        if w == r:
            break
        if w - r > cap:
            hdr[b + S_LOST] += w - cap - r
            r = w - cap
        j = r % cap
        for c in range(data.shape[1]):
            out_row[c] = data[j, c]
        _fence()
        valid = r >= hdr[W_BEGUN] - cap
        r += 1
        if valid:
            got = 1
            break
        hdr[b + S_LOST] += 1
    _fence()
    hdr[b + S_READ] = r
    return got


@njit(cache=True, nogil=True)
def ring_room(hdr: np.ndarray, now_ns: int, stale_ns: int) -> int:
    """Rows the writer can append without overwriting unread rows of a blocking reader whose last
    read is at most ``stale_ns`` old (``stale_ns <= 0``: however old). Pids are not checked here."""
    cap = hdr[R_CAPACITY]
    w = hdr[W_WRITTEN]
    room = cap
    for k in range(hdr[R_SLOTS]):
        b = SLOT0 + k * SLOT_WORDS
        if hdr[b + S_IN_USE] != 1 or hdr[b + S_BLOCKING] != 1:
            continue
        if stale_ns > 0 and now_ns - hdr[b + S_STAMP_NS] > stale_ns:
            continue
        room = min(room, hdr[b + S_READ] + cap - w)
    return max(room, 0)


@njit(cache=True, nogil=True)
def ring_drop(hdr: np.ndarray, slot: int) -> int:
    """Skip every unread row of reader slot ``slot`` (on purpose: not counted lost); returns how many."""
    b = SLOT0 + slot * SLOT_WORDS
    w = hdr[W_WRITTEN]
    n = w - hdr[b + S_READ]
    _fence()
    hdr[b + S_READ] = w
    return n
