"""The [logging] table: how the HDF5 writer (rig.logs) buffers, flushes and compresses.

Every key has a default here, so a configuration file without the table still loads; the
demonstrator file spells them out. The queue and chunk sizes are bounded so that neither can
take more than a few hundred megabytes (the queue's bytes are checked with [supervisor]'s
block_rows in rig.config.model).
"""

from __future__ import annotations

from dataclasses import dataclass

from rig.config.schema import q


@dataclass(frozen=True)
class LoggingSettings:
    flush_interval_s: float = q(
        "s", "Longest time between flushes to disk: a crash loses at most this", 0.01, 1.0, default=0.5
    )
    poll_interval_s: float = q(
        "s", "How often the writer thread drains its queue (it never waits on the loop)", 0.001, 0.5, default=0.05
    )
    queue_blocks: int = q(
        "",
        "Sample blocks the writer's queue holds; beyond, blocks are dropped, counted and recorded as an overflow event",
        4,
        1_000_000,
        default=4096,
    )
    chunk_rows: int = q(
        "", "Rows per HDF5 chunk (a chunk holds every channel of those rows)", 16, 131_072, default=1024
    )
    compression: str = q(
        "",
        "Chunk compression: gzip (with byte shuffle, readable everywhere) or none",
        choices=("gzip", "none"),
        default="gzip",
    )
    compression_level: int = q("", "gzip level: 1 fastest, 9 smallest", 1, 9, default=1)
    deflate_strategy: str = q(
        "",
        "rle: run-length matches only, about twice as fast for a percent or two "
        "more bytes; default: zlib's usual matching (both are plain deflate)",
        choices=("rle", "default"),
        default="rle",
    )
    compress_threads: int = q(
        "", "Threads compressing chunks in parallel; 0 compresses in the writer thread", 0, 16, default=2
    )
    on_failure: str = q(
        "",
        "What the rig does when the log is lost (disk full, I/O error), within one flush interval: stop "
        "(ramp to zero and de-energise, as the operator's stop), trip (emergency stop) or indicate (run on, "
        "unrecorded); the test ends as failed whichever is chosen",
        choices=("stop", "trip", "indicate"),
        default="stop",
    )
    bus_capture: str = q(
        "",
        "Raw CAN traffic beside the log: none, blf or asc (<log>.blf / <log>.asc)",
        choices=("none", "blf", "asc"),
        default="none",
    )
