"""Create a rig log's groups, datasets and provenance, and stamp its final status.

Everything a log will ever hold is created here before SWMR mode starts (HDF5 forbids new
objects and attributes afterwards); the writer then only appends rows and events. The run's
status and counters live in the one-row ``/status`` table, rewritten in place (a raw-data
write, which SWMR permits) at every flush and at close.

Every string is stored as a fixed-length UTF-8 string, never a variable-length one: those live in
HDF5's global heap, which has no checksum, and HDF5 (2.0 included) loops forever reading a global
heap whose object headers were zeroed. Fixed-length strings sit in the object headers (which HDF5
checksums) or in raw data the metadata checksum covers (rig.logs.integrity).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rig.channels import Channel
from rig.errors import LogError
from rig.logs import format as fmt
from rig.logs import provenance
from rig.logs.chunks import create_table
from rig.logs.runinfo import RunInfo
from rig.logs.settings import LoggingSettings


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def fixed_text(value: str | Sequence[str]) -> np.ndarray:
    """A string, or a list of strings, as a fixed-length UTF-8 HDF5 string (at least 1 byte long:
    HDF5 has no empty fixed-length type; the empty string reads back empty)."""
    items = [value] if isinstance(value, str) else list(value)
    raw = [v.encode("utf-8", errors="replace") for v in items]
    dtype = h5py.string_dtype("utf-8", max([1, *map(len, raw)]))
    return np.array(raw[0] if isinstance(value, str) else raw, dtype=dtype)


def set_attr(attrs: h5py.AttributeManager, key: str, value: Any) -> None:
    """``attrs[key] = value``, with text (a str or a list of them) as fixed-length UTF-8 strings."""
    if isinstance(value, str) or (
        isinstance(value, (list, tuple)) and value and all(isinstance(v, str) for v in value)
    ):
        arr = fixed_text(value)
        attrs.create(key, arr, dtype=arr.dtype)
    else:
        attrs[key] = value


def copy_attrs(src: h5py.AttributeManager, dst: h5py.AttributeManager) -> None:
    """Every attribute of ``src`` onto ``dst`` with its HDF5 type (fixed-length strings stay so)."""
    for key in src.keys():
        dst.create(key, src[key], dtype=src.get_id(key).dtype)


def _channel_table(
    group: h5py.Group,
    channels: Sequence[Channel],
    chunk_rows: int,
    settings: LoggingSettings,
    rate_Hz: float,
    start_utc: str,
    description: str,
    time_reference: str = "",
) -> h5py.Dataset:
    names = [c.name for c in channels]
    if len(set(names)) != len(names):
        raise LogError(f"{group.file.filename}: duplicate channel names in {names}")
    table = np.array(
        [
            (i, fmt.fit_utf8(c.name, 64), fmt.fit_utf8(c.unit, 32), fmt.fit_utf8(c.description, 256))
            for i, c in enumerate(channels)
        ],
        dtype=fmt.CHANNEL_TABLE_DTYPE,
    )
    group.create_dataset(fmt.CHANNEL_TABLE, data=table)
    ds = create_table(group, fmt.DATA, len(channels), chunk_rows, settings.compression, settings.compression_level)
    for obj in (group, ds):
        obj.attrs["rate_Hz"] = float(rate_Hz)
        set_attr(obj.attrs, "start_time_utc", start_utc)
        set_attr(obj.attrs, "time_channel", fmt.TIME_CHANNEL if fmt.TIME_CHANNEL in names else "")
    set_attr(group.attrs, "description", description)
    set_attr(ds.attrs, "columns", names)
    set_attr(ds.attrs, "units", [c.unit for c in channels])
    set_attr(ds.attrs, "descriptions", [c.description for c in channels])
    set_attr(ds.attrs, "time_unit", "s")
    set_attr(
        ds.attrs,
        "time_reference",
        time_reference
        or ("run start; monotonic clock (column 'time')" if fmt.TIME_CHANNEL in names else "row i at i / rate_Hz"),
    )
    return ds


def _write_tree(group: h5py.Group, mapping: Mapping[str, Any]) -> None:
    """A nested dict as subgroups and attributes, for people browsing with HDFView (JSON is authoritative)."""
    for key, value in mapping.items():
        if isinstance(value, Mapping):
            _write_tree(group.create_group(str(key)), value)
        elif isinstance(value, (bool, int, float, str, np.generic)) and not (
            isinstance(value, int) and abs(value) >= 2**63
        ):
            set_attr(group.attrs, str(key), value)
        else:
            set_attr(group.attrs, str(key), fmt.to_json(value))


def _text_dataset(group: h5py.Group, name: str, text: str, **attrs: Any) -> None:
    data = fixed_text(text)
    ds = group.create_dataset(name, data=data, dtype=data.dtype)
    for k, v in attrs.items():
        set_attr(ds.attrs, k, v)


def _provenance(root: h5py.File, info: RunInfo, software: Mapping[str, Any]) -> None:
    g = root.create_group(fmt.PROVENANCE)
    for name in RunInfo.text_fields():
        set_attr(g.attrs, name, getattr(info, name))
    g.attrs["seed"] = -1 if info.seed is None else int(info.seed)
    g.attrs["seed_set"] = info.seed is not None
    g.attrs["rate_Hz"] = float(info.rate_Hz)
    set_attr(g.attrs, "procedure_sha256", info.procedure_sha256)
    set_attr(g.attrs, "config_sha256", info.config_sha256)
    for key, value in {**software, **{f"host_{k}": v for k, v in provenance.host().items()}}.items():
        set_attr(g.attrs, key, value)
    _text_dataset(g, "procedure_text", info.procedure_text, sha256=info.procedure_sha256)
    _text_dataset(g, "config_text", info.config_text, sha256=info.config_sha256)
    _text_dataset(g, "config_parsed", fmt.to_json(info.config_parsed), encoding="json")
    _text_dataset(g, "parameters", fmt.to_json(info.parameters), encoding="json")
    _write_tree(g.create_group("config"), info.config_parsed)
    _write_tree(g.create_group("parameter_values"), info.parameters)
    libs = g.create_group(fmt.LIBRARIES)
    for key, value in provenance.libraries().items():
        set_attr(libs.attrs, key, value)


def create_log_file(
    path: Path,
    info: RunInfo,
    channels: Sequence[Channel],
    truth_channels: Sequence[Channel] | None,
    settings: LoggingSettings,
    overwrite: bool = False,
    *,
    time_offset_s: float | None = 0.0,
) -> h5py.File:
    """A new log at ``path`` with every object in place, already in SWMR-write mode. ``time_offset_s``:
    the root attribute of that name (NaN until the writer knows it: it may only be rewritten now)."""
    if path.exists() and not overwrite:
        raise LogError(f"{path}: a file of that name exists; refusing to overwrite a log")
    try:
        f = h5py.File(path, "w", libver=fmt.LIBVER, rdcc_nbytes=4 << 20)
    except OSError as exc:
        raise LogError(f"{path}: cannot create log: {exc}") from exc
    try:
        start_utc = utc_now()
        software = provenance.software()
        set_attr(f.attrs, "format", fmt.FORMAT_NAME)
        f.attrs["format_version"] = fmt.FORMAT_VERSION
        set_attr(f.attrs, "created_by", f"rig {software['software_version']} (rig.logs)")
        set_attr(f.attrs, "start_time_utc", start_utc)
        f.attrs["start_monotonic_s"] = time.monotonic()
        f.attrs["time_offset_s"] = math.nan if time_offset_s is None else float(time_offset_s)
        set_attr(f.attrs, "test_name", info.test_name)
        f.attrs["flush_interval_s"] = settings.flush_interval_s
        f.create_dataset(fmt.STATUS, data=fmt.status_record())
        _channel_table(
            f.create_group(fmt.CONTROL_GROUP),
            channels,
            settings.chunk_rows,
            settings,
            info.rate_Hz,
            start_utc,
            "Channels at the control rate, one row per control period",
        )
        if truth_channels:
            _channel_table(
                f.create_group(fmt.TRUTH_GROUP),
                truth_channels,
                settings.chunk_rows,
                settings,
                info.rate_Hz,
                start_utc,
                "Simulator truth (the model's true values): NOT measurements. Row i belongs to row i of /control/data.",
                time_reference=f"row i was sampled with row i of /{fmt.CONTROL_GROUP}/{fmt.DATA}",
            )
        f.create_dataset(
            fmt.EVENTS,
            shape=(0,),
            maxshape=(None,),
            dtype=fmt.EVENT_DTYPE,
            chunks=(fmt.EVENT_CHUNK,),
            compression="gzip",
            compression_opts=4,
            shuffle=True,
            fletcher32=True,
        )
        _provenance(f, info, software)
        f.swmr_mode = True
    except BaseException:
        f.close()
        path.unlink(missing_ok=True)  # never leave a half-made log behind
        raise
    return f
