"""Every shared segment of one loop process, created together and attached by one name.

A channel set is: the sample ring (one row per cycle), an optional truth ring (the simulator's true
values), the event ring, the command channel (requests and replies), the setpoint ring (front end
-> cycle) and the heartbeat block. Segment names are ``<base>-<part>``; another process attaches
with the base name alone or with the JSON of :meth:`ChannelSet.description`, e.g. from a command line.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from rig.supervisor import command_channel, event_ring
from rig.supervisor.command_channel import CommandChannel
from rig.supervisor.event_ring import EventRing
from rig.supervisor.frames import FRAME_WIDTH
from rig.supervisor.heartbeats import DEFAULT_PARTIES, Heartbeats
from rig.supervisor.rings import RowRing
from rig.supervisor.shared import LAYOUT_VERSION, SegmentLayoutError, SegmentNotFoundError, new_base_name

PARTS = (
    "samples",
    "truth",
    "events",
    "requests",
    "replies",
    "setpoints",
    "heartbeats",
    "status",
    "rec-requests",
    "rec-replies",
    "frames",
)
OPTIONAL_PARTS = ("truth", "status", "rec-requests", "rec-replies", "frames")
SETPOINT_READER = "cycle"  # the compiled cycle's slot on the setpoint ring


@dataclass(frozen=True)
class ChannelSetSpec:
    """Sizes of one loop's segments. Software sizing, not rig physics: the defaults' reasons are
    beside them and in docs/ipc.md."""

    sample_width: int  # values per cycle row (len(rig.channels.CONTROL_CHANNELS))
    setpoint_width: int  # values per setpoint row, as the loop and its procedures agree
    truth_width: int = 0  # 0: no truth ring (hardware backends)
    sample_capacity_rows: int = 32768  # 32.8 s at 1 kHz: a recorder stall of seconds loses nothing
    reader_slots: int = 8  # recorder, tui, api, run, watch and spares
    setpoint_capacity_rows: int = 4096  # 4.1 s of lead at 1 kHz for a paced procedure
    event_capacity: int = event_ring.DEFAULT_CAPACITY
    event_record_bytes: int = event_ring.DEFAULT_RECORD_BYTES
    command_capacity: int = command_channel.DEFAULT_CAPACITY
    command_record_bytes: int = command_channel.DEFAULT_RECORD_BYTES
    parties: tuple[str, ...] = DEFAULT_PARTIES
    status_width: int = 0  # 0: no status ring (the loop's latest state, counters and limit counts)
    recorder_channel: bool = False  # a second command channel: front end -> recorder
    # Requests to the recorder are small (a log's provenance travels in a file the request names);
    # the largest is a close with its acceptance verdicts, some 300 B per segment.
    recorder_capacity: int = 16
    recorder_record_bytes: int = 256 << 10
    # Raw bus frames (a CAN backend's, both directions) for the recorder's bus capture: 0 = no ring.
    # 16384 rows hold about 5 s of the rig's traffic (about 3 frames per 1 kHz cycle).
    frame_capacity: int = 16384


class ChannelSet:
    """The segments of one loop; the creating process owns them (``unlink`` when the loop is done)."""

    def __init__(
        self,
        base: str,
        samples: RowRing,
        truth: RowRing | None,
        events: EventRing,
        commands: CommandChannel,
        setpoints: RowRing,
        heartbeats: Heartbeats,
        owner: bool,
        status: RowRing | None = None,
        recorder: CommandChannel | None = None,
        frames: RowRing | None = None,
    ) -> None:
        self.base = base
        self.samples = samples
        self.truth = truth
        self.events = events
        self.commands = commands
        self.setpoints = setpoints
        self.heartbeats = heartbeats
        self.owner = owner
        self.status = status
        self.recorder = recorder
        self.frames = frames

    @classmethod
    def create(cls, spec: ChannelSetSpec) -> ChannelSet:
        """Create every segment under a fresh ``rig-<pid>-<random>`` base name."""
        for _ in range(8):
            base = new_base_name()
            made: list[Any] = []
            try:
                rows, slots = spec.sample_capacity_rows, spec.reader_slots
                samples = RowRing.create(spec.sample_width, rows, slots, f"{base}-samples")
                made.append(samples)
                truth = None
                if spec.truth_width:
                    truth = RowRing.create(spec.truth_width, rows, slots, f"{base}-truth")
                    made.append(truth)
                events = EventRing.create(spec.event_capacity, spec.event_record_bytes, f"{base}-events")
                made.append(events)
                commands = CommandChannel.create(
                    spec.command_capacity, spec.command_record_bytes, f"{base}-requests", f"{base}-replies"
                )
                made.append(commands)
                setpoints = RowRing.create(spec.setpoint_width, spec.setpoint_capacity_rows, 1, f"{base}-setpoints")
                made.append(setpoints)
                heartbeats = Heartbeats.create(spec.parties, f"{base}-heartbeats")
                made.append(heartbeats)
                status = None
                if spec.status_width:
                    status = RowRing.create(spec.status_width, 4, 0, f"{base}-status")
                    made.append(status)
                recorder = None
                if spec.recorder_channel:
                    recorder = CommandChannel.create(
                        spec.recorder_capacity,
                        spec.recorder_record_bytes,
                        f"{base}-rec-requests",
                        f"{base}-rec-replies",
                    )
                    made.append(recorder)
                frames = None
                if spec.frame_capacity:
                    frames = RowRing.create(FRAME_WIDTH, spec.frame_capacity, 2, f"{base}-frames")
                    made.append(frames)
            except FileExistsError:  # pragma: no cover - a name clash of the random part: try another
                _discard(made)
                continue
            except BaseException:
                _discard(made)
                raise
            return cls(base, samples, truth, events, commands, setpoints, heartbeats, True, status, recorder, frames)
        raise FileExistsError("could not find free shared-memory names for a channel set")  # pragma: no cover

    @classmethod
    def attach(cls, description: str | Mapping[str, Any]) -> ChannelSet:
        """Attach from a base name, the JSON of ``description()``, or that dict."""
        if isinstance(description, str) and description.lstrip().startswith("{"):
            try:
                description = json.loads(description)
            except json.JSONDecodeError as exc:
                raise SegmentLayoutError(f"channel set description is not JSON: {exc}") from exc
        if isinstance(description, str):
            base = description
            names: dict[str, str | None] = {p: f"{base}-{p}" for p in PARTS}
            optional = set(OPTIONAL_PARTS)
        else:
            version = description.get("layout_version")
            if version != LAYOUT_VERSION:
                raise SegmentLayoutError(
                    f"channel set description: layout_version {version!r}, expected {LAYOUT_VERSION}"
                )
            base = str(description["base"])
            names = {p: description["segments"].get(p) for p in PARTS}
            optional = set()
        made: list[Any] = []

        def ring(part: str) -> RowRing:
            r = RowRing.attach(_required(names, part, base))
            made.append(r)
            return r

        try:
            samples = ring("samples")
            truth = None
            if names["truth"] is not None:
                try:
                    truth = ring("truth")
                except SegmentNotFoundError:
                    if "truth" not in optional:
                        raise
            events = EventRing.attach(_required(names, "events", base))
            made.append(events)
            commands = CommandChannel.attach(_required(names, "requests", base), _required(names, "replies", base))
            made.append(commands)
            setpoints = ring("setpoints")
            heartbeats = Heartbeats.attach(_required(names, "heartbeats", base))
            made.append(heartbeats)
            status = None
            if names.get("status") is not None:
                try:
                    status = ring("status")
                except SegmentNotFoundError:
                    if "status" not in optional:
                        raise
            recorder = None
            if names.get("rec-requests") is not None and names.get("rec-replies") is not None:
                try:
                    recorder = CommandChannel.attach(str(names["rec-requests"]), str(names["rec-replies"]))
                except SegmentNotFoundError:
                    if "rec-requests" not in optional:
                        raise
            frames = None
            if names.get("frames") is not None:
                try:
                    frames = ring("frames")
                except SegmentNotFoundError:
                    if "frames" not in optional:
                        raise
        except BaseException:
            for m in made:
                m.close()
            raise
        return cls(base, samples, truth, events, commands, setpoints, heartbeats, False, status, recorder, frames)

    def description(self) -> dict[str, Any]:
        """What another process needs to attach: base and every segment's name."""
        segs = {
            "samples": self.samples.name,
            "truth": None if self.truth is None else self.truth.name,
            "events": self.events.name,
            "requests": self.commands.requests.name,
            "replies": self.commands.replies.name,
            "setpoints": self.setpoints.name,
            "heartbeats": self.heartbeats.name,
            "status": None if self.status is None else self.status.name,
            "rec-requests": None if self.recorder is None else self.recorder.requests.name,
            "rec-replies": None if self.recorder is None else self.recorder.replies.name,
            "frames": None if self.frames is None else self.frames.name,
        }
        return {"base": self.base, "layout_version": LAYOUT_VERSION, "segments": segs}

    def to_json(self) -> str:
        return json.dumps(self.description(), separators=(",", ":"))

    def _parts(self) -> list[Any]:
        parts: list[Any] = [
            self.samples,
            self.truth,
            self.events,
            self.commands,
            self.setpoints,
            self.heartbeats,
            self.status,
            self.recorder,
            self.frames,
        ]
        return [p for p in parts if p is not None]

    def close(self) -> bool:
        """Unmap every segment; False if some view (``header``/``data``) is still held somewhere."""
        return all([p.close() for p in self._parts()])

    def unlink(self) -> None:
        """Remove every segment's name (the owner, once the loop and its readers are done)."""
        for p in self._parts():
            p.unlink()

    def __enter__(self) -> ChannelSet:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
        if self.owner:
            self.unlink()


def _required(names: Mapping[str, str | None], part: str, base: str) -> str:
    name = names.get(part)
    if not name:
        raise SegmentLayoutError(f"channel set {base!r}: no {part} segment in its description")
    return name


def _discard(made: list[Any]) -> None:
    for m in made:
        m.close()
        m.unlink()
