"""Cost of one cycle's limit check: the compiled kernel beside a plain-Python statement of it.

Every detector of the demonstrator's configuration (rig/data/demonstrator.toml) checks the same
rows: a steady running cycle with transducer-like noise on every channel, so nothing fires and
every detector, the oscillation filter included, does its full work. Measured in one run, on one
machine: ``LimitChecker.check_code`` (the kernel through its dispatcher), ``LimitChecker.check``
(what the supervisor calls: the kernel and, on the rare cycles something fires, the Firing
objects) and ``tests/limits_reference.py``'s ReferenceChecker (one detector at a time in
Python), with the ratio of the reference to the kernel. Also the gc-tracked objects a steady
``check_code`` call leaves (expected: none).

    python bench/limits_speed.py           # 20,000 compiled and 2,000 reference cycles
    python bench/limits_speed.py --quick   # a tenth of that
    python bench/limits_speed.py --json    # only the JSON line

The last line is one JSON object. Times are wall-clock medians of repeated runs; on a shared
machine compare the ratio, which is measured in the same run.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the reference statement lives beside the tests that use it

import numpy as np  # noqa: E402
from limits_reference import ReferenceChecker  # noqa: E402

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.supervisor.lifecycle import State  # noqa: E402
from rig.supervisor.limits import LimitChecker, limits_config  # noqa: E402

C = CONTROL_INDEX


def steady_rows(n: int, seed: int = 1) -> np.ndarray:
    """Rows of a steady 20 kN hold while running: noise of the demonstrator's transducers' size."""
    rng = np.random.default_rng(seed)
    rows = np.zeros((n, len(CONTROL_CHANNELS)))
    rows[:, C["time"]] = np.arange(n) * 1e-3
    rows[:, C["seq"]] = np.arange(n)
    rows[:, C["p1"]] = 17.6e6 + rng.normal(0.0, 5e3, n)
    rows[:, C["p2"]] = 10.4e6 + rng.normal(0.0, 5e3, n)
    rows[:, C["dp"]] = rows[:, C["p1"]] - rows[:, C["p2"]]
    rows[:, C["force"]] = 2.8e-3 * rows[:, C["dp"]]
    rows[:, C["force_command"]] = 20000.0
    rows[:, C["supply_pressure"]] = 28e6 + rng.normal(0.0, 5e3, n)
    rows[:, C["velocity"]] = rng.normal(0.0, 1e-3, n)
    rows[:, C["position"]] = rng.normal(0.0, 1e-5, n)
    rows[:, C["period"]] = 1e-3
    rows[:, C["state"]] = State.RUNNING.code
    return rows


def per_call_us(fn, rows: np.ndarray, repeats: int) -> float:
    """Median over ``repeats`` passes of the mean time of one call of ``fn(row)`` over ``rows``."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for r in rows:
            fn(r)
        times.append((time.perf_counter() - t0) / rows.shape[0])
    return statistics.median(times) * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a tenth of the cycles (a few seconds)")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args()
    n_fast, n_ref = (2_000, 200) if args.quick else (20_000, 2_000)
    cfg = load_config()
    specs = limits_config(cfg).detector
    rows = steady_rows(n_fast + 1000)
    warm, rows = rows[:1000], rows[1000:]

    chk = LimitChecker(specs, rate_Hz=cfg.control.rate_Hz)
    ref = ReferenceChecker(specs, rate_Hz=cfg.control.rate_Hz)
    code = State.RUNNING.code
    for r in warm:  # past the filters' settling and the first firings (supply_low and the like)
        chk.check(r, State.RUNNING)
        ref.check(r, State.RUNNING)
    fired = sum(chk.check_code(r, code, 0) for r in rows[:100]) + sum(
        len(ref.check(r, State.RUNNING)) for r in rows[:100]
    )

    kernel_us = per_call_us(lambda r: chk.check_code(r, code, 0), rows, 5)
    check_us = per_call_us(lambda r: chk.check(r, State.RUNNING, 0), rows, 5)
    ref_us = per_call_us(lambda r: ref.check(r, State.RUNNING, 0), rows[:n_ref], 3)

    row = rows[-1].copy()
    made = []
    for calls in (1_000, 11_000):  # the difference is what the calls made, not the loop around them
        gc.collect()
        gc.disable()
        try:
            before = gc.get_count()[0]
            for _ in range(calls):
                chk.check_code(row, code, 0)
            made.append(gc.get_count()[0] - before)
        finally:
            gc.enable()

    out = {
        "bench": "limits_speed",
        "quick": args.quick,
        "detectors": len(specs),
        "oscillation_detectors": sum(1 for d in specs if d.kind == "oscillation"),
        "cycles_compiled": int(rows.shape[0]),
        "cycles_reference": int(min(n_ref, rows.shape[0])),
        "fired_while_measuring": int(fired),
        "kernel_check_code_us": round(kernel_us, 3),
        "check_us": round(check_us, 3),
        "reference_us": round(ref_us, 2),
        "reference_over_kernel": round(ref_us / kernel_us, 1),
        "reference_over_check": round(ref_us / check_us, 1),
        "gc_objects_per_check_code": (made[1] - made[0]) / 10_000,
    }
    if not args.json:
        print(
            f"{len(specs)} detectors: kernel {kernel_us:.2f} us per check_code, {check_us:.2f} us per check; "
            f"Python reference {ref_us:.1f} us ({ref_us / kernel_us:.0f} x the kernel)",
            file=sys.stderr,
        )
    print(json.dumps(out))


if __name__ == "__main__":
    main()
