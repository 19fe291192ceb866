"""Time to report a one-hour log at 1 kHz, and whether the report's memory grows with the log.

Writes a synthetic log through rig.logs (control and truth channels, segment events, the TOML
procedure): hold, ramp to 33 kN, hold, a +/-12.5 mm 0.5 Hz disturbance filling the hour, ramp
back. Then reports it, and a log a tenth as long, each in a fresh process, and prints the wall
time and peak resident memory of both. Target: under 30 s for the hour, with the peak memory of
the two within a few MB of each other (it must not grow with the log's length).

    python bench/report_speed.py            # 1 h and 6 min logs
    python bench/report_speed.py --quick    # 6 min and 36 s logs
    python bench/report_speed.py --json     # only the JSON line

The last line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RATE_HZ = 1000.0
AREA_M2 = 2.8e-3
FORCE_N = 33000.0
AMPLITUDE_M = 0.0125
FREQUENCY_HZ = 0.5
RESIDUAL_N = 1700.0

PROCEDURE = """
[procedure]
name = "endurance"
description = "an hour of +/-12.5 mm at 0.5 Hz under 33 kN"

[[segment]]
kind = "hold"
name = "settle"
duration_s = 5.0

[[segment]]
kind = "ramp"
name = "ramp to 33 kN"
force_N = 33000.0
duration_s = 2.0

[[segment]]
kind = "hold"
name = "hold"
duration_s = 3.0

[[segment]]
kind = "sine_disturbance"
name = "disturbance"
amplitude_m = 0.0125
frequency_Hz = 0.5
cycles = {cycles}
taper_cycles = 1.0
speed_compensation = true

[[segment]]
kind = "ramp"
name = "ramp back"
force_N = 0.0
duration_s = 2.0

[[acceptance]]
segment = "disturbance"
settle_s = 4.0
max_residual_force_N = 2500.0
"""


def write_log(path: Path, duration_s: float) -> None:
    from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS, TRUTH_INDEX
    from rig.config import load_config
    from rig.logs import LogWriter, RunInfo, config_as_dict
    from rig.stream import Event, SampleBlock

    cfg = load_config()
    cycles = max(4, int((duration_s - 12.0) * FREQUENCY_HZ))
    segs = [
        ("settle", "hold", 5.0),
        ("ramp to 33 kN", "ramp", 2.0),
        ("hold", "hold", 3.0),
        ("disturbance", "sine_disturbance", cycles / FREQUENCY_HZ),
        ("ramp back", "ramp", 2.0),
    ]
    starts = np.concatenate([[0.0], np.cumsum([d for _, _, d in segs])])
    n = int(round(starts[-1] * RATE_HZ))
    info = RunInfo(
        test_name=f"endurance {duration_s:g} s",
        procedure_name="endurance",
        procedure_text=PROCEDURE.format(cycles=cycles),
        config_text=cfg.text,
        config_parsed=config_as_dict(cfg),
        backend="synthetic",
        rate_Hz=RATE_HZ,
    )
    w = LogWriter(path, info, channels=CONTROL_CHANNELS, truth_channels=TRUTH_CHANNELS, overwrite=True)
    w.start()
    ci, ti = CONTROL_INDEX, TRUTH_INDEX
    rng = np.random.default_rng(1)
    block = 10_000
    next_seg = 0
    t_d0, t_d1 = starts[3], starts[4]
    for lo in range(0, n, block):
        k = np.arange(lo, min(n, lo + block))
        t = k / RATE_HZ
        while next_seg < len(segs) and starts[next_seg] <= t[-1]:
            name, kind, d = segs[next_seg]
            w.submit(
                Event(
                    float(starts[next_seg]),
                    "segment",
                    "running",
                    f"segment {next_seg}: {name}",
                    {"index": next_seg, "name": name, "kind": kind, "duration_s": d, "speed_compensation": True},
                )
            )
            next_seg += 1
        fc = np.interp(t, [starts[1], starts[2], starts[4], starts[5]], [0.0, FORCE_N, FORCE_N, 0.0])
        td = np.clip(t - t_d0, 0.0, t_d1 - t_d0)
        env = np.clip(np.minimum(td, t_d1 - t_d0 - td) * FREQUENCY_HZ, 0.0, 1.0)
        env = 0.5 - 0.5 * np.cos(math.pi * env)
        x = AMPLITUDE_M * env * np.sin(2 * math.pi * FREQUENCY_HZ * td)
        v = np.gradient(x, t) if t.size > 1 else np.zeros_like(t)
        resid = RESIDUAL_N * env * np.sin(2 * math.pi * FREQUENCY_HZ * td + 0.4)
        f = fc + resid + rng.normal(0.0, 60.0, t.size)
        dp = f / AREA_M2
        rows = np.zeros((t.size, len(CONTROL_CHANNELS)))
        rows[:, ci["time"]] = t
        rows[:, ci["seq"]] = k
        rows[:, ci["force_command"]] = fc
        rows[:, ci["force"]] = f
        rows[:, ci["p1"]] = 14e6 + dp / 2
        rows[:, ci["p2"]] = 14e6 - dp / 2
        rows[:, ci["dp"]] = dp
        rows[:, ci["supply_pressure"]] = 28e6
        rows[:, ci["velocity"]] = v
        rows[:, ci["position_command"]] = x
        rows[:, ci["position"]] = x
        rows[:, ci["speed_compensation"]] = 1.0
        rows[:, ci["solenoid"]] = 1.0
        rows[:, ci["state"]] = 4.0
        rows[:, ci["period"]] = 1.0 / RATE_HZ
        truth = np.zeros((t.size, len(TRUTH_CHANNELS)))
        truth[:, ti["actuator_flow"]] = v * AREA_M2
        truth[:, ti["force"]] = f
        while w.queued > 16:  # keep the writer's queue short: this process's memory stays small
            time.sleep(0.002)
        while not w.submit(SampleBlock(rows, truth)):
            time.sleep(0.005)
    w.submit(
        Event(
            float(starts[-1]),
            "state",
            "stopping",
            "running -> stopping: procedure completed",
            {"from": "running", "to": "stopping"},
        )
    )
    w.close("completed", "procedure completed")


CHILD = """
import json, sys, time
t0 = time.perf_counter()
from rig.report.build import build_report
out = build_report([sys.argv[1]], sys.argv[2])
wall = time.perf_counter() - t0
# VmHWM: this process's own peak (ru_maxrss would carry the parent's over the exec)
rss = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")) / 1024.0
t = out.tests[0]
seg = [s for s in t.spans if s.span.kind == "sine_disturbance"][0]
print(json.dumps({"wall_s": wall, "peak_rss_MB": rss, "rows": t.info["rows"], "failures": len(out.failures),
                  "residual_force_N": seg.figures["residual_force_N"], "hf_rms_N": seg.figures.get("hf_rms_N"),
                  "raw_half_peak_to_peak_N": seg.figures.get("raw_half_peak_to_peak_N")}))
"""


def report_in_child(log: Path, out: Path) -> dict:
    res = subprocess.run([sys.executable, "-c", CHILD, str(log), str(out)], capture_output=True, text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 6 min log (and a 36 s one) instead of 1 h and 6 min")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    args = ap.parse_args()
    long_s = 360.0 if args.quick else 3600.0
    with tempfile.TemporaryDirectory() as d:
        results = {}
        for label, dur in (("long", long_s), ("short", long_s / 10)):
            log = Path(d) / f"{label}.h5"
            t0 = time.perf_counter()
            write_log(log, dur)
            made = time.perf_counter() - t0
            r = report_in_child(log, Path(d) / f"report-{label}")
            r.update(duration_s=dur, log_MB=log.stat().st_size / 1e6, write_s=made)
            results[label] = r
            if not args.json:
                print(
                    f"{label}: {dur:g} s log ({r['rows']} rows, {r['log_MB']:.0f} MB): report {r['wall_s']:.2f} s, "
                    f"peak RSS {r['peak_rss_MB']:.0f} MB",
                    file=sys.stderr,
                )
    lo, sh = results["long"], results["short"]
    print(
        json.dumps(
            {
                "bench": "report_speed",
                "quick": args.quick,
                "log_duration_s": long_s,
                "rate_Hz": RATE_HZ,
                "rows": lo["rows"],
                "report_s": round(lo["wall_s"], 3),
                "target_s": 30.0,
                "within_target": lo["wall_s"] < 30.0,
                "peak_rss_MB": round(lo["peak_rss_MB"], 1),
                "short_log_duration_s": long_s / 10,
                "short_report_s": round(sh["wall_s"], 3),
                "short_peak_rss_MB": round(sh["peak_rss_MB"], 1),
                "rss_growth_MB": round(lo["peak_rss_MB"] - sh["peak_rss_MB"], 1),
                "log_MB": round(lo["log_MB"], 1),
                "residual_force_N": lo["residual_force_N"],
                "hf_rms_N": lo.get("hf_rms_N"),
                "raw_half_peak_to_peak_N": lo.get("raw_half_peak_to_peak_N"),
            }
        )
    )


if __name__ == "__main__":
    main()
