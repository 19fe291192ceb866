"""Log writer speed: sustained rows/s for 32 channels, and the writer's CPU share at 1 kHz.

    python bench/log_throughput.py [--quick] [--json] [--seconds S]

1. Throughput: a producer hands the writer 1024-row blocks of 32 realistic channels (sines,
   noise, 16-bit quantised measurements) as fast as the writer takes them (it waits only when
   the writer's queue is deep, so nothing is dropped); rows/s counts from the first block to
   the closed file. Target >= 200,000 rows/s. Measured with the default settings (gzip level
   1, 2 compression threads) and, for reference, with compression in the writer thread only.
2. CPU share: the supervisor's real channel set (control + truth) at 1 kHz, one row per block
   (the worst case for per-item overhead), paced by the wall clock. The writer's CPU time is
   its thread's time.thread_time() plus that of the compression threads. Target < 2 % of a core.
3. Check: how fast a reader checks the throughput log's chunks against their Fletcher-32 and its
   metadata against the checksums written at close (``Log.problems``, what ``rig log info`` does).

The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS, Channel  # noqa: E402
from rig.logs import LoggingSettings, LogWriter, RunInfo  # noqa: E402
from rig.stream import SampleBlock  # noqa: E402

N_CHANNELS = 32
BLOCK_ROWS = 1024


def realistic_blocks(n_blocks: int, width: int, seed: int = 1) -> list[np.ndarray]:
    """Blocks of plausible rig signals: sines with noise, half of them quantised like 16-bit ADC values."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_blocks * BLOCK_ROWS) / 1000.0
    data = np.empty((t.size, width))
    data[:, 0] = t
    for j in range(1, width):
        amp = 10.0 ** rng.uniform(-3, 5)
        col = amp * np.sin(2 * np.pi * rng.uniform(0.1, 20.0) * t + rng.uniform(0, 6.3))
        col += rng.normal(0.0, amp * 1e-3, t.size)
        if j % 2:
            lsb = amp * 4 / 65536
            col = np.round(col / lsb) * lsb
        data[:, j] = col
    return [data[i * BLOCK_ROWS : (i + 1) * BLOCK_ROWS] for i in range(n_blocks)]


def throughput(directory: Path, seconds: float, settings: LoggingSettings, name: str) -> dict[str, float]:
    channels = (Channel("time", "s", "Run time"),) + tuple(
        Channel(f"ch{j:02d}", "1", f"bench channel {j}") for j in range(1, N_CHANNELS)
    )
    pool = realistic_blocks(64, N_CHANNELS)
    path = directory / f"{name}.h5"
    w = LogWriter(path, RunInfo(test_name="bench throughput"), channels=channels, settings=settings)
    w.start()
    rows = 0
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < seconds:
        block = pool[k % len(pool)].copy()
        block[:, 0] = (rows + np.arange(BLOCK_ROWS)) / 1000.0
        w.submit(SampleBlock(block))
        rows += BLOCK_ROWS
        k += 1
        while w.queued > 32:  # back-pressure: measure the writer, not the queue bound
            time.sleep(0.0005)
    w.close("completed", "bench")
    elapsed = time.perf_counter() - t0
    size = path.stat().st_size
    check = check_speed(path) if hasattr(LogWriter, "failure") else {}  # this tree's logs carry checksums
    return {
        **check,
        "rows_per_s": rows / elapsed,
        "MB_per_s": rows * N_CHANNELS * 8 / elapsed / 1e6,
        "compression_ratio": size / (rows * N_CHANNELS * 8),
        "dropped_blocks": w.dropped_blocks,
        "rows": rows,
        "writer_cpu_s": w.cpu_time_s,
        "elapsed_s": elapsed,
    }


def check_speed(path: Path) -> dict[str, float]:
    """Seconds and MB/s (of the file) to check every chunk and the metadata of a closed log."""
    from rig.logs import open_log

    t0, c0 = time.perf_counter(), time.process_time()
    with open_log(path) as log:
        problems = log.problems
    elapsed = time.perf_counter() - t0
    return {
        "check_s": elapsed,
        "check_cpu_s": time.process_time() - c0,
        "check_MB_per_s": path.stat().st_size / elapsed / 1e6,
        "check_problems": len(problems),
    }


def cpu_share_1kHz(directory: Path, seconds: float, settings: LoggingSettings) -> dict[str, float]:
    nc, nt = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
    base = realistic_blocks(4, nc + nt, seed=2)
    data = np.concatenate(base)
    w = LogWriter(
        directory / "rate.h5",
        RunInfo(test_name="bench 1 kHz"),
        channels=CONTROL_CHANNELS,
        truth_channels=TRUTH_CHANNELS,
        settings=settings,
    )
    w.start()
    period = 1e-3
    n_rows = int(seconds / period)
    cpu0, p0 = w.cpu_time_s, time.process_time()
    t0 = time.perf_counter()
    i = 0
    while i < n_rows:
        due = min(n_rows, int((time.perf_counter() - t0) / period) + 1)
        while i < due:  # one row per block, as a supervisor publishing every cycle
            row = data[i % len(data)]
            block = row[None, :nc].copy()
            block[0, 0] = i * period
            w.submit(SampleBlock(block, row[None, nc:].copy()))
            i += 1
        time.sleep(max(0.0, t0 + i * period - time.perf_counter()))
    elapsed = time.perf_counter() - t0
    w.close("completed", "bench")
    return {
        "cpu_share_percent": 100.0 * (w.cpu_time_s - cpu0) / elapsed,
        "process_cpu_share_percent": 100.0 * (time.process_time() - p0) / elapsed,
        "rows": n_rows,
        "dropped_blocks": w.dropped_blocks,
        "elapsed_s": elapsed,
        "columns": nc + nt,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (about 6 s in all)")
    ap.add_argument("--seconds", type=float, help="length of each measurement (default 10, quick 2)")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args(argv)
    seconds = args.seconds or (2.0 if args.quick else 10.0)
    default = LoggingSettings()
    with tempfile.TemporaryDirectory(prefix="rig-log-bench-") as tmp:
        d = Path(tmp)
        fast = throughput(d, seconds, default, "threads")
        inline = throughput(d, seconds / 2, replace(default, compress_threads=0), "inline")
        rate = cpu_share_1kHz(d, seconds, default)
    if not args.json:
        print(
            f"throughput, {N_CHANNELS} channels: {fast['rows_per_s']:,.0f} rows/s ({fast['MB_per_s']:.0f} MB/s raw, "
            f"stored {fast['compression_ratio']:.2f} of raw); compression in the writer thread only: "
            f"{inline['rows_per_s']:,.0f} rows/s"
        )
        print(
            f"1 kHz, {rate['columns']} columns, one row per block: writer CPU {rate['cpu_share_percent']:.2f} % of "
            f"one core (whole process incl. producer {rate['process_cpu_share_percent']:.1f} %)"
        )
        if "check_s" in fast:
            print(
                f"check of the {fast['rows']:,} row log (every chunk's Fletcher-32, metadata digests): "
                f"{fast['check_s']:.2f} s, {fast['check_MB_per_s']:.0f} MB/s of file, {fast['check_problems']} problems"
            )
    result = {
        "bench": "log_throughput",
        "quick": args.quick,
        "seconds": seconds,
        "channels": N_CHANNELS,
        "rows_per_s": round(fast["rows_per_s"]),
        "rows_per_s_target": 200_000,
        "rows_per_s_inline_compression": round(inline["rows_per_s"]),
        "rows_per_writer_cpu_s": round(fast["rows"] / fast["writer_cpu_s"]),  # independent of other load
        "raw_MB_per_s": round(fast["MB_per_s"], 1),
        "stored_fraction": round(fast["compression_ratio"], 3),
        "cpu_share_1kHz_percent": round(rate["cpu_share_percent"], 3),
        "cpu_share_target_percent": 2.0,
        "process_cpu_share_1kHz_percent": round(rate["process_cpu_share_percent"], 2),
        "dropped_blocks": fast["dropped_blocks"] + inline["dropped_blocks"] + rate["dropped_blocks"],
        "check_MB_per_s": round(fast["check_MB_per_s"], 1) if "check_MB_per_s" in fast else None,
        "check_cpu_s_per_GB": round(fast["check_cpu_s"] / (fast["rows"] * N_CHANNELS * 8 / 1e9), 3)
        if "check_cpu_s" in fast
        else None,
        "settings": {
            "compression": default.compression,
            "level": default.compression_level,
            "compress_threads": default.compress_threads,
            "chunk_rows": default.chunk_rows,
            "flush_interval_s": default.flush_interval_s,
        },
    }
    result["ok"] = (
        result["rows_per_s"] >= 200_000 and result["cpu_share_1kHz_percent"] < 2.0 and result["dropped_blocks"] == 0
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
