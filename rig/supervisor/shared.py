"""Named shared-memory segments with a checked header: what the loop process and its peers map.

Every segment starts with the same eight int64 words (magic, layout version, kind, size, creator
pid, creation time, data offset, header words) so a process attaching by name can tell at once
whether it found the segment it expects; a mismatch is a :class:`SegmentLayoutError` naming the
segment. Names are ``rig-<creator pid>-<8 hex>[-<part>]``, so :func:`remove_stale_segments` can
remove what a crashed creator left in /dev/shm.

Python 3.11's ``SharedMemory`` registers every segment it opens with the process's resource
tracker, which unlinks it (with a warning) when that process exits: a reader that attaches and
exits would destroy the loop's segment. Every process here, creator included, unregisters right
after opening; the owner unlinks explicitly (``unlink``), and a creator that died without doing so
is cleaned up by :func:`remove_stale_segments`. On Python 3.13+ ``track=False`` does the same.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import secrets
import sys
import threading
import time
import weakref
from collections.abc import Iterator
from multiprocessing import resource_tracker
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path

import numpy as np

from rig.errors import RigError

PREFIX = "rig-"
MAGIC = 0x52_49_47_53_48_4D_30_31  # b"RIGSHM01" read big-endian: the same in every rig segment
LAYOUT_VERSION = 1
KIND_NAMES = {1: "row ring", 2: "record ring", 3: "heartbeat block"}
KIND_ROW_RING, KIND_RECORD_RING, KIND_HEARTBEATS = 1, 2, 3

# The common header: int64 words 0..7 of every segment (one cache line).
H_MAGIC, H_VERSION, H_KIND, H_BYTES, H_CREATOR_PID, H_CREATED_NS, H_DATA_OFFSET, H_HEADER_WORDS = range(8)
COMMON_WORDS = 8
CACHE_LINE_BYTES = 64
NAME_BYTES = 32  # a reader's or party's name: UTF-8, at most 31 bytes, zero padded

SHM_DIR = Path("/dev/shm")  # where Linux keeps POSIX shared memory (glibc's shm_open)
_NAME_RE = re.compile(r"^rig-(\d+)-[0-9a-f]{8}(?:-[a-z0-9]+)?$")
_TRACK_PARAM = sys.version_info >= (3, 13)


class SharedMemoryError(RigError, OSError):
    """A shared-memory segment of the loop's transport could not be created, attached or used."""


class SegmentNotFoundError(SharedMemoryError, FileNotFoundError):
    """No segment of that name exists (the loop process is not running, or was cleaned up)."""


class SegmentExistsError(SharedMemoryError, FileExistsError):
    """A segment of that name already exists (a clash of the random part, or a name reused)."""


class SegmentLayoutError(SharedMemoryError, ValueError):
    """A segment exists but is not the rig segment expected: wrong magic, version, kind or sizes."""


class RingSlotError(SharedMemoryError, RuntimeError):
    """A ring's reader slot (or its writer role) is held by another live process, or all slots are used."""


class RecordTooLargeError(SharedMemoryError, ValueError):
    """An event or command record does not fit the ring's fixed record size."""


class ChannelFullError(SharedMemoryError, BlockingIOError):
    """The command channel holds as many unread requests as it can: the loop is not draining it."""


def align(nbytes: int, to: int = CACHE_LINE_BYTES) -> int:
    return -(-nbytes // to) * to


def new_base_name() -> str:
    """A fresh segment name: the ``rig-`` prefix, this process's pid and a random part."""
    return f"{PREFIX}{os.getpid()}-{secrets.token_hex(4)}"


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (a killed child not yet reaped).

    The loop asks every few cycles, so the /proc stat file is read with plain os calls (~2.6 us;
    through pathlib it was ~15 us). Not kept open between looks: a descriptor held for ever could
    be closed under it by another part of the process and its number given to another file."""
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # exists, owned by someone else
    try:
        fd = os.open(f"/proc/{pid}/stat", os.O_RDONLY)
    except OSError:
        return True  # no procfs (or reaped just now: the next look says so): os.kill is all we know
    try:
        stat = os.read(fd, 1024)
    except OSError:
        return False  # the process went as its file was read
    finally:
        os.close(fd)
    return stat[stat.rfind(b")") + 2 :][:1] not in (b"Z", b"X")


def encode_name(name: str, source: str) -> bytes:
    raw = name.encode("utf-8")
    if not name or len(raw) >= NAME_BYTES:
        raise ValueError(f"{source}: name {name!r} must be 1 to {NAME_BYTES - 1} bytes of UTF-8")
    return raw


def decode_name(raw: np.ndarray) -> str:
    return bytes(raw).split(b"\0", 1)[0].decode("utf-8", errors="replace")


class _SharedMemory(SharedMemory):
    """SharedMemory that never unmaps under a live numpy view.

    numpy takes the mmap itself as an array's base and does not hold a buffer export, so
    ``SharedMemory.close`` (``mmap.close``) would unmap memory that views still point to and a later
    access would crash the process. Here ``close`` only drops this object's references (and the
    descriptor): the mapping goes when its last view does. Uses the base class's ``_buf``, ``_mmap``
    and ``_fd``, unchanged from Python 3.8 to 3.13.
    """

    def close(self) -> None:
        if self._buf is not None:  # type: ignore[has-type]
            self._buf.release()  # type: ignore[has-type]
            self._buf = None
        self._mmap = None
        if getattr(self, "_fd", -1) >= 0:
            os.close(self._fd)
            self._fd = -1

    def __del__(self) -> None:
        with contextlib.suppress(OSError, BufferError):
            self.close()


_UNTRACKED = threading.Lock()


def _no_register(name: str, rtype: str) -> None:
    """Stands in for resource_tracker.(un)register while a segment is opened: nothing to track."""


def _open(name: str, create: bool, size: int) -> SharedMemory:
    """Open a segment untracked: Python 3.11's SharedMemory registers every segment with the process's
    resource tracker, which would unlink it when this process exits (and starting the tracker spawns a
    process that needs a real stderr, which a terminal UI has replaced). Unlinking is explicit here."""
    if _TRACK_PARAM:
        return _SharedMemory(name=name, create=create, size=size, track=False)  # type: ignore[call-arg]
    with _UNTRACKED:  # a failed creation unlinks, which unregisters: neither may reach the tracker
        register, unregister = resource_tracker.register, resource_tracker.unregister
        resource_tracker.register = resource_tracker.unregister = _no_register  # type: ignore[assignment]
        try:
            return _SharedMemory(name=name, create=create, size=size)
        finally:
            resource_tracker.register, resource_tracker.unregister = register, unregister  # type: ignore[assignment]


class Segment:
    """One named shared-memory block with the common header; its creator owns unlinking it."""

    def __init__(self, shm: SharedMemory, owner: bool) -> None:
        self._shm: SharedMemory | None = shm
        self.name: str = shm.name
        self.size: int = shm.size
        self.owner = owner
        self.words = np.ndarray((COMMON_WORDS,), np.int64, buffer=shm.buf)

    # -- creation and attachment -------------------------------------------------------------
    @classmethod
    def create(cls, kind: int, nbytes: int, header_words: int, data_offset: int, name: str | None = None) -> Segment:
        """Create a zeroed segment of ``nbytes``; the caller fills its header, then calls ``publish``."""
        nbytes = align(nbytes, 8)
        for _ in range(8):
            try_name = name or new_base_name()
            try:
                shm = _open(try_name, True, nbytes)
            except FileExistsError:
                if name is not None:
                    raise SegmentExistsError(f"shared-memory segment {name!r} already exists") from None
                continue
            except OSError as exc:
                raise SharedMemoryError(f"cannot create segment {try_name!r} of {nbytes} B: {exc}") from exc
            seg = cls(shm, owner=True)
            w = seg.words
            w[H_VERSION], w[H_KIND], w[H_BYTES] = LAYOUT_VERSION, kind, nbytes
            w[H_CREATOR_PID], w[H_CREATED_NS] = os.getpid(), time.time_ns()
            w[H_DATA_OFFSET], w[H_HEADER_WORDS] = data_offset, header_words
            return seg
        raise SharedMemoryError("could not find a free shared-memory segment name")  # pragma: no cover

    def publish(self) -> None:
        """Write the magic number, last: an attacher never accepts a half-initialised segment."""
        self.words[H_MAGIC] = MAGIC

    @classmethod
    def attach(cls, name: str, kind: int) -> Segment:
        """Map an existing segment by name, checking magic, version, kind and size."""
        try:
            shm = _open(name, False, 0)
        except FileNotFoundError:
            raise SegmentNotFoundError(f"shared-memory segment {name!r} does not exist") from None
        except (OSError, ValueError) as exc:
            raise SegmentLayoutError(f"shared-memory segment {name!r} cannot be mapped: {exc}") from exc
        if shm.size < COMMON_WORDS * 8:
            shm.close()
            raise SegmentLayoutError(f"shared-memory segment {name!r} is {shm.size} B, too small for a rig header")
        seg = cls(shm, owner=False)
        try:
            seg._check(kind)
        except SegmentLayoutError:
            seg.close()
            raise
        return seg

    def _check(self, kind: int) -> None:
        w = self.words
        magic, version, got_kind, nbytes = (int(w[i]) for i in (H_MAGIC, H_VERSION, H_KIND, H_BYTES))
        where = f"shared-memory segment {self.name!r}"
        if magic == 0:
            raise SegmentLayoutError(f"{where}: header not initialised (its creator is still writing it, or died)")
        if magic != MAGIC:
            raise SegmentLayoutError(f"{where}: magic {magic:#x} is not a rig segment's ({MAGIC:#x})")
        if version != LAYOUT_VERSION:
            raise SegmentLayoutError(f"{where}: layout version {version}, this program reads {LAYOUT_VERSION}")
        if got_kind != kind:
            raise SegmentLayoutError(
                f"{where}: is a {KIND_NAMES.get(got_kind, f'kind {got_kind}')}, expected a {KIND_NAMES[kind]}"
            )
        if nbytes > self.size or int(w[H_DATA_OFFSET]) > nbytes or int(w[H_HEADER_WORDS]) * 8 > nbytes:
            raise SegmentLayoutError(
                f"{where}: header says {nbytes} B with data at {int(w[H_DATA_OFFSET])} B, mapped size is {self.size} B"
            )

    def expect(self, field: str, got: int, want: int | None) -> None:
        """Raise a SegmentLayoutError naming the segment if a kind-specific size differs from ``want``."""
        if want is not None and got != want:
            raise SegmentLayoutError(f"shared-memory segment {self.name!r}: {field} is {got}, expected {want}")

    # -- views ---------------------------------------------------------------------------------
    def array(self, dtype: type | np.dtype, shape: tuple[int, ...], offset: int) -> np.ndarray:
        """A numpy view of the segment (no copy); drop every view before ``close`` unmaps it."""
        if self._shm is None:
            raise SharedMemoryError(f"shared-memory segment {self.name!r} is closed")
        return np.ndarray(shape, dtype, buffer=self._shm.buf, offset=offset)

    def counters(self) -> memoryview:
        """The header as a memoryview of int64: the cheapest way to read a counter from Python."""
        if self._shm is None:
            raise SharedMemoryError(f"shared-memory segment {self.name!r} is closed")
        return self._shm.buf.cast("q")

    @contextlib.contextmanager
    def locked(self) -> Iterator[None]:
        """Hold an advisory lock on the segment across processes (flock on /dev/shm/<name>).

        Taken only for rare bookkeeping (claiming a reader slot); released if the holder dies.
        Without /dev/shm (not Linux) there is no lock and concurrent claims may race.
        """
        path = SHM_DIR / self.name
        try:
            fd = os.open(path, os.O_RDWR)
        except OSError:
            yield
            return
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            yield
        finally:
            os.close(fd)  # closing the descriptor releases the lock

    # -- end of life ---------------------------------------------------------------------------
    def close(self) -> bool:
        """Let go of the mapping. True if it is unmapped now; False if views (numpy arrays taken
        from ``array``, memoryviews from ``counters``) are still alive: it lasts until the last goes."""
        shm, self._shm = self._shm, None
        self.words = np.zeros(COMMON_WORDS, np.int64)  # our own view goes first
        if shm is None:
            return True
        mapping = weakref.ref(shm._mmap)  # type: ignore[attr-defined]
        shm.close()
        del shm
        return mapping() is None

    def unlink(self) -> None:
        """Remove the name (mappings stay valid until closed). Only the owner should call this."""
        remove_segment(self.name)

    @property
    def closed(self) -> bool:
        return self._shm is None


def remove_segment(name: str) -> bool:
    """Unlink one segment by name without touching any resource tracker; False if it was gone."""
    try:
        import _posixshmem  # the call SharedMemory.unlink makes, without its tracker bookkeeping

        _posixshmem.shm_unlink("/" + name.lstrip("/"))
        return True
    except FileNotFoundError:
        return False
    except (ImportError, OSError):
        try:
            (SHM_DIR / name).unlink()
        except FileNotFoundError:
            return False
        return True


def creator_pid(name: str) -> int | None:
    """The creating pid a rig segment's name carries, or None for a name that is not a rig segment's."""
    m = _NAME_RE.match(name)
    return int(m.group(1)) if m else None


def remove_stale_segments() -> list[str]:
    """Unlink every ``rig-*`` segment in /dev/shm whose creating process is gone; return their names.

    Run it when a front end starts: a creator killed before ``unlink`` leaves its segments behind.
    """
    removed: list[str] = []
    try:
        entries = sorted(p.name for p in SHM_DIR.iterdir())
    except FileNotFoundError:
        return removed
    for name in entries:
        pid = creator_pid(name)
        if pid is None or pid_alive(pid):
            continue
        if remove_segment(name):
            removed.append(name)
    return removed
