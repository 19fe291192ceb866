"""The loop's events (rig.stream.Event) as UTF-8 JSON records in a shared ring.

Written by the loop at Python level (events are rare), read by any number of named readers, each
keeping its own place: nobody is waited for, and a reader that falls more than the ring's capacity
behind is told how many events it lost. A record is the JSON object
``{"time_s", "kind", "state", "message", "data"}``. Too large for the ring's record size: refused
with :class:`RecordTooLargeError`, or with ``truncate=True`` kept with ``data`` replaced by
``{"truncated_from_bytes": n}`` and the message shortened until it fits (time, kind, state intact).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

from rig.stream import Event
from rig.supervisor.record_ring import RecordRing, RecordWriter, read_records
from rig.supervisor.rings import RingReader, Start
from rig.supervisor.shared import RecordTooLargeError

DEFAULT_CAPACITY = 1024  # events held for a late or slow reader; a run has tens to hundreds
DEFAULT_RECORD_BYTES = 4096  # one event's JSON; the loop's largest (run end with its limits) is ~1 kB


def _jsonable(value: object) -> Any:
    """JSON for what events carry besides plain types: numpy scalars and arrays, sets; else its repr."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, set | frozenset):
        return sorted(value, key=repr)
    return repr(value)


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False, default=_jsonable).encode("utf-8")


def encode_event(ev: Event, limit: int, truncate: bool = False) -> bytes:
    """The event's record, at most ``limit`` bytes (see the module docstring for the rule)."""
    obj = {
        "time_s": ev.time_s,
        "kind": ev.kind,
        "state": ev.state,
        "message": ev.message,
        "data": ev.data,
        "row": ev.row,
    }
    raw = _dumps(obj)
    if len(raw) <= limit:
        return raw
    if not truncate:
        raise RecordTooLargeError(
            f"event {ev.kind!r} ({ev.message[:60]!r}) is {len(raw)} B as JSON; the event ring holds {limit} B a record"
        )
    full = len(raw)
    obj["data"] = {"truncated_from_bytes": full}
    raw = _dumps(obj)
    message = ev.message
    while len(raw) > limit and message:
        excess = len(raw) - limit
        message = message[: max(0, len(message) - max(excess, 1) - 3)]
        obj["message"] = message + "..."
        raw = _dumps(obj)
    if len(raw) > limit:
        raise RecordTooLargeError(f"event {ev.kind!r}: even truncated it is {len(raw)} B; the ring holds {limit} B")
    return raw


def decode_event(raw: bytes) -> Event:
    obj = json.loads(raw.decode("utf-8"))
    if not isinstance(obj, dict):
        raise ValueError(f"an event record is a JSON object, not {type(obj).__name__}")
    t = obj.get("time_s")
    return Event(
        float("nan") if t is None else float(t),
        str(obj.get("kind", "")),
        str(obj.get("state", "")),
        str(obj.get("message", "")),
        dict(obj.get("data") or {}),
        int(obj.get("row", -1)),
    )


class EventRing:
    """A record ring of events: ``writer()`` for the loop, ``reader(name)`` for anyone else."""

    def __init__(self, ring: RecordRing) -> None:
        self.ring = ring

    @classmethod
    def create(
        cls, capacity: int = DEFAULT_CAPACITY, record_bytes: int = DEFAULT_RECORD_BYTES, name: str | None = None
    ) -> EventRing:
        return cls(RecordRing.create(capacity, record_bytes, slots=0, name=name))

    @classmethod
    def attach(cls, name: str) -> EventRing:
        return cls(RecordRing.attach(name))  # type: ignore[arg-type]

    @property
    def name(self) -> str:
        return self.ring.name

    @property
    def written(self) -> int:
        return self.ring.written

    def writer(self) -> EventWriter:
        return EventWriter(self.ring.record_writer())

    def reader(self, name: str, start: Start = "oldest") -> EventReader:
        """A reader with its own place (default: from the oldest event still held)."""
        return EventReader(self.ring.local_reader(name, start))

    def close(self) -> bool:
        return self.ring.close()

    def unlink(self) -> None:
        self.ring.unlink()


class EventWriter:
    def __init__(self, writer: RecordWriter) -> None:
        self._w = writer

    def put(self, ev: Event, truncate: bool = False) -> int:
        """Append one event; returns the event count. Never waits."""
        return self._w.put(encode_event(ev, self._w.ring.record_bytes, truncate))

    def close(self) -> None:
        self._w.close()


class EventReader:
    def __init__(self, reader: RingReader) -> None:
        self._r = reader
        self.name = reader.name
        self.undecodable = 0

    @property
    def lost(self) -> int:
        return self._r.lost

    @property
    def read_count(self) -> int:
        """Events this reader has consumed (its next event's count)."""
        return self._r.read_count

    @property
    def available(self) -> int:
        return self._r.available

    def read(self, max_events: int | None = None) -> tuple[list[Event], int]:
        """Events in order, and how many were lost just before them (overwritten unread)."""
        payloads, lost = read_records(self._r, max_events)
        events = []
        for raw in payloads:
            try:
                events.append(decode_event(raw))
            except (ValueError, TypeError):
                self.undecodable += 1
        return events, lost

    def wait_readable(self, timeout_s: float) -> bool:
        return self._r.wait_readable(timeout_s)
