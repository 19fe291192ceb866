"""Timing of the supervisor's 1 kHz loop paced to the wall clock, on the simulated rig.

    python bench/loop_timing.py [--quick] [--seconds 60] [--cpu N] [--no-rt] [--spin-us 50]
                                [--no-stall-trip]

Runs the paper's curve case (33 kN with a +/-12.5 mm, 1 Hz bogie disturbance, speed
compensation on) through ``Supervisor(realtime=True)`` for 60 s of wall time (3 s with --quick):
the full cycle (simulator, force law, limits, stream) paced by rig.supervisor.pacing to absolute deadlines,
with a subscriber draining the stream on another thread as the logger would. Figures are for the
cycles from arming on (the warm-up in ready is reported apart). Prints the period,
lateness and compute-time percentiles, the largest lateness, overruns, what real-time settings
the OS granted, and one JSON object on the last line. Target (issue 3): p99 lateness under
200 us and no overrun over 1 ms on the 2-core machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import threading
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from rig.channels import CONTROL_INDEX  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.procedure.segments import Ramp, SineDisturbance  # noqa: E402
from rig.stream import SampleBlock  # noqa: E402
from rig.supervisor import Supervisor  # noqa: E402
from rig.supervisor.lifecycle import State  # noqa: E402
from rig.supervisor.limits import LimitsConfig, limits_config  # noqa: E402
from rig.supervisor.settings import supervisor_settings  # noqa: E402
from sim_backend.backend import SimBackend  # noqa: E402

C = CONTROL_INDEX


def procedure(seconds: float) -> list:
    ramp = min(1.0, seconds / 6)
    sine = max(1.0, round(seconds - 2 * ramp - 0.5))
    return [
        Ramp(force_N=33_000.0, duration_s=ramp),
        SineDisturbance(amplitude_m=0.0125, frequency_Hz=1.0, cycles=sine, taper_cycles=min(1.0, sine / 2)),
        Ramp(force_N=0.0, duration_s=ramp),
    ]


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 s instead of 60 s")
    ap.add_argument("--seconds", type=float, default=None, help="wall time of the run (default 60)")
    ap.add_argument("--cpu", type=int, default=None, help="pin the loop thread to this CPU")
    ap.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO or mlockall")
    ap.add_argument("--spin-us", type=float, default=None, help="spin this long before each deadline")
    ap.add_argument(
        "--no-stall-trip",
        action="store_true",
        help="overrun detectors only indicate, so a stall is measured instead of ending the run",
    )
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (3.0 if args.quick else 60.0)

    cfg = load_config()
    s = supervisor_settings(cfg)
    changes: dict = {}
    if args.cpu is not None:
        changes["cpu_affinity"] = args.cpu
    if args.no_rt:
        changes.update(realtime_priority=0, lock_memory=False)
    if args.spin_us is not None:
        changes["spin_s"] = args.spin_us * 1e-6
    s = dataclasses.replace(s, **changes)

    if args.no_stall_trip:
        lim = limits_config(cfg)
        dets = tuple(dataclasses.replace(d, action="indicate") if d.kind == "overrun" else d for d in lim.detector)
        cfg = cfg.replace(limits=LimitsConfig(dets))

    sup = Supervisor(cfg, SimBackend(cfg), realtime=True, settings=s)
    sub = sup.stream.subscribe("bench", maxsize=100_000)
    blocks: list[np.ndarray] = []
    events = []
    done = threading.Event()

    def drain() -> None:  # a subscriber on its own thread, as the HDF5 writer is
        while not done.is_set() or not sub.closed:
            for it in sub.get_all(timeout=0.05):
                (blocks.append(it.rows) if isinstance(it, SampleBlock) else events.append(it))
            if done.is_set():
                break

    t = threading.Thread(target=drain, daemon=True)
    t.start()
    result = sup.run(procedure(seconds))
    done.set()
    t.join(5.0)
    for it in sub.get_all():
        (blocks.append(it.rows) if isinstance(it, SampleBlock) else events.append(it))
    every = np.vstack(blocks)
    # from arming on: the warm-up cycles in ready (paced_warmup_s) pay one-time costs, de-energised
    armed_from = int(np.argmax(every[:, C["state"]] != State.READY.code))
    warm = every[1:armed_from]
    rows = every[armed_from:]
    period, late, comp = rows[:, C["period"]], rows[:, C["lateness"]], rows[:, C["compute"]]
    stats = sup.pacer.stats() if sup.pacer is not None else None
    out = {
        "bench": "loop_timing",
        "seconds": seconds,
        "cycles": int(rows.shape[0]),
        "status": result.status,
        "reason": result.reason,
        "period_p50_us": pct(period, 50) * 1e6,
        "period_p99_us": pct(period, 99) * 1e6,
        "period_p999_us": pct(period, 99.9) * 1e6,
        "period_max_us": float(period.max()) * 1e6,
        "lateness_p50_us": pct(late, 50) * 1e6,
        "lateness_p99_us": pct(late, 99) * 1e6,
        "lateness_p999_us": pct(late, 99.9) * 1e6,
        "lateness_max_us": float(late.max()) * 1e6,
        "compute_p50_us": pct(comp, 50) * 1e6,
        "compute_p99_us": pct(comp, 99) * 1e6,
        "compute_max_us": float(comp.max()) * 1e6,
        "overruns": stats.overruns if stats else None,
        "skipped_deadlines": stats.skipped_deadlines if stats else None,
        "late_over_1ms": int(np.sum(late > 1e-3)),
        "warmup_cycles": int(warm.shape[0]),
        "warmup_lateness_max_us": float(warm[:, C["lateness"]].max()) * 1e6 if warm.size else float("nan"),
        "limit_events": dict(Counter(e.data.get("limit") for e in events if e.kind == "limit")),
        "sleep_method": sup.pacer.method if sup.pacer is not None else "",
        "realtime": sup.realtime_notes,
        "target_met": bool(pct(late, 99) < 200e-6 and np.sum(late > 1e-3) == 0),
    }
    print(
        f"loop timing, {out['cycles']} paced cycles from arming on ({seconds:g} s), run {result.status}; "
        f"{out['warmup_cycles']} warm-up cycles in ready, worst lateness {out['warmup_lateness_max_us']:.0f} us"
    )
    for note in sup.realtime_notes:
        print(f"  realtime: {note}")
    print(f"  sleep: {out['sleep_method']}")
    print(
        f"  period   p50 {out['period_p50_us']:8.1f} us  p99 {out['period_p99_us']:8.1f}  "
        f"p99.9 {out['period_p999_us']:8.1f}  max {out['period_max_us']:8.1f}"
    )
    print(
        f"  lateness p50 {out['lateness_p50_us']:8.1f} us  p99 {out['lateness_p99_us']:8.1f}  "
        f"p99.9 {out['lateness_p999_us']:8.1f}  max {out['lateness_max_us']:8.1f}"
    )
    print(
        f"  compute  p50 {out['compute_p50_us']:8.1f} us  p99 {out['compute_p99_us']:8.1f}  "
        f"max {out['compute_max_us']:8.1f}"
    )
    print(
        f"  overruns {out['overruns']}, skipped deadlines {out['skipped_deadlines']}, "
        f"cycles later than 1 ms {out['late_over_1ms']}; target (p99 < 200 us, none > 1 ms) "
        f"{'met' if out['target_met'] else 'NOT met'}"
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
