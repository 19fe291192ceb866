"""Loop rate and sample-to-command latency of the 1 kHz cycle over each transport.

For each transport the force law runs read -> law -> write against the virtual rig (0 N force
command, the paper's +/-12.5 mm 2 Hz disturbance) and reports the achieved loop rate and, as
measured at the rig's I/O node, the time from the node taking a sample to the command for that
period arriving (p50, p99). In lockstep the loop runs as fast as the transport allows; the
"realtime" row paces the loop at the control rate. The SLCAN row connects python-can's slcan
interface to the adapter emulation on a pseudo-terminal, served from this process (so its
latency can be measured at the node). For the in-process simulator the latency is the time
from read() returning to write() being called.

    python bench/transport.py [--quick] [--cycles N]

Prints one table, then one JSON object on the last line.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.can_backend import CanBackend  # noqa: E402
from rig.backend import Backend, Command  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.control.law import AdaptiveForceLaw  # noqa: E402
from sim_backend.backend import SimBackend  # noqa: E402
from sim_backend.server import VirtualRigServer  # noqa: E402
from sim_backend.virtual_backends import virtual_rig_backend, virtual_serial_backend  # noqa: E402


def run_loop(backend: Backend, cfg, cycles: int, node=None, paced: bool = False) -> dict[str, float]:
    law = AdaptiveForceLaw.from_config(cfg)
    rate = cfg.control.rate_Hz
    local: list[int] = []
    if node is not None:
        node.sample_to_command_ns = []
    with backend:
        backend.read()
        backend.arm()
        backend.write(Command(0, 0.0, True, 0.0))
        if node is not None:
            node.sample_to_command_ns.clear()
        t0 = time.perf_counter()
        for k in range(1, cycles + 1):
            if paced:
                deadline = t0 + k / rate
                while time.perf_counter() < deadline:
                    pass
            s = backend.read()
            t_read = time.perf_counter_ns()
            out = law.step_array(0.0, s.p1_Pa, s.p2_Pa, s.velocity_m_s, True)
            x = 0.0125 * math.sin(2 * math.pi * 2.0 * k / rate)
            if node is None:
                local.append(time.perf_counter_ns() - t_read)
            backend.write(Command(k, float(out[0]), True, x))
        wall = time.perf_counter() - t0
        health = backend.health()
    lat = np.array(node.sample_to_command_ns if node is not None else local, dtype=float) / 1e3
    return {
        "loop_rate_Hz": cycles / wall,
        "latency_p50_us": float(np.percentile(lat, 50)),
        "latency_p99_us": float(np.percentile(lat, 99)),
        "cycles": cycles,
        "dropped": health.dropped,
        "ok": health.ok,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="few cycles, for CI")
    ap.add_argument("--cycles", type=int, default=None)
    args = ap.parse_args(argv)
    cycles = args.cycles or (300 if args.quick else 3000)
    cfg = load_config()
    results: dict[str, dict[str, float]] = {}

    results["sim"] = run_loop(SimBackend(cfg), cfg, cycles)
    b = virtual_rig_backend(cfg)
    results["can-virtual"] = run_loop(b, cfg, cycles, node=b.node)
    b = virtual_serial_backend(cfg)
    results["serial-pty"] = run_loop(b, cfg, cycles, node=b.node)
    with VirtualRigServer(cfg, lockstep=True, serial=False) as server:
        b = CanBackend(cfg, interface="slcan", channel=server.slcan_path, lockstep=True)
        results["can-slcan-pty"] = run_loop(b, cfg, cycles, node=server.node)
    b = virtual_rig_backend(cfg, lockstep=False)
    results["can-virtual-realtime"] = run_loop(b, cfg, cycles, node=b.node, paced=True)

    print(f"{'transport':22s} {'loop rate':>12s} {'p50':>10s} {'p99':>10s} {'dropped':>8s}")
    for name, r in results.items():
        print(
            f"{name:22s} {r['loop_rate_Hz']:9.0f} Hz {r['latency_p50_us']:7.0f} us {r['latency_p99_us']:7.0f} us "
            f"{r['dropped']:8d}"
        )
    print(json.dumps({"bench": "transport", "cycles": cycles, "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
