"""Heartbeats of the loop's parties (loop, front end, recorder, ...) in one small shared block.

Each party owns one cache line: its pid, a beat counter, the time of its last beat and of joining
(CLOCK_MONOTONIC ns: one clock for every process on a Linux machine), and a flag set when it left
cleanly, so a watcher can tell a clean exit from a death. A party beats; anyone asks ``age_s`` or
``alive``. The compiled cycle beats with :func:`heartbeat_beat` and the header view.
"""

from __future__ import annotations

import os
import time

import numpy as np
from numba import njit

from rig.supervisor.shared import KIND_HEARTBEATS, NAME_BYTES, Segment, align, decode_name, encode_name, pid_alive

DEFAULT_PARTIES = ("loop", "front", "recorder", "tui", "api", "spare")
B_PARTIES = 8  # line 1: number of parties
PARTY0, PARTY_WORDS = 16, 8  # then one line per party:
P_PID, P_COUNT, P_LAST_NS, P_JOINED_NS, P_LEFT = range(5)


@njit(cache=True, nogil=True)
def heartbeat_beat(hb: np.ndarray, party: int, now_ns: int) -> int:
    """Beat for party index ``party`` from compiled code; returns its beat count."""
    b = PARTY0 + party * PARTY_WORDS
    n = hb[b + P_COUNT] + 1
    hb[b + P_COUNT] = n
    hb[b + P_LAST_NS] = now_ns
    return int(n)


LOCKSTEP_SILENCE_S = 30.0  # a peer's silence that counts as a hang when the loop runs in lockstep


def silence_allowed_s(grace_s: float, pacing: str) -> float:
    """How long a peer (loop, front end, recorder) may be silent before it counts as hung: its
    configured grace when the loop is paced to the wall clock (the rig moves on regardless), and at
    least LOCKSTEP_SILENCE_S in lockstep, where the plant waits for every cycle, so nothing physical
    moves while a peer is kept off the CPU (compiling its kernels, on a loaded machine). A peer whose
    process has ended is seen at once either way."""
    return grace_s if pacing == "paced" else max(grace_s, LOCKSTEP_SILENCE_S)


class Heartbeats:
    """The heartbeat block: fixed party names, chosen at creation."""

    def __init__(self, seg: Segment) -> None:
        self.segment = seg
        n = int(seg.array(np.int64, (PARTY0,), 0)[B_PARTIES])
        seg.expect("header words", int(seg.words[7]), PARTY0 + n * PARTY_WORDS)
        seg.expect("segment bytes", int(seg.words[3]), max(int(seg.words[3]), _nbytes(n)))
        self.header: np.ndarray = seg.array(np.int64, (PARTY0 + n * PARTY_WORDS,), 0)
        names = seg.array(np.uint8, (n, NAME_BYTES), (PARTY0 + n * PARTY_WORDS) * 8)
        self.parties: tuple[str, ...] = tuple(decode_name(names[i]) for i in range(n))
        del names
        self._index = {p: i for i, p in enumerate(self.parties)}
        self._ctr = seg.counters()

    @classmethod
    def create(cls, parties: tuple[str, ...] = DEFAULT_PARTIES, name: str | None = None) -> Heartbeats:
        if len(set(parties)) != len(parties) or not parties:
            raise ValueError(f"heartbeats: parties {parties!r} must be distinct names, at least one")
        raws = [encode_name(p, "heartbeats party") for p in parties]
        n = len(parties)
        hw = PARTY0 + n * PARTY_WORDS
        seg = Segment.create(KIND_HEARTBEATS, _nbytes(n), hw, align(hw * 8 + n * NAME_BYTES), name)
        h = seg.array(np.int64, (hw,), 0)
        h[B_PARTIES] = n
        names = seg.array(np.uint8, (n, NAME_BYTES), hw * 8)
        for i, raw in enumerate(raws):
            names[i, : len(raw)] = np.frombuffer(raw, np.uint8)
        del h, names
        seg.publish()
        return cls(seg)

    @classmethod
    def attach(cls, name: str) -> Heartbeats:
        seg = Segment.attach(name, KIND_HEARTBEATS)
        try:
            return cls(seg)
        except Exception:
            seg.close()
            raise

    @property
    def name(self) -> str:
        return self.segment.name

    def index(self, party: str) -> int:
        try:
            return self._index[party]
        except KeyError:
            known = ", ".join(self.parties)
            raise KeyError(f"heartbeats {self.name!r}: no party {party!r} (parties: {known})") from None

    def _base(self, party: str) -> int:
        return PARTY0 + self.index(party) * PARTY_WORDS

    def join(self, party: str) -> None:
        """Take the party's line for this process and beat once."""
        b = self._base(party)
        now = time.monotonic_ns()
        c = self._ctr
        c[b + P_LEFT] = 0
        c[b + P_PID] = os.getpid()
        c[b + P_JOINED_NS] = now
        c[b + P_COUNT] = 0
        c[b + P_LAST_NS] = now

    def beat(self, party: str) -> int:
        """One beat: counter up, time of the beat stamped. Returns the count."""
        b = self._base(party)
        c = self._ctr
        n = c[b + P_COUNT] + 1
        c[b + P_COUNT] = n
        c[b + P_LAST_NS] = time.monotonic_ns()
        return n

    def leave(self, party: str) -> None:
        """Say this party exited cleanly (``left`` is then True, ``alive`` False)."""
        c = self._ctr
        b = self._base(party)
        c[b + P_LEFT] = 1
        c[b + P_PID] = 0

    def pid(self, party: str) -> int:
        return self._ctr[self._base(party) + P_PID]

    def count(self, party: str) -> int:
        return self._ctr[self._base(party) + P_COUNT]

    def left(self, party: str) -> bool:
        return self._ctr[self._base(party) + P_LEFT] != 0

    def age_s(self, party: str, now_ns: int | None = None) -> float:
        """Seconds since the party's last beat (infinite if it never beat)."""
        last = self._ctr[self._base(party) + P_LAST_NS]
        if last == 0:
            return float("inf")
        return ((time.monotonic_ns() if now_ns is None else now_ns) - last) / 1e9

    def alive(self, party: str, timeout_s: float) -> bool:
        """Beat within ``timeout_s`` and its process exists (a zombie or a clean leave is not alive)."""
        return self.age_s(party) <= timeout_s and pid_alive(self.pid(party))

    def close(self) -> bool:
        self._ctr.release()
        del self.header
        return self.segment.close()

    def unlink(self) -> None:
        self.segment.unlink()


def _nbytes(n: int) -> int:
    hw = PARTY0 + n * PARTY_WORDS
    return align(hw * 8 + n * NAME_BYTES)
