"""Operator commands front end -> loop, and the loop's replies, over two shared record rings.

A request is ``{"id", "command", "payload"}`` (UTF-8 JSON), a reply ``{"id", "accepted", "message"}``.
The loop (:class:`CommandServer`) checks for requests at the start of every cycle without blocking:
``pending`` compares two counters in the header, so an empty check costs about 0.1 us.
The front end (:class:`CommandClient`) gets a :class:`concurrent.futures.Future` per request; it is
resolved by whichever front-end thread calls ``poll``: its result is the acceptance message, or it
raises :class:`~rig.errors.TransitionError` with the loop's refusal, as the in-process operator does.

Threading rule: one front-end process writes requests. Several of its threads may ``send`` and
``poll``; the client serialises them with its own locks. Requests are never overwritten unread (the
loop's slot is a blocking reader, so a full channel is a :class:`ChannelFullError` at ``send``);
replies are never waited for by the loop: a front end that stops polling loses replies (counted in
``lost_replies``), and its futures for them stay pending until ``fail_pending``.
"""

from __future__ import annotations

import itertools
import json
import os
import threading
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from rig.errors import TransitionError
from rig.supervisor.record_ring import RecordRing, read_records
from rig.supervisor.ring_kernels import S_READ, SLOT0, SLOT_WORDS, W_WRITTEN
from rig.supervisor.shared import ChannelFullError, RecordTooLargeError

DEFAULT_CAPACITY = 64  # requests in flight; an operator sends a handful a second at most
DEFAULT_RECORD_BYTES = 2048  # a request's JSON; payloads are small (a procedure travels as its path)
LOOP_READER = "loop"


@dataclass(frozen=True, slots=True)
class CommandRequest:
    id: int
    command: str
    payload: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class CommandReply:
    id: int
    accepted: bool
    message: str


def _dumps(obj: dict[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


class CommandChannel:
    """The two rings of one loop's command channel."""

    def __init__(self, requests: RecordRing, replies: RecordRing) -> None:
        self.requests = requests
        self.replies = replies

    @classmethod
    def create(
        cls,
        capacity: int = DEFAULT_CAPACITY,
        record_bytes: int = DEFAULT_RECORD_BYTES,
        requests_name: str | None = None,
        replies_name: str | None = None,
    ) -> CommandChannel:
        requests = RecordRing.create(capacity, record_bytes, slots=1, name=requests_name)
        try:
            replies = RecordRing.create(capacity, record_bytes, slots=0, name=replies_name)
        except Exception:
            requests.close()
            requests.unlink()
            raise
        return cls(requests, replies)

    @classmethod
    def attach(cls, requests_name: str, replies_name: str) -> CommandChannel:
        requests = RecordRing.attach(requests_name)
        try:
            replies = RecordRing.attach(replies_name)
        except Exception:
            requests.close()
            raise
        return cls(requests, replies)  # type: ignore[arg-type]

    def server(self) -> CommandServer:
        """The loop's end (one per channel)."""
        return CommandServer(self)

    def client(self) -> CommandClient:
        """The front end's end (one per channel; share it between threads)."""
        return CommandClient(self)

    def close(self) -> bool:
        return all([self.requests.close(), self.replies.close()])

    def unlink(self) -> None:
        self.requests.unlink()
        self.replies.unlink()


class CommandServer:
    """The loop's end: drain requests each cycle, reply to each. Never blocks."""

    def __init__(self, channel: CommandChannel) -> None:
        self._reader = channel.requests.reader(LOOP_READER, blocking=True, start="oldest")
        assert self._reader.slot is not None
        self._ctr = channel.requests._ctr
        self._read_word = SLOT0 + self._reader.slot * SLOT_WORDS + S_READ
        self._replies = channel.replies.record_writer()
        self.undecodable = 0  # requests that were not valid JSON of a request (a front-end bug)

    @property
    def pending(self) -> bool:
        """Whether a request is waiting: two counters compared, nothing else."""
        return self._ctr[W_WRITTEN] != self._ctr[self._read_word]

    def drain(self) -> list[CommandRequest]:
        """Every waiting request, oldest first (an empty list at the cost of ``pending``)."""
        if self._ctr[W_WRITTEN] == self._ctr[self._read_word]:
            return []
        payloads, _lost = read_records(self._reader)  # requests are never overwritten unread
        out = []
        for raw in payloads:
            try:
                obj = json.loads(raw.decode("utf-8"))
                if not isinstance(obj, dict):
                    raise TypeError("a request is a JSON object")
                out.append(CommandRequest(int(obj["id"]), str(obj["command"]), dict(obj.get("payload") or {})))
            except (ValueError, TypeError, KeyError):
                self.undecodable += 1
        return out

    def reply(self, request_id: int, accepted: bool, message: str) -> None:
        """Answer a request; never waits (a front end not polling loses replies, and counts them)."""
        obj = {"id": request_id, "accepted": bool(accepted), "message": message}
        raw = _dumps(obj)
        limit = self._replies.ring.record_bytes
        while len(raw) > limit and obj["message"]:  # a reply must arrive: cut the message, not the verdict
            text = str(obj["message"]).removesuffix("...")
            obj["message"] = text[: max(0, len(text) - (len(raw) - limit) - 3)] + "..."
            if not text:
                obj["message"] = ""
            raw = _dumps(obj)
        self._replies.put(raw)

    def close(self) -> None:
        self._reader.close()
        self._replies.close()


class CommandClient:
    """The front end's end: ``send`` returns a Future, ``poll`` resolves them from the replies."""

    def __init__(self, channel: CommandChannel) -> None:
        self._channel = channel
        self._writer = channel.requests.record_writer()
        self._replies = channel.replies.local_reader("front", start="next")
        self._futures: dict[int, Future[str]] = {}
        self._send_lock = threading.Lock()
        self._poll_lock = threading.Lock()
        self._futures_lock = threading.Lock()
        self._ids = itertools.count(1)
        self._id_base = os.getpid() << 32  # ids of a restarted front end never meet its predecessor's
        self.lost_replies = 0
        self.undecodable = 0
        # Replies that answer no request (a server's own notice, such as the recorder's "log lost"):
        # kept here, and handed to ``on_notice`` in the polling thread when it is set.
        self.notices: list[CommandReply] = []
        self.on_notice: Callable[[CommandReply], None] | None = None

    def send(self, command: str, payload: dict[str, Any] | None = None) -> Future[str]:
        """Queue a request for the loop; its Future resolves when a ``poll`` sees the reply."""
        with self._send_lock:
            request_id = self._id_base + next(self._ids)
            raw = _dumps({"id": request_id, "command": command, "payload": payload or {}})
            limit = self._channel.requests.record_bytes
            if len(raw) > limit:
                raise RecordTooLargeError(f"command {command!r}: request of {len(raw)} B exceeds the {limit} B record")
            requests = self._channel.requests
            if requests.written - requests._ctr[SLOT0 + S_READ] >= requests.capacity:  # the loop's slot is 0
                raise ChannelFullError(
                    f"command channel {self._channel.requests.name!r}: {self._channel.requests.capacity} requests "
                    f"unread; the loop is not draining it"
                )
            fut: Future[str] = Future()
            with self._futures_lock:
                self._futures[request_id] = fut
            self._writer.put(raw)
        return fut

    @property
    def pending(self) -> int:
        """Requests sent whose reply has not been seen."""
        return len(self._futures)

    def poll(self, timeout_s: float = 0.0) -> int:
        """Resolve the futures of every reply that arrived (waiting up to ``timeout_s`` for one);
        returns how many were resolved. Callbacks of the futures run in this thread."""
        with self._poll_lock:
            if timeout_s > 0:
                self._replies.wait_readable(timeout_s)
            payloads, lost = read_records(self._replies)
            self.lost_replies += lost
            resolved = []
            notices = []
            for raw in payloads:
                try:
                    obj = json.loads(raw.decode("utf-8"))
                    if not isinstance(obj, dict):
                        raise TypeError("a reply is a JSON object")
                    reply = CommandReply(int(obj["id"]), bool(obj["accepted"]), str(obj["message"]))
                except (ValueError, TypeError, KeyError):
                    self.undecodable += 1
                    continue
                with self._futures_lock:
                    fut = self._futures.pop(reply.id, None)
                if fut is not None:
                    resolved.append((fut, reply))
                else:
                    notices.append(reply)
            self.notices.extend(notices)
        for reply in notices:
            if self.on_notice is not None:
                self.on_notice(reply)
        for fut, reply in resolved:
            if reply.accepted:
                fut.set_result(reply.message)
            else:
                fut.set_exception(TransitionError(reply.message))
        return len(resolved)

    def fail_pending(self, exc: BaseException) -> int:
        """Fail every unresolved future with ``exc`` (the loop died); returns how many."""
        with self._futures_lock:
            futures, self._futures = list(self._futures.values()), {}
        for fut in futures:
            fut.set_exception(exc)
        return len(futures)

    def close(self) -> None:
        self._writer.close()
