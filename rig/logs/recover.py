"""Recover a log whose writer never closed it: a clean, closed copy of everything up to the last flush.

No external tool (h5clear) is needed: the damaged file is read in SWMR mode, which accepts
it, and copied object by object into a new file that is closed normally. The copy's status
is "incomplete (recovered)" with a reason naming the source; the source is left untouched.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import h5py

from rig.errors import LogError, LogFormatError
from rig.logs import format as fmt
from rig.logs.integrity import combined_digest, metadata_digests, parts_text
from rig.logs.layout import copy_attrs, set_attr, utc_now
from rig.logs.reader import Log, open_log


@dataclass(frozen=True)
class Recovery:
    """What :func:`recover` wrote."""

    source: Path
    path: Path
    rows: int
    events: int
    original_status: str


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.h5'}")


def _copy_rows(src: h5py.Dataset, dst_group: h5py.Group, rows: int, batch_chunks: int = 64) -> None:
    chunks = src.chunks or (4096, src.shape[1])
    dst = dst_group.create_dataset(
        src.name.rsplit("/", 1)[-1],
        shape=(rows, src.shape[1]),
        maxshape=(None, src.shape[1]),
        dtype=src.dtype,
        chunks=chunks,
        compression=src.compression,
        compression_opts=src.compression_opts,
        shuffle=src.shuffle,
        fletcher32=True,
        fillvalue=src.fillvalue,
    )
    copy_attrs(src.attrs, dst.attrs)
    step = chunks[0] * batch_chunks
    for lo in range(0, rows, step):
        dst[lo : min(rows, lo + step)] = src[lo : min(rows, lo + step)]


def recover(path: str | Path, out: str | Path | None = None, *, overwrite: bool = False) -> Recovery:
    """Write a clean copy of an incomplete log (rows up to the last flush) to ``out``."""
    src_path = Path(path)
    dst_path = Path(out) if out is not None else default_output(src_path)
    if dst_path.resolve() == src_path.resolve():
        raise LogError(f"{src_path}: recovery writes a copy; give an output path other than the log itself")
    if dst_path.exists() and not overwrite:
        raise LogError(f"{dst_path}: exists; refusing to overwrite (use --force)")
    with open_log(src_path) as log:
        if log.closed and not log.swmr:  # a log lost during its run is left open by its writer: recoverable
            raise LogError(f"{src_path}: log is closed (status {log.status!r}); nothing to recover")
        tmp = dst_path.with_name(dst_path.name + ".partial")
        try:
            result = _write_copy(log, tmp, dst_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, dst_path)
    return result


def _write_copy(log: Log, tmp: Path, final: Path) -> Recovery:
    src = log.file
    rows = log.rows
    events = log.events
    try:
        with h5py.File(tmp, "w", libver=fmt.LIBVER) as dst:
            copy_attrs(src.attrs, dst.attrs)
            for name in (fmt.CONTROL_GROUP, fmt.TRUTH_GROUP):
                if name not in src:
                    continue
                g = dst.create_group(name)
                copy_attrs(src[name].attrs, g.attrs)
                src.copy(src[name][fmt.CHANNEL_TABLE], g, fmt.CHANNEL_TABLE)
                _copy_rows(src[name][fmt.DATA], g, rows)
            ev = src[fmt.EVENTS]
            dst.create_dataset(
                fmt.EVENTS,
                data=ev[: len(events)],
                maxshape=(None,),
                chunks=(fmt.EVENT_CHUNK,),
                compression="gzip",
                compression_opts=4,
                shuffle=True,
                fletcher32=True,
            )
            src.copy(src[fmt.PROVENANCE], dst, fmt.PROVENANCE)
            original = log.status
            reason = (
                f"recovered from {log.path.name}: its writer never closed it (status was {original!r}); "
                f"{rows} rows and {len(events)} events up to the last flush kept"
            )
            st = log.metadata
            record = fmt.status_record(
                status=fmt.STATUS_RECOVERED,
                reason=reason,
                rows=rows,
                events=len(events),
                duration_s=log.duration_s,
                **{k: st[k] for k in ("dropped_blocks", "dropped_rows", "rejected_blocks", "flushes")},
            )
            status = dst.create_dataset(fmt.STATUS, data=record)
            for key, value in (
                ("original_status", original),
                ("recovered_from", str(log.path)),
                ("recovered_at_utc", utc_now()),
            ):
                set_attr(dst.attrs, key, value)
            parts = metadata_digests(dst, record)  # the copy checks like a closed log (rig.logs.integrity)
            record[fmt.DIGEST_FIELD] = combined_digest(parts).encode("ascii")
            record[fmt.PARTS_FIELD] = parts_text(parts).encode("ascii")
            status[0] = record[0]
    except OSError as exc:
        raise LogFormatError(f"{log.path}: recovery failed while copying to {final}: {exc}") from exc
    return Recovery(log.path, final, rows, len(events), original)
