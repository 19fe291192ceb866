"""Checksums that let a reader tell a damaged log from a good one (docs/log-format.md, 'Integrity').

Two checks, both written by the writer and verified by :class:`rig.logs.reader.Log`:

- **Every sample chunk** carries HDF5's own Fletcher-32 checksum (the ``fletcher32`` filter, last
  in the pipeline after shuffle and deflate). The writer compresses chunks itself and stores them
  with a direct chunk write, which bypasses HDF5's filters, so :func:`fletcher32` computes the
  filter's checksum exactly as HDF5 does (``H5_checksum_fletcher32``) and the writer appends it.
  Any HDF5 reader (h5py, HDFView) then refuses a damaged chunk with "data error detected by
  Fletcher32 checksum"; :func:`chunk_problems` checks every chunk without decompressing it.
- **Everything else** (root attributes, provenance attributes and texts, the parsed configuration,
  channel tables and column attributes, the events table, the dataset layouts and filters, and the
  final ``/status`` record with its reason) is hashed at close, part by part
  (:func:`metadata_digests`), into the status fields ``metadata_sha256`` (all parts together) and
  ``metadata_parts`` (a short digest of each part, to name the part that changed). HDF5 checksums
  its own object headers and chunk indexes in the 1.10 format, but not raw data such as
  ``/status`` or contiguous datasets: the digest covers those.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Collection, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import h5py
import numpy as np

from rig.logs import format as fmt

FLETCHER_BYTES = 4  # the checksum HDF5's fletcher32 filter appends to a chunk, little-endian
_M = 65535  # Fletcher-32 sums are taken modulo 2**16 - 1
_BLOCK = 4096  # words per row of the block matrix
_COLUMN_INDEX = np.arange(_BLOCK, dtype=np.int64)
_NAN_WORDS = np.frombuffer(np.array([np.nan], dtype="<f8").tobytes(), dtype="<u2").astype(np.int64)  # NaN fill


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a log: which part (a path in the file, with rows for a chunk) and what."""

    part: str
    what: str

    def __str__(self) -> str:
        return f"{self.part}: {self.what}"


def fletcher32(data: bytes | bytearray | memoryview, nan_padding: int = 0) -> int:
    """HDF5's Fletcher-32 checksum of ``data`` (``H5_checksum_fletcher32``), as its filter stores it;
    with ``nan_padding``, of ``data`` followed by that many float64 NaN (``data`` of even length).

    HDF5 sums big-endian 16-bit words (an odd last byte as its high byte) with ones'-complement
    reductions: sum1 = sum of words, sum2 = sum of the running sum1, each 0 only for all-zero data
    and otherwise in 1..65535. Both are computed here in closed form, sum2 = sum of (n - i) * w_i,
    exactly in integers: the words, read as a matrix of rows of 4096, give sum of i * w_i from the
    row and the column sums. They are read little-endian, because 256 * w_le == w_be modulo
    65535. The NaN padding of a partial chunk has a closed form too, so it costs nothing.
    """
    raw = memoryview(data).cast("B")
    n_bytes = raw.nbytes
    if nan_padding and n_bytes % 2:
        raise ValueError("fletcher32: NaN padding follows whole 16-bit words only")
    words = np.frombuffer(raw, dtype="<u2", count=n_bytes // 2)
    m = words.size + (n_bytes & 1)  # words of data, an odd last byte counting as one
    n = m + _NAN_WORDS.size * nan_padding  # words in all
    full = words.size // _BLOCK
    s1 = weighted = 0  # sum of w_i, sum of i * w_i
    if full:
        blocks = words[: full * _BLOCK].reshape(full, _BLOCK)
        rows = blocks.sum(axis=1, dtype=np.int64)
        s1 = int(rows.sum())
        weighted = _BLOCK * int(np.dot(np.arange(full, dtype=np.int64), rows)) + int(
            np.dot(blocks.sum(axis=0, dtype=np.int64), _COLUMN_INDEX)
        )
    rest = words[full * _BLOCK :].astype(np.int64)
    if rest.size:
        s1 += int(rest.sum())
        weighted += int(np.dot(np.arange(full * _BLOCK, words.size, dtype=np.int64), rest))
    s2 = n * s1 - weighted
    nonzero = s1 != 0
    if nan_padding:  # k NaN: word q of value j sits at m + 4j + q, weight n - i = 4(k - j) - q
        k = nan_padding
        q = np.arange(_NAN_WORDS.size, dtype=np.int64)
        s1 += k * int(_NAN_WORDS.sum())
        s2 += int((_NAN_WORDS * (2 * k * k + (2 - q) * k)).sum())
        nonzero = True
    s1, s2 = 256 * s1, 256 * s2  # little-endian words to HDF5's big-endian ones, modulo 65535
    if n_bytes & 1:
        last = raw[n_bytes - 1] << 8  # the last word, weight 1
        s1, s2, nonzero = s1 + last, s2 + last, nonzero or last != 0
    if not nonzero:
        return 0
    return ((s2 % _M or _M) << 16) | (s1 % _M or _M)


def with_fletcher32(data: bytes) -> bytes:
    """``data`` followed by its Fletcher-32, as HDF5's fletcher32 filter stores a chunk."""
    return data + fletcher32(data).to_bytes(FLETCHER_BYTES, "little")


def chunk_problems(ds: h5py.Dataset, rows: int) -> list[Problem]:
    """The chunks of a 2-D sample dataset (rows x columns, chunks spanning every column) holding
    rows 0..rows-1 whose stored bytes are missing or fail their Fletcher-32, each named by its rows."""
    problems: list[Problem] = []
    if ds.chunks is None or not ds.fletcher32:
        return [Problem(ds.name, "has no per-chunk checksum (fletcher32 filter missing): its rows cannot be verified")]
    fletcher_index = _filter_ids(ds).index(h5py.h5z.FILTER_FLETCHER32)  # its bit in a chunk's filter mask
    step = ds.chunks[0]
    for lo in range(0, rows, step):
        hi = min(rows, lo + step) - 1
        where = f"{ds.name} rows {lo} to {hi}"
        try:
            mask, stored = ds.id.read_direct_chunk((lo, 0))
        except Exception as exc:  # noqa: BLE001 - whatever HDF5 says, this chunk cannot be read
            problems.append(Problem(where, f"chunk missing or unreadable ({_short(exc)})"))
            continue
        if mask & (1 << fletcher_index):
            problems.append(Problem(where, "chunk stored without its checksum"))
        elif len(stored) < FLETCHER_BYTES or fletcher32(memoryview(stored)[:-FLETCHER_BYTES]) != int.from_bytes(
            stored[-FLETCHER_BYTES:], "little"
        ):
            problems.append(Problem(where, "chunk checksum (Fletcher-32) does not match: these rows are damaged"))
    return problems


def _filter_ids(ds: h5py.Dataset) -> list[int]:
    plist = ds.id.get_create_plist()
    return [plist.get_filter(i)[0] for i in range(plist.get_nfilters())]


def _short(exc: BaseException) -> str:
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."


# --- the metadata digest ---------------------------------------------------------------------------------
SAMPLE_DATASETS = (f"{fmt.CONTROL_GROUP}/{fmt.DATA}", f"{fmt.TRUTH_GROUP}/{fmt.DATA}")  # guarded per chunk
PART_PREFIX = 16  # hex digits of each part's SHA-256 kept in /status, to name the part that changed

# part -> (where it is, what it holds), for the message that names a damaged part
PARTS = {
    "file": ("/ (root attributes)", "the log's own attributes (format, test name, start time)"),
    "provenance": (
        f"/{fmt.PROVENANCE}",
        "what was run, on what and by whom (procedure, configuration, operator, software)",
    ),
    "channels": (f"/{fmt.CONTROL_GROUP}, /{fmt.TRUTH_GROUP}", "channel names, units and the layout of the rows"),
    "events": (f"/{fmt.EVENTS}", "the events (states, limits, faults, segments, the result)"),
    "status": (f"/{fmt.STATUS}", "how the run ended (status, reason, counters)"),
    "other": ("objects a rig log does not hold", "objects added to the file"),
}


def _part_of(name: str) -> str:
    top = name.split("/", 1)[0]
    if not name:
        return "file"
    if top in (fmt.CONTROL_GROUP, fmt.TRUTH_GROUP):
        return "channels"
    return top if top in (fmt.PROVENANCE, fmt.EVENTS, fmt.STATUS) else "other"


def metadata_digests(
    f: h5py.File,
    status: np.ndarray | None = None,
    unreadable: dict[str, str] | None = None,
    known: Mapping[str, str] | None = None,
    only: Collection[str] | None = None,
) -> dict[str, str]:
    """SHA-256 (hex) of each part of the log (:data:`PARTS`): everything but the sample chunks
    (guarded by their Fletcher-32) and the checksums themselves.

    Objects are taken in sorted order by path: each one's attributes (sorted by name), and for a
    dataset its type, shape, chunking and filters and, except for the sample datasets, its
    contents. ``status`` is the one-row /status record to hash in place of the stored one (the
    writer hashes the record it is about to write); its checksum fields are hashed empty.

    What HDF5 cannot read raises, unless ``unreadable`` is given: then the part is left out of the
    result and ``unreadable[part]`` says why (the reader goes on to check the other parts).

    ``only``: hash just these parts. ``known``: digests of parts already hashed from this file by
    this function and not written since; they are taken as given, not read again (the writer hashes the provenance once,
    as soon as it is written, so closing a log does not read it back).
    """
    hashes: dict[str, Any] = {}
    names: list[str] = []
    try:
        f.visit(names.append)
    except Exception as exc:
        if unreadable is None:
            raise
        unreadable["file"] = f"its objects cannot be listed ({_short(exc)})"
    known = known or {}
    for name in ["", *sorted(names)]:
        part = _part_of(name)
        if (unreadable is not None and part in unreadable) or part in known or (only is not None and part not in only):
            continue
        h = hashes.setdefault(part, hashlib.sha256())
        try:
            _feed_object(h, f, name, status)
        except Exception as exc:
            if unreadable is None:
                raise
            what = "" if f"/{name}" == _where(part) else f"/{name} "
            unreadable[part] = f"{what}cannot be read ({_short(exc)})"
            hashes.pop(part, None)
    out = {part: h.hexdigest() for part, h in hashes.items()}
    out.update({part: d for part, d in known.items() if part in PARTS})
    return dict(sorted(out.items()))


def _feed_object(h: Any, f: h5py.File, name: str, status: np.ndarray | None) -> None:
    obj = f[name] if name else f
    _feed(h, b"O", ("/" + name).encode("utf-8", "surrogatepass"))
    for key in sorted(obj.attrs.keys()):
        _feed(h, b"A", key.encode("utf-8", "surrogatepass"))
        _feed(h, b"V", _canonical(obj.attrs[key]))
    if not isinstance(obj, h5py.Dataset):
        return
    _feed(h, b"L", _layout(obj).encode())
    if name in SAMPLE_DATASETS:
        return
    if name == fmt.STATUS:
        rec = np.array(obj[()] if status is None else status, copy=True).reshape(-1)
        for field in (fmt.DIGEST_FIELD, fmt.PARTS_FIELD):
            if field in (rec.dtype.names or ()):
                rec[field] = b""
        _feed(h, b"D", rec.tobytes())
    else:
        _feed(h, b"D", _canonical(obj[()]))


def combined_digest(parts: dict[str, str]) -> str:
    """The one SHA-256 of the whole metadata: of each part's name and digest, in order."""
    return hashlib.sha256("".join(f"{k}={v};" for k, v in sorted(parts.items())).encode()).hexdigest()


def parts_text(parts: dict[str, str]) -> str:
    """The parts' digests as stored in /status: "channels=0123456789abcdef events=..." (16 hex digits each)."""
    return " ".join(f"{k}={v[:PART_PREFIX]}" for k, v in sorted(parts.items()))


def metadata_problems(f: h5py.File, stored_digest: str, stored_parts: str) -> list[Problem]:
    """What does not match the metadata checksums the writer stored at close, part by part."""
    unreadable: dict[str, str] = {}
    parts = metadata_digests(f, unreadable=unreadable)
    stored: dict[str, str] = {}
    for item in stored_parts.split():
        key, _, value = item.partition("=")
        stored[key] = value
    out = [Problem(_where(k), why) for k, why in sorted(unreadable.items())]
    bad = [
        k
        for k in sorted(set(parts) | set(stored))
        if k not in unreadable and stored.get(k) != parts.get(k, "")[:PART_PREFIX]
    ]
    if not unreadable and combined_digest(parts) == stored_digest:
        if bad:
            out.append(
                Problem(f"/{fmt.STATUS}", "its record of the part checksums is damaged (the metadata itself checks)")
            )
        return out
    if not bad and not unreadable:
        return [Problem(f"/{fmt.STATUS}", "the metadata checksum does not match (its own field is damaged)")]
    return out + [
        Problem(_where(k), f"checksum does not match: {PARTS.get(k, PARTS['other'])[1]} damaged") for k in bad
    ]


def _where(part: str) -> str:
    return PARTS.get(part, PARTS["other"])[0]


def _feed(h: Any, tag: bytes, data: bytes) -> None:
    h.update(tag + len(data).to_bytes(8, "little") + data)


def _layout(ds: h5py.Dataset) -> str:
    return json.dumps(
        [
            str(ds.dtype),
            ds.shape,
            ds.maxshape,
            ds.chunks,
            ds.compression,
            ds.compression_opts,
            ds.shuffle,
            ds.fletcher32,
        ]
    )


def _canonical(value: Any) -> bytes:
    """A value read from the file as bytes that change whenever the value does: text as UTF-8
    (bytes as they are), numbers with their type, object arrays element by element."""
    if isinstance(value, (bytes, np.bytes_)):
        return b"b" + bytes(value)
    if isinstance(value, (str, np.str_)):
        return b"s" + str(value).encode("utf-8", "surrogatepass")
    if isinstance(value, np.ndarray):
        head = f"{value.dtype.str}{value.shape}".encode()
        if value.dtype.kind == "O":
            return b"o" + head + b"".join(len(p).to_bytes(8, "little") + p for p in map(_canonical, _flat(value)))
        return b"n" + head + np.ascontiguousarray(value).tobytes()
    if isinstance(value, np.generic):
        return b"g" + value.dtype.str.encode() + value.tobytes()
    return b"r" + repr(value).encode("utf-8", "surrogatepass")


def _flat(value: np.ndarray) -> Iterator[Any]:
    yield from value.reshape(-1)
