"""Open a rig log: channels as numpy arrays with units, events, metadata, chunked reading.

A log left open by a crash or kill (or still being written) carries status "running"; it is
opened in HDF5's SWMR-read mode, which accepts a file whose writer never closed it, and is
reported incomplete. Rows of an interrupted last write read as NaN in the time column (HDF5's
fill value for rows never written) and are left out. Anything that is not a readable rig log
raises :class:`rig.errors.LogFormatError` naming the file.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from rig.channels import Channel as ChannelInfo
from rig.errors import LogError, LogFormatError
from rig.logs import format as fmt
from rig.logs.runinfo import RunInfo
from rig.stream import Event


@dataclass(frozen=True)
class Channel:
    """One logged channel: its values (one per row) with unit and meaning."""

    name: str
    values: np.ndarray
    unit: str
    description: str


def _open_h5(path: Path) -> tuple[h5py.File, bool]:
    """The file opened read-only, and whether SWMR-read mode was needed (writer never closed it)."""
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    if not h5py.is_hdf5(path):
        raise LogFormatError(f"{path}: not an HDF5 file, so not a rig log (no HDF5 signature)")
    try:
        return h5py.File(path, "r"), False
    except OSError as exc:
        first = str(exc)
    if "unable to lock file" in first:
        raise LogError(
            f"{path}: locked by another process (a writer creating it, or holding it open outside "
            f"SWMR mode); try again in a moment"
        )
    if "already open for write" not in first and "consistency flags" not in first:
        what = "truncated" if "truncated" in first else "damaged or unreadable"
        raise LogFormatError(f"{path}: HDF5 file is {what}: {first}")
    try:  # the writer's SWMR session was not closed: crashed, killed or still running
        return h5py.File(path, "r", swmr=True), True
    except OSError as exc:
        raise LogFormatError(
            f"{path}: HDF5 file left open by its writer cannot be read (truncated or damaged): {exc}"
        ) from exc


def _channel_infos(path: Path, group: h5py.Group) -> tuple[ChannelInfo, ...]:
    try:
        table = group[fmt.CHANNEL_TABLE][()]
    except (KeyError, OSError) as exc:
        raise LogFormatError(f"{path}: rig log is damaged: no readable {group.name}/{fmt.CHANNEL_TABLE}") from exc
    return tuple(
        ChannelInfo(fmt.attr_text(r["name"]), fmt.attr_text(r["unit"]), fmt.attr_text(r["description"])) for r in table
    )


class Log:
    """An open rig log. Use as a context manager, or call :meth:`close`."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.file, self.swmr = _open_h5(self.path)
        try:
            self._cache: dict[str, Any] = {}
            self._check_format()
            self.channel_info = _channel_infos(self.path, self.file[fmt.CONTROL_GROUP])
            self.truth_info = (
                _channel_infos(self.path, self.file[fmt.TRUTH_GROUP]) if fmt.TRUTH_GROUP in self.file else ()
            )
            self.rows = self._valid_rows()
        except BaseException:
            self.file.close()
            raise

    # --- what the file is ------------------------------------------------------------------------------
    def _check_format(self) -> None:
        attrs = self.file.attrs
        name = fmt.attr_text(attrs["format"]) if "format" in attrs else None
        if name != fmt.FORMAT_NAME:
            raise LogFormatError(
                f"{self.path}: an HDF5 file but not a rig log (root attribute 'format' is "
                f"{name!r}, expected {fmt.FORMAT_NAME!r})"
            )
        version = int(attrs.get("format_version", -1))
        if version > fmt.FORMAT_VERSION or version < 1:
            raise LogFormatError(
                f"{self.path}: rig log format version {version}; this reader knows 1 to "
                f"{fmt.FORMAT_VERSION} (update rig)"
            )
        for item in (
            f"{fmt.CONTROL_GROUP}/{fmt.DATA}",
            f"{fmt.CONTROL_GROUP}/{fmt.CHANNEL_TABLE}",
            fmt.EVENTS,
            fmt.PROVENANCE,
            fmt.STATUS,
        ):
            if item not in self.file:
                raise LogFormatError(f"{self.path}: rig log is damaged: /{item} is missing")

    def _status(self) -> dict[str, Any]:
        if "status" not in self._cache:
            try:
                self._cache["status"] = fmt.decode_status(self.file[fmt.STATUS][0])
            except (OSError, ValueError, KeyError, IndexError) as exc:
                raise LogFormatError(f"{self.path}: rig log is damaged: unreadable /{fmt.STATUS}: {exc}") from exc
        return self._cache["status"]

    @property
    def status(self) -> str:
        """As stored: "running" means the writer never closed the log (crash, kill, or still writing)."""
        return self._status()["status"]

    @property
    def reason(self) -> str:
        return self._status()["reason"]

    @property
    def complete(self) -> bool:
        """True when the writer closed the log with a final status: nothing of the run is missing."""
        return self.status in fmt.FINAL_STATUSES

    @property
    def recovered(self) -> bool:
        return self.status == fmt.STATUS_RECOVERED

    @property
    def incomplete_note(self) -> str:
        """Why the log is incomplete, in words; empty for a complete log."""
        if self.complete:
            return ""
        if self.recovered:
            return "a recovered copy: rows up to the original's last flush; the end of the run is missing"
        return (
            "the writer never closed this log (crash or kill, or the run is still going): rows up to "
            "its last flush are readable; 'rig log recover' writes a clean copy"
        )

    # --- data --------------------------------------------------------------------------------------------
    def _dataset(self, group: str) -> h5py.Dataset:
        return self.file[group][fmt.DATA]

    def _valid_rows(self) -> int:
        n = self._dataset(fmt.CONTROL_GROUP).shape[0]
        if self.complete:
            return n
        if fmt.TRUTH_GROUP in self.file:
            n = min(n, self._dataset(fmt.TRUTH_GROUP).shape[0])
        names = [c.name for c in self.channel_info]
        col = names.index(fmt.TIME_CHANNEL) if fmt.TIME_CHANNEL in names else None
        ds = self._dataset(fmt.CONTROL_GROUP)
        step = ds.chunks[0] if ds.chunks else 4096
        while n > 0:  # drop trailing rows an interrupted write left unwritten (NaN time, the fill value)
            lo = max(0, n - step)
            try:
                block = ds[lo:n]
            except OSError:  # a chunk the crash left unreadable: keep what precedes it
                n = lo
                continue
            t = block[:, col] if col is not None else np.where(np.all(np.isnan(block), axis=1), np.nan, 0.0)
            good = np.flatnonzero(~np.isnan(t))
            if good.size:
                return lo + int(good[-1]) + 1
            n = lo
        return 0

    def refresh(self) -> int:
        """See rows and events a live writer has flushed since opening; returns the row count."""
        if self.swmr:
            for name in (f"{fmt.CONTROL_GROUP}/{fmt.DATA}", f"{fmt.TRUTH_GROUP}/{fmt.DATA}", fmt.EVENTS, fmt.STATUS):
                if name in self.file:
                    self.file[name].refresh()
            self._cache.clear()
            self.rows = self._valid_rows()
        return self.rows

    def _read(self, group: str, infos: Sequence[ChannelInfo]) -> dict[str, Channel]:
        if group not in self._cache:
            try:
                block = self._dataset(group)[: self.rows]
            except OSError as exc:
                raise LogFormatError(f"{self.path}: cannot read /{group}/{fmt.DATA}: {exc}") from exc
            self._cache[group] = {
                c.name: Channel(c.name, block[:, i], c.unit, c.description) for i, c in enumerate(infos)
            }
        return self._cache[group]

    @property
    def channels(self) -> Mapping[str, Channel]:
        """Control-rate channels by name (whole log read at first use; see :meth:`iter_chunks`)."""
        return self._read(fmt.CONTROL_GROUP, self.channel_info)

    @property
    def truth(self) -> Mapping[str, Channel]:
        """Simulator truth channels by name; empty when the run had none."""
        return self._read(fmt.TRUTH_GROUP, self.truth_info) if self.truth_info else {}

    def iter_chunks(
        self, names: Sequence[str] | None = None, rows: int = 65536, truth: bool = False
    ) -> Iterator[dict[str, np.ndarray]]:
        """Successive blocks of at most ``rows`` rows as {name: values}, for logs too large to load."""
        group, infos = (fmt.TRUTH_GROUP, self.truth_info) if truth else (fmt.CONTROL_GROUP, self.channel_info)
        if truth and not infos:
            raise LogError(f"{self.path}: this log has no truth channels")
        index = {c.name: i for i, c in enumerate(infos)}
        wanted = list(index) if names is None else list(names)
        unknown = [n for n in wanted if n not in index]
        if unknown:
            raise LogError(f"{self.path}: no channel(s) {', '.join(unknown)} (known: {', '.join(index)})")
        ds = self._dataset(group)
        cols = [index[n] for n in wanted]
        for lo in range(0, self.rows, max(1, rows)):
            try:
                block = ds[lo : min(self.rows, lo + rows)]
            except OSError as exc:
                raise LogFormatError(f"{self.path}: cannot read rows {lo}.. of /{group}/{fmt.DATA}: {exc}") from exc
            yield {n: block[:, c] for n, c in zip(wanted, cols, strict=True)}

    @property
    def events(self) -> list[Event]:
        """The events table as :class:`rig.stream.Event` objects, in the order they were written."""
        try:
            table = self.file[fmt.EVENTS][()]
        except OSError as exc:
            raise LogFormatError(f"{self.path}: cannot read /{fmt.EVENTS}: {exc}") from exc
        n = len(table)
        while n and not table[n - 1]["kind"]:  # rows an interrupted write left as fill (empty kind)
            n -= 1
        return [fmt.decode_event(r) for r in table[:n]]

    # --- provenance --------------------------------------------------------------------------------------
    @property
    def rate_Hz(self) -> float:
        return float(self.file[fmt.CONTROL_GROUP].attrs["rate_Hz"])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last row (from the time column)."""
        if self.rows == 0:
            return 0.0
        names = [c.name for c in self.channel_info]
        if fmt.TIME_CHANNEL not in names:
            return self.rows / self.rate_Hz
        ds, col = self._dataset(fmt.CONTROL_GROUP), names.index(fmt.TIME_CHANNEL)
        return float(ds[self.rows - 1, col] - ds[0, col])

    @property
    def run_info(self) -> RunInfo:
        """The caller's description of the run, exactly as given to the writer."""
        g = self.file[fmt.PROVENANCE]
        a = g.attrs
        return RunInfo(
            **{k: fmt.attr_text(a[k]) for k in RunInfo.text_fields()},
            procedure_text=self._text(g, "procedure_text"),
            config_text=self._text(g, "config_text"),
            config_parsed=json.loads(self._text(g, "config_parsed")),
            parameters=json.loads(self._text(g, "parameters")),
            seed=int(a["seed"]) if bool(a["seed_set"]) else None,
            rate_Hz=float(a["rate_Hz"]),
        )

    @staticmethod
    def _text(group: h5py.Group, name: str) -> str:
        return fmt.attr_text(group[name][()])

    @property
    def metadata(self) -> dict[str, Any]:
        """Everything known about the run: root attributes, provenance, libraries, caller's RunInfo."""
        out: dict[str, Any] = {k: _plain(v) for k, v in self.file.attrs.items()}
        out.update(self._status())
        g = self.file[fmt.PROVENANCE]
        out.update({k: _plain(v) for k, v in g.attrs.items() if k not in ("seed", "seed_set")})
        info = self.run_info
        out.update(
            seed=info.seed,
            procedure_text=info.procedure_text,
            config_text=info.config_text,
            config_parsed=info.config_parsed,
            parameters=info.parameters,
        )
        out["libraries"] = {k: _plain(v) for k, v in g[fmt.LIBRARIES].attrs.items()}
        out["complete"] = self.complete
        return out

    def close(self) -> None:
        self.file.close()

    def __enter__(self) -> Log:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _plain(value: Any) -> Any:
    """An attribute value as a plain Python value (str, int, float, bool, list)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, np.ndarray):
        return [_plain(v) for v in value.tolist()] if value.dtype.kind in "OSU" else value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def open_log(path: str | Path) -> Log:
    """Open a rig log for reading (see :class:`Log`)."""
    return Log(path)
