"""Append rows to a 2-D chunked HDF5 dataset, compressing whole chunks in parallel.

h5py compresses in the calling thread, which caps gzip near the 200,000 rows/s the rig needs
for 32 channels. Here each chunk is byte-shuffled and deflated by us (zlib releases the GIL,
so a small thread pool compresses several chunks at once) and stored with HDF5's direct chunk
write. The bytes are exactly what HDF5's own shuffle + deflate filters produce, so any HDF5
reader decodes them. Full chunks are written as they fill, compressed once. The partial last
chunk is written when a flush asks for it, uncompressed: its filter mask tells readers the
filters were skipped (standard HDF5, as for partial edge chunks), so a flush costs a copy, not
a compression; the chunk is compressed when it is full or the log closes.

Every chunk, compressed or not, ends with HDF5's Fletcher-32 of its stored bytes (the
``fletcher32`` filter, last in the pipeline; computed here by rig.logs.integrity.fletcher32, since
a direct chunk write bypasses the filters), so any HDF5 reader refuses a damaged chunk.
"""

from __future__ import annotations

import time
import zlib
from concurrent.futures import Executor

import h5py
import numpy as np

from rig.logs.integrity import FLETCHER_BYTES, fletcher32, with_fletcher32

SKIP_COMPRESSION = 0b11  # per-chunk filter mask: shuffle (filter 0) and deflate (filter 1) not applied;
# the fletcher32 filter (filter 2) is: an unfiltered tail chunk still carries its checksum


STRATEGIES = {"rle": zlib.Z_RLE, "default": zlib.Z_DEFAULT_STRATEGY}


def encode_chunk(rows: np.ndarray, compression: str, level: int, strategy: str = "rle") -> tuple[bytes, float]:
    """The stored bytes of one full chunk (ending with its Fletcher-32), and the CPU seconds spent making them.

    Any deflate strategy gives a standard zlib stream, which HDF5's deflate filter reads.
    """
    t0 = time.thread_time()
    raw = np.ascontiguousarray(rows, dtype="<f8")
    if compression == "gzip":
        shuffled = raw.view(np.uint8).reshape(-1, 8).T.tobytes()  # HDF5 shuffle filter, element size 8
        z = zlib.compressobj(level, zlib.DEFLATED, 15, 8, STRATEGIES[strategy])
        data = z.compress(shuffled) + z.flush()
    else:
        data = raw.tobytes()
    return with_fletcher32(data), time.thread_time() - t0


def create_table(
    group: h5py.Group, name: str, n_columns: int, chunk_rows: int, compression: str, level: int
) -> h5py.Dataset:
    """An empty, resizable (rows x n_columns) float64 dataset whose unwritten rows read as NaN, each
    chunk checked by HDF5's Fletcher-32 on every read."""
    opts = dict(compression="gzip", compression_opts=level, shuffle=True) if compression == "gzip" else {}
    return group.create_dataset(
        name,
        shape=(0, n_columns),
        maxshape=(None, n_columns),
        dtype="<f8",
        chunks=(chunk_rows, n_columns),
        fillvalue=np.nan,
        fletcher32=True,
        **opts,
    )


class ChunkAppender:
    """Buffers appended rows and stores them chunk by chunk (see the module docstring)."""

    def __init__(
        self, ds: h5py.Dataset, compression: str, level: int, pool: Executor | None = None, strategy: str = "rle"
    ) -> None:
        if ds.chunks is None or ds.chunks[1] != ds.shape[1]:
            raise ValueError(f"{ds.name}: needs chunks that span every column")
        self.ds = ds
        self.n_columns = ds.shape[1]
        self.chunk_rows = ds.chunks[0]
        self.compression = compression
        self.level = level
        self.strategy = strategy
        self.pool = pool
        self.pool_cpu_s = 0.0  # compression CPU spent in pool threads
        self._base = ds.shape[0]  # first row of the partial (tail) chunk; a chunk boundary
        if self._base % self.chunk_rows:
            raise ValueError(f"{ds.name}: can only append to a dataset that ends on a chunk boundary")
        self._tail = np.empty((0, self.n_columns))
        self._tail_stored = True
        self._tail_packed = True  # the stored tail went through the filters (compressed)
        self._pending: list[np.ndarray] = []
        self._pending_rows = 0
        self.stored_rows = self._base  # rows inside the dataset's extent, i.e. visible to readers

    @property
    def rows(self) -> int:
        """Rows appended so far, stored or not."""
        return self._base + len(self._tail) + self._pending_rows

    def append(self, rows: np.ndarray) -> None:
        """Queue rows (shape (n, n_columns)); nothing touches the file until :meth:`store`."""
        if rows.shape[0]:
            self._pending.append(rows)
            self._pending_rows += rows.shape[0]

    def store(self, partial: bool, compress_partial: bool = False) -> None:
        """Write every full chunk; with ``partial`` also the last, incomplete one (padded with NaN),
        uncompressed unless ``compress_partial`` (at close)."""
        cr = self.chunk_rows
        if self._pending:
            if not partial and len(self._tail) + self._pending_rows < cr:
                return  # nothing full yet: leave the rows queued, copy nothing
            pieces, rest = self._cut([self._tail, *self._pending])
            self._pending, self._pending_rows = [], 0
            self._tail_stored = False
        elif not partial or (self._tail_stored and (self._tail_packed or not compress_partial)):
            return
        else:
            pieces, rest = [], self._tail
        n_full = len(pieces)
        write_tail = partial and len(rest) > 0
        payloads = self._encode(pieces)
        masks = [0] * len(payloads)
        if write_tail:
            tail = np.concatenate([rest, np.full((cr - len(rest), self.n_columns), np.nan)])
            if compress_partial or self.compression == "none":
                payloads.append(encode_chunk(tail, self.compression, self.level, self.strategy)[0])
                masks.append(0)
            else:
                data = np.ascontiguousarray(tail, dtype="<f8").tobytes()
                filled = memoryview(data)[: rest.size * 8]  # the rows; the NaN padding has a closed form
                check = fletcher32(filled, nan_padding=tail.size - rest.size)
                payloads.append(data + check.to_bytes(FLETCHER_BYTES, "little"))
                masks.append(SKIP_COMPRESSION)
        if payloads:
            extent = self._base + n_full * cr + (len(rest) if write_tail else 0)
            if extent > self.ds.shape[0]:
                self.ds.resize((extent, self.n_columns))  # a chunk must lie inside the extent to be written
            for k, (data, mask) in enumerate(zip(payloads, masks, strict=True)):
                self.ds.id.write_direct_chunk((self._base + k * cr, 0), data, mask)
            self.stored_rows = max(self.stored_rows, extent)
        self._base += n_full * cr
        self._tail = rest
        self._tail_stored = write_tail or len(rest) == 0
        self._tail_packed = len(rest) == 0 or (write_tail and masks[-1] == 0)

    def _cut(self, arrays: list[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray]:
        """Full chunks and the remainder from consecutive row arrays, copying only across block edges."""
        cr = self.chunk_rows
        full: list[np.ndarray] = []
        part: list[np.ndarray] = []
        part_rows = 0
        for a in arrays:
            i = 0
            while i < len(a):
                piece = a[i : i + cr - part_rows]
                i += len(piece)
                if part_rows == 0 and len(piece) == cr:
                    full.append(piece)  # a whole chunk inside one block: no copy
                    continue
                part.append(piece)
                part_rows += len(piece)
                if part_rows == cr:
                    full.append(np.concatenate(part))
                    part, part_rows = [], 0
        rest = np.concatenate(part) if len(part) > 1 else (part[0] if part else np.empty((0, self.n_columns)))
        return full, rest

    def _encode(self, pieces: list[np.ndarray]) -> list[bytes]:
        if not pieces:
            return []
        if self.pool is None or len(pieces) < 2:
            return [encode_chunk(p, self.compression, self.level, self.strategy)[0] for p in pieces]
        n = len(pieces)
        results = list(
            self.pool.map(encode_chunk, pieces, [self.compression] * n, [self.level] * n, [self.strategy] * n)
        )
        self.pool_cpu_s += sum(cpu for _, cpu in results)
        return [data for data, _ in results]
