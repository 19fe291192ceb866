"""Real-time factor of the digital twin with the full control law, on one core.

    python bench/sim_speed.py [--quick] [--seconds 10]

Runs the paper's 0 N, +/-12.5 mm, 2 Hz test with speed compensation for 10 s of simulated time
(2 s with --quick) through the simulator backend and the adaptive force law, exactly as the
supervisor's lockstep loop calls them, and prints simulated seconds per wall second.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.backend import Command  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.control.law import AdaptiveForceLaw  # noqa: E402
from sim_backend.backend import SimBackend  # noqa: E402


def run(seconds: float) -> tuple[float, float]:
    cfg = load_config()
    backend = SimBackend(cfg)
    backend.open()
    backend.arm()
    law = AdaptiveForceLaw.from_config(cfg)
    n = int(seconds * cfg.control.rate_Hz)
    period = 1.0 / cfg.control.rate_Hz
    w = 2 * math.pi * 2.0
    t0 = time.perf_counter()
    for k in range(n):
        s = backend.read()
        out = law.step_array(0.0, s.p1_Pa, s.p2_Pa, s.velocity_m_s, True)
        backend.write(Command(k, float(out[0]), True, 0.0125 * math.sin(w * k * period)))
    wall = time.perf_counter() - t0
    return seconds, wall


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the figure asks
    seconds = args.seconds or (2.0 if args.quick else 10.0)
    run(0.2)  # compile and warm the caches
    sim_s, wall = run(seconds)
    rtf = sim_s / wall
    print(f"{sim_s:g} s simulated in {wall:.3f} s wall: {rtf:.1f} x real time (target >= 50)")
    print(
        json.dumps(
            {
                "simulated_s": sim_s,
                "wall_s": round(wall, 4),
                "realtime_factor": round(rtf, 2),
                "per_cycle_us": round(wall / (sim_s * 1000) * 1e6, 2),
                "target": 50,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
