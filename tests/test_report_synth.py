"""Synthetic but physically shaped rig logs for the report tests, written through rig.logs.

The commands come from real rig.procedure segments (as the supervisor's runner evaluates them);
the force follows its command through a first-order lag (tau = 4 ms) plus, during a
disturbance, a residual force proportional to the relative velocity whose amplitude at full
disturbance is known (``RESIDUAL_N``); dp = F / A, p1, p2 = 14 MPa +/- dp / 2; seeded noise on
the force. The tests compare the report with numpy computed here on the same arrays.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS, TRUTH_INDEX
from rig.config import load_config
from rig.logs import LoggingSettings, LogWriter, RunInfo, config_as_dict, open_log
from rig.procedure.loader import loads
from rig.procedure.protocol import Setpoint
from rig.stream import Event, SampleBlock
from rig.supervisor.lifecycle import State

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
AREA_M2 = 2.8e-3
TAU_S = 0.004
NOISE_N = 30.0
LEAD_S = 0.2
TAIL_S = 0.3
RESIDUAL_N = {"(a) compensation off": 4000.0, "(b) compensation on": 500.0}

PROCEDURE = """
[procedure]
name = "synthetic"
description = "synthetic test of the report"

[[segment]]
kind = "hold"
name = "settle"
duration_s = 0.3

[[segment]]
kind = "sine_disturbance"
name = "(a) compensation off"
amplitude_m = 0.0125
frequency_Hz = 2.0
cycles = 6
taper_cycles = 1.0
speed_compensation = false

[[segment]]
kind = "hold"
name = "between"
duration_s = 0.3

[[segment]]
kind = "sine_disturbance"
name = "(b) compensation on"
amplitude_m = 0.0125
frequency_Hz = 2.0
cycles = 6
taper_cycles = 1.0
speed_compensation = true

[[segment]]
kind = "ramp"
name = "ramp to 20 kN"
force_N = 20000.0
duration_s = 0.5

[[segment]]
kind = "hold"
name = "hold 20 kN"
duration_s = 0.5

[[segment]]
kind = "sweep"
name = "sweep"
start_frequency_Hz = 5.0
stop_frequency_Hz = 100.0
amplitude_N = 5000.0
steps = 6
dwell_cycles = 4
min_dwell_s = 0.2

[[segment]]
kind = "ramp"
name = "ramp back"
force_N = 0.0
duration_s = 0.5

[[acceptance]]
segment = "(b) compensation on"
max_residual_force_N = 800.0

[[acceptance]]
segment = "(a) compensation off"
max_residual_force_N = 1000.0
"""


@dataclass
class Synth:
    """The arrays written to the log and where each segment ran."""

    t: np.ndarray
    columns: dict[str, np.ndarray]
    truth_flow: np.ndarray
    spans: list[tuple[str, str, float, float, object]] = field(default_factory=list)  # name, kind, t0, t1, seg
    procedure_text: str = PROCEDURE


def make_signals(procedure_text: str = PROCEDURE, residual_N: dict[str, float] | None = None, seed: int = 1) -> Synth:
    cfg = load_config()
    proc = loads(procedure_text, config=cfg)
    residual_N = RESIDUAL_N if residual_N is None else residual_N
    lead = int(round(LEAD_S * RATE_HZ))
    fc, xc, comp, state, names = (
        [np.zeros(lead)],
        [np.zeros(lead)],
        [np.zeros(lead)],
        [np.full(lead, State.ARMED.code, dtype=float)],
        [np.full(lead, -1)],
    )
    start = Setpoint()
    spans = []
    row = lead
    on = False
    for i, seg in enumerate(proc.segments):
        n = int(round(seg.duration_s * RATE_HZ))
        ts = np.minimum(np.arange(1, n + 1) * DT, seg.duration_s)
        f, x = seg.setpoints(ts, start)
        start = Setpoint(float(f[-1]), float(x[-1]))
        if seg.speed_compensation is not None:
            on = bool(seg.speed_compensation)
        fc.append(np.asarray(f, float))
        xc.append(np.asarray(x, float))
        comp.append(np.full(n, 1.0 if on else 0.0))
        state.append(np.full(n, State.RUNNING.code, dtype=float))
        names.append(np.full(n, i))
        spans.append((seg.name, seg.kind, row * DT, (row + n) * DT, seg))
        row += n
    tail = int(round(TAIL_S * RATE_HZ))
    fc.append(np.full(tail, start.force_N))
    xc.append(np.full(tail, start.position_m))
    comp.append(np.full(tail, 1.0 if on else 0.0))
    state.append(np.full(tail, State.STOPPING.code, dtype=float))
    names.append(np.full(tail, -1))
    fc_a, xc_a, seg_idx = np.concatenate(fc), np.concatenate(xc), np.concatenate(names)
    t = np.arange(fc_a.size) * DT
    v = np.gradient(xc_a, DT)
    alpha = DT / (TAU_S + DT)
    lag = np.empty_like(fc_a)
    acc = 0.0
    for k, c in enumerate(fc_a):  # F_k = F_{k-1} + alpha (F_c,k - F_{k-1})
        acc += alpha * (c - acc)
        lag[k] = acc
    resid = np.zeros_like(t)
    for i, (name, kind, _t0, _t1, seg) in enumerate(spans):
        if kind == "sine_disturbance" and name in residual_N:
            c_eff = residual_N[name] / (seg.amplitude_m * 2 * math.pi * seg.frequency_Hz)
            resid[seg_idx == i] = -c_eff * v[seg_idx == i]
    rng = np.random.default_rng(seed)
    force = lag + resid + rng.normal(0.0, NOISE_N, t.size)
    dp = force / AREA_M2
    cols = {
        "time": t,
        "seq": np.arange(t.size, dtype=float),
        "force_command": fc_a,
        "force": force,
        "p1": 14e6 + dp / 2,
        "p2": 14e6 - dp / 2,
        "dp": dp,
        "supply_pressure": np.full(t.size, 28e6),
        "velocity": v,
        "position_command": xc_a,
        "position": xc_a.copy(),
        "speed_compensation": np.concatenate(comp),
        "solenoid": np.ones(t.size),
        "state": np.concatenate(state),
        "period": np.full(t.size, DT),
    }
    return Synth(t, cols, v * AREA_M2, spans, procedure_text)


def rows_of(s: Synth) -> np.ndarray:
    rows = np.zeros((s.t.size, len(CONTROL_CHANNELS)))
    for name, values in s.columns.items():
        rows[:, CONTROL_INDEX[name]] = values
    return rows


def write_log(
    path: Path,
    s: Synth,
    *,
    events: bool = True,
    procedure: bool = True,
    truth: bool = True,
    test_name: str = "synthetic",
    crash_after_rows: int | None = None,
    block: int = 500,
) -> Path:
    """Write ``s`` as a rig log. ``crash_after_rows``: stop there, wait for the flush and exit the
    process without closing (only in a child process): the log is left as a crash leaves it."""
    cfg = load_config()
    info = RunInfo(
        test_name=test_name,
        campaign="report tests",
        procedure_name="synthetic",
        procedure_text=s.procedure_text if procedure else "",
        config_text=cfg.text,
        config_parsed=config_as_dict(cfg),
        operator="pytest",
        backend="synthetic",
        seed=1,
        rate_Hz=RATE_HZ,
    )
    flushed = [0]
    settings = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=256)
    w = LogWriter(
        path,
        info,
        channels=CONTROL_CHANNELS,
        truth_channels=TRUTH_CHANNELS if truth else None,
        settings=settings,
        on_flush=lambda r: flushed.__setitem__(0, r),
    )
    w.start()
    rows = rows_of(s)
    tr = np.zeros((s.t.size, len(TRUTH_CHANNELS)))
    tr[:, TRUTH_INDEX["actuator_flow"]] = s.truth_flow
    tr[:, TRUTH_INDEX["force"]] = s.columns["force"]
    starts = [(t0, i, name, kind, seg) for i, (name, kind, t0, _t1, seg) in enumerate(s.spans)]
    end_running = s.spans[-1][3]
    n = rows.shape[0] if crash_after_rows is None else crash_after_rows
    w.submit(Event(0.0, "state", "armed", "arming -> armed", {"from": "arming", "to": "armed"}))
    w.submit(Event(LEAD_S - DT, "state", "running", "armed -> running", {"from": "armed", "to": "running"}))
    k = 0
    stopped = False
    for lo in range(0, n, block):
        hi = min(n, lo + block)
        while events and k < len(starts) and starts[k][0] < s.t[hi - 1] + DT / 2:
            t0, i, name, kind, seg = starts[k]
            w.submit(
                Event(
                    t0,
                    "segment",
                    "running",
                    f"segment {i}: {name}",
                    {
                        "index": i,
                        "name": name,
                        "kind": kind,
                        "duration_s": float(seg.duration_s),
                        "speed_compensation": bool(s.columns["speed_compensation"][int(round(t0 * RATE_HZ))]),
                    },
                )
            )
            k += 1
        if events and not stopped and end_running < s.t[hi - 1] + DT / 2:
            w.submit(
                Event(
                    end_running,
                    "state",
                    "stopping",
                    "running -> stopping: procedure completed",
                    {"from": "running", "to": "stopping"},
                )
            )
            stopped = True
        w.submit(SampleBlock(rows[lo:hi], tr[lo:hi] if truth else None))
    if crash_after_rows is not None:
        while flushed[0] < n:
            import time

            time.sleep(0.01)
        os._exit(0)
    w.close("completed", "procedure completed")
    return path


CRASH_CHILD = """
import sys
sys.path.insert(0, sys.argv[1])
from pathlib import Path
from test_report_synth import make_signals, write_log
write_log(Path(sys.argv[2]), make_signals(), crash_after_rows=int(sys.argv[3]))
"""


def write_crashed_log(path: Path, rows: int) -> Path:
    """A log whose writer process died after ``rows`` rows were flushed (never closed)."""
    import subprocess

    subprocess.run(
        [sys.executable, "-c", CRASH_CHILD, str(Path(__file__).parent), str(path), str(rows)], check=True, timeout=120
    )
    return path


def test_synthetic_log_round_trips(tmp_path: Path) -> None:
    s = make_signals()
    p = write_log(tmp_path / "s.h5", s)
    with open_log(p) as log:
        assert log.complete
        assert log.rows == s.t.size
        np.testing.assert_array_equal(log.channels["force"].values, s.columns["force"])
        kinds = [e.data["kind"] for e in log.events if e.kind == "segment"]
    assert kinds == [k for _, k, *_ in s.spans]
