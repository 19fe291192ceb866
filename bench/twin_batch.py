"""Real-time factors of the batched twin against the single twin, measured in one run.

    python bench/twin_batch.py [--quick] [--json] [--cases 256]

``single_realtime_factor``: bench/sim_speed.py's bare figure (one twin and the force law stepped by
a Python loop, objects in and out), measured here on one core. Then the paper's 2 Hz test
(procedures/paper/fig12_0N_2Hz.toml, Figure 12: arming and 15.3 s of procedure) for ``--cases``
cases of the batched twin (sim_backend.twin: one compiled kernel, every case its own seed and
noise, the split integrator the sweeps use), on one core and on every core: aggregate simulated
seconds per wall second. ``batch_over_single_1core`` is their ratio on one core. The same batch with
today's RK4 period step (``batch_realtime_factor_1core_rk4``) shows what the split step buys.
Rounds are interleaved and the best of each kept; ``*_cpu`` figures divide by this process's CPU
time instead of the wall clock (on a shared machine the wall clock also counts others' work).
--quick: 32 cases of the test's first 3 s.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numba  # noqa: E402

from rig.config import load_config  # noqa: E402
from sim_backend.twin.batch import TwinBatch, fast  # noqa: E402
from sim_backend.twin.program import load_program  # noqa: E402

PROCEDURE = ROOT / "procedures" / "paper" / "fig12_0N_2Hz.toml"


def _sim_speed():
    spec = importlib.util.spec_from_file_location("sim_speed", ROOT / "bench" / "sim_speed.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def batch_run(cfg, prog, cases: int, cycles: int) -> tuple[float, float, float]:
    """(simulated s, wall s, CPU s of this process) of ``cases`` cases arming then running."""
    batch = TwinBatch([cfg] * cases, seeds=list(range(1, cases + 1)))
    t0, c0 = time.perf_counter(), time.process_time()
    _, arm_cycles = batch.arm()
    batch.run(prog.force_N[:cycles], prog.position_m[:cycles], prog.compensation[:cycles])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    simulated = (float(np.sum(arm_cycles)) + cases * cycles) / cfg.control.rate_Hz
    return simulated, wall, cpu


def single_run(sim_speed, cfg, n: int) -> tuple[float, float, float]:
    """(simulated s, wall s, CPU s) of bench/sim_speed.py's bare loop for n periods."""
    c0 = time.process_time()
    wall, _, _ = sim_speed.run_objects(cfg, n)
    return n / cfg.control.rate_Hz, wall, time.process_time() - c0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="32 cases of the first 3 s")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    ap.add_argument("--cases", type=int, default=None)
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds; the best of each figure is kept")
    args = ap.parse_args(argv)
    cases = args.cases or (32 if args.quick else 256)
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    split_cfg = fast(load_config())
    rk4_cfg = load_config()
    prog = load_program(PROCEDURE, split_cfg)
    cycles = min(prog.cycles, 3000) if args.quick else prog.cycles

    def one_core() -> None:
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, {cores[0]})
        numba.set_num_threads(1)

    def all_cores() -> None:
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, set(cores))
        numba.set_num_threads(min(len(cores), numba.config.NUMBA_NUM_THREADS))

    one_core()
    sim_speed = _sim_speed()
    seconds = 2.0 if args.quick else 10.0
    n = int(seconds * rk4_cfg.control.rate_Hz)
    sim_speed.run_objects(rk4_cfg, 200)  # compile and warm the caches
    for cfg in (split_cfg, rk4_cfg):
        batch_run(cfg, prog, 2, 200)
    # Interleaved rounds, best of each: a shared machine's load comes and goes; what is compared is
    # measured side by side, and the CPU-time figures are what this process itself used.
    best: dict[str, tuple[float, float, float]] = {}

    def keep(key: str, r: tuple[float, float, float]) -> None:
        if key not in best or r[1] < best[key][1]:
            best[key] = r

    for _ in range(args.rounds):
        one_core()
        keep("single", single_run(sim_speed, rk4_cfg, n))
        keep("split_1", batch_run(split_cfg, prog, cases, cycles))
        keep("rk4_1", batch_run(rk4_cfg, prog, cases, cycles))
        all_cores()
        keep("split_all", batch_run(split_cfg, prog, cases, cycles))
    single = best["single"][0] / best["single"][1]
    one_1 = best["split_1"][0] / best["split_1"][1]
    rk4_1 = best["rk4_1"][0] / best["rk4_1"][1]
    one_all = best["split_all"][0] / best["split_all"][1]
    sim_1, wall_1 = best["split_1"][0], best["split_1"][1]
    wall_all = best["split_all"][1]
    single_cpu = best["single"][0] / best["single"][2]
    one_1_cpu = best["split_1"][0] / best["split_1"][2]
    figures = {
        "single_realtime_factor": round(single, 2),
        "batch_realtime_factor_1core": round(one_1, 1),
        "batch_realtime_factor_allcores": round(one_all, 1),
        "batch_over_single_1core": round(one_1 / single, 2),
        "batch_realtime_factor_1core_rk4": round(rk4_1, 1),
        "single_realtime_factor_cpu": round(single_cpu, 2),
        "batch_realtime_factor_1core_cpu": round(one_1_cpu, 1),
        "batch_over_single_1core_cpu": round(one_1_cpu / single_cpu, 2),
        "rounds": args.rounds,
        "cases": cases,
        "procedure": PROCEDURE.name,
        "simulated_s_per_run": round(sim_1, 2),
        "wall_s_1core": round(wall_1, 3),
        "wall_s_allcores": round(wall_all, 3),
        "cores": len(cores),
        "batch_per_case_period_us_1core": round(wall_1 / (sim_1 * split_cfg.control.rate_Hz) * 1e6, 3),
        "integrator": "split",
        "goal_batch_1core": 1000,
        "goal_batch_over_single_1core": 10,
    }
    if not args.json:
        print(f"single twin (bench/sim_speed.py's bare loop): {single:.1f} x real time")
        print(
            f"batch of {cases} x {PROCEDURE.name}, one core: {one_1:.0f} x real time (RK4 period step: {rk4_1:.0f} x)"
        )
        print(f"batch of {cases}, {len(cores)} cores: {one_all:.0f} x real time; batch / single: {one_1 / single:.1f}")
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
