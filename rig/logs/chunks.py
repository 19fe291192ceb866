"""Append rows to a 2-D chunked HDF5 dataset, compressing whole chunks in parallel.

h5py compresses in the calling thread, which caps gzip near the 200,000 rows/s the rig needs
for 32 channels. Here each chunk is byte-shuffled and deflated by us (zlib releases the GIL,
so a small thread pool compresses several chunks at once) and stored with HDF5's direct chunk
write. The bytes are exactly what HDF5's own shuffle + deflate filters produce, so any HDF5
reader decodes them. Full chunks are written as they fill; the partial last chunk only when a
flush asks for it, and again once it is full.
"""

from __future__ import annotations

import time
import zlib
from concurrent.futures import Executor

import h5py
import numpy as np


def encode_chunk(rows: np.ndarray, compression: str, level: int) -> tuple[bytes, float]:
    """The stored bytes of one full chunk, and the CPU seconds spent making them."""
    t0 = time.thread_time()
    raw = np.ascontiguousarray(rows, dtype="<f8")
    if compression == "gzip":
        shuffled = raw.view(np.uint8).reshape(-1, 8).T.tobytes()   # HDF5 shuffle filter, element size 8
        data = zlib.compress(shuffled, level)
    else:
        data = raw.tobytes()
    return data, time.thread_time() - t0


def create_table(group: h5py.Group, name: str, n_columns: int, chunk_rows: int, compression: str,
                 level: int) -> h5py.Dataset:
    """An empty, resizable (rows x n_columns) float64 dataset whose unwritten rows read as NaN."""
    opts = dict(compression="gzip", compression_opts=level, shuffle=True) if compression == "gzip" else {}
    return group.create_dataset(name, shape=(0, n_columns), maxshape=(None, n_columns), dtype="<f8",
                                chunks=(chunk_rows, n_columns), fillvalue=np.nan, **opts)


class ChunkAppender:
    """Buffers appended rows and stores them chunk by chunk (see the module docstring)."""

    def __init__(self, ds: h5py.Dataset, compression: str, level: int, pool: Executor | None = None) -> None:
        if ds.chunks is None or ds.chunks[1] != ds.shape[1]:
            raise ValueError(f"{ds.name}: needs chunks that span every column")
        self.ds = ds
        self.n_columns = ds.shape[1]
        self.chunk_rows = ds.chunks[0]
        self.compression = compression
        self.level = level
        self.pool = pool
        self.pool_cpu_s = 0.0             # compression CPU spent in pool threads
        self._base = ds.shape[0]          # first row of the partial (tail) chunk; a chunk boundary
        if self._base % self.chunk_rows:
            raise ValueError(f"{ds.name}: can only append to a dataset that ends on a chunk boundary")
        self._tail = np.empty((0, self.n_columns))
        self._tail_stored = True
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self.stored_rows = self._base     # rows inside the dataset's extent, i.e. visible to readers

    @property
    def rows(self) -> int:
        """Rows appended so far, stored or not."""
        return self._base + len(self._tail) + self._pending_rows

    def append(self, rows: np.ndarray) -> None:
        """Queue rows (shape (n, n_columns)); nothing touches the file until :meth:`store`."""
        if rows.shape[0]:
            self._pending.append(rows)
            self._pending_rows += rows.shape[0]

    def store(self, partial: bool) -> None:
        """Write every full chunk; with ``partial`` also the last, incomplete one (padded with NaN)."""
        if self._pending:
            buf = np.concatenate([self._tail, *self._pending]) if len(self._tail) else (
                self._pending[0] if len(self._pending) == 1 else np.concatenate(self._pending))
            self._pending, self._pending_rows = [], 0
            self._tail_stored = False
        elif self._tail_stored or not partial:
            return
        else:
            buf = self._tail
        cr = self.chunk_rows
        n_full = len(buf) // cr
        rest = buf[n_full * cr:]
        pieces = [buf[i * cr:(i + 1) * cr] for i in range(n_full)]
        write_tail = partial and len(rest) > 0
        if write_tail:
            pad = np.full((cr - len(rest), self.n_columns), np.nan)
            pieces.append(np.concatenate([rest, pad]))
        if pieces:
            payloads = self._encode(pieces)
            extent = self._base + n_full * cr + (len(rest) if write_tail else 0)
            if extent > self.ds.shape[0]:
                self.ds.resize((extent, self.n_columns))   # a chunk must lie inside the extent to be written
            for k, data in enumerate(payloads):
                self.ds.id.write_direct_chunk((self._base + k * cr, 0), data, 0)
            self.stored_rows = max(self.stored_rows, extent)
        self._base += n_full * cr
        self._tail = np.array(rest, copy=True) if n_full else rest
        self._tail_stored = write_tail or len(rest) == 0

    def _encode(self, pieces: list[np.ndarray]) -> list[bytes]:
        if self.pool is None or len(pieces) < 2:
            return [encode_chunk(p, self.compression, self.level)[0] for p in pieces]
        results = list(self.pool.map(encode_chunk, pieces, [self.compression] * len(pieces),
                                     [self.level] * len(pieces)))
        self.pool_cpu_s += sum(cpu for _, cpu in results)
        return [data for data, _ in results]
