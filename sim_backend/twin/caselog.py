"""One twin case written as a rig log: the rows, truth and events a `rig run` log holds.

The rows are the kernel's (rig.channels.CONTROL_CHANNELS, the simulator's truth beside them); the
events are those the supervisor writes for the same run: the state changes of arming and of the
run's start, each segment's start and end (with its figures of F - F_c, as the supervisor's
``segment_end``), a trip with its cause, run_start and run_end. So rig.logs.open_log, `rig report`,
`rig twin fit` and the replay read it as any other log. The backend is named ``twin-batch``; the
period and lateness channels hold the nominal period and zero (nothing was paced).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX, TRUTH_CHANNELS
from rig.config import RigConfig
from rig.config.limits import STATE_LABELS
from rig.logs.runinfo import RunInfo, config_as_dict
from rig.logs.writer import LogWriter
from rig.stream import Event, SampleBlock
from sim_backend.twin.program import Program

BACKEND_NAME = "twin-batch"
LOG_CHANNELS = tuple(c.name for c in CONTROL_CHANNELS) + tuple(f"truth.{c.name}" for c in TRUTH_CHANNELS)
BLOCK_ROWS = 4096
_T, _STATE = CONTROL_INDEX["time"], CONTROL_INDEX["state"]
_FC, _F = CONTROL_INDEX["force_command"], CONTROL_INDEX["force"]


def _label(code: float) -> str:
    i = int(code)
    return STATE_LABELS[i] if 0 <= i < len(STATE_LABELS) else f"state {i}"


def _segment_parameters(seg: Any) -> dict[str, Any]:
    to_table = getattr(seg, "to_table", None)
    if to_table is None:
        return {}
    return {str(k): v for k, v in to_table().items() if isinstance(v, (bool, int, float, str))}


def _events(
    rows: np.ndarray,
    run_start: int,
    program: Program,
    trip_causes: Sequence[str],
    trip_at_s: float,
) -> tuple[list[Event], str, str]:
    """Events for the rows (arming rows first, the program's from ``run_start``), and the final status."""
    ev: list[Event] = []
    t = rows[:, _T]
    ev.append(Event(0.0, "state", "ready", "off -> ready: backend opened", {"from": "off", "to": "ready"}))
    ev.append(Event(0.0, "run_start", "ready", f"run started: {program.name}", {"procedure": program.name}))
    states = rows[:, _STATE]
    prev = "ready"
    for i in np.flatnonzero(np.r_[True, states[1:] != states[:-1]]):
        label = _label(states[i])
        if label != prev:
            ev.append(Event(float(t[i]), "state", label, f"{prev} -> {label}", {"from": prev, "to": label}))
            prev = label
    n = rows.shape[0]
    for span in program.segments:
        a = run_start + span.start
        if span.cycles == 0 or a >= n:
            continue
        seg = span.segment
        data = {
            "index": span.index,
            "name": span.name,
            "kind": span.kind,
            "duration_s": span.duration_s,
            "speed_compensation": bool(rows[a, CONTROL_INDEX["speed_compensation"]] > 0.5),
            "max_frequency_Hz": float(getattr(seg, "max_frequency_Hz", 0.0) or 0.0),
            "parameters": _segment_parameters(seg),
        }
        msg = f"segment {span.index}: {span.name} ({span.kind}, {span.duration_s:g} s)"
        ev.append(Event(float(t[a]), "segment", "running", msg, data))
        b = min(a + span.cycles, n)
        e = rows[a:b, _F] - rows[a:b, _FC]
        e = e[np.isfinite(e)]
        rms = float(np.sqrt(np.mean(e * e))) if e.size else math.nan
        mx = float(np.max(np.abs(e))) if e.size else math.nan
        done = b - a >= span.cycles
        end = {
            "index": span.index,
            "name": span.name,
            "completed": done,
            "cycles": int(b - a),
            "force_error_rms_N": rms,
            "force_error_max_N": mx,
        }
        ev.append(
            Event(
                float(t[b - 1]),
                "segment_end",
                "running",
                f"segment {span.index} ended: {span.name}, {b - a} cycles, |F - Fc| rms {rms:.4g} N, max {mx:.4g} N",
                end,
            )
        )
    if trip_causes:
        cause = ", ".join(trip_causes)
        ev.append(Event(trip_at_s, "trip", "tripped", f"twin trip: {cause}", {"causes": list(trip_causes)}))
        status, reason = "tripped", f"tripped: {cause}"
    else:
        status, reason = "completed", "procedure completed"
    ev.append(Event(float(t[-1]), "run_end", prev, f"run {status}: {reason}", {"status": status, "reason": reason}))
    ev.sort(key=lambda e: e.time_s)  # stable: events of one instant keep their order
    return ev, status, reason


def write_case_log(
    path: str | Path,
    rows: np.ndarray,
    run_start: int,
    program: Program,
    config: RigConfig,
    *,
    seed: int,
    test_name: str,
    parameters: Mapping[str, Any] | None = None,
    trip_causes: Sequence[str] = (),
    trip_at_s: float = math.nan,
    notes: str = "",
    overwrite: bool = False,
) -> Path:
    """Write a case's rows (LOG_CHANNELS columns: control rows then truth; NaN rows after a trip are
    left out) as a rig log at ``path``."""
    keep = np.isfinite(rows[:, _T])
    rows = rows[keep]
    n_ctrl = len(CONTROL_CHANNELS)
    info = RunInfo(
        test_name=test_name,
        procedure_name=program.name,
        procedure_text=program.text,
        config_text=config.text,
        config_parsed=config_as_dict(config),
        backend=BACKEND_NAME,
        seed=int(seed),
        rate_Hz=config.control.rate_Hz,
        parameters=dict(parameters or {}),
        notes=notes or f"batched twin (sim_backend.twin): {program.source}",
    )
    events, status, reason = _events(rows, run_start, program, trip_causes, trip_at_s)
    out = Path(path)
    writer = LogWriter(out, info, truth_channels=TRUTH_CHANNELS, settings=config.logging, overwrite=overwrite)
    writer.start()
    pending = list(events)
    for a in range(0, rows.shape[0], BLOCK_ROWS):
        block = rows[a : a + BLOCK_ROWS]
        t_end = float(block[-1, _T])
        while pending and pending[0].time_s <= t_end:
            writer.submit(pending.pop(0))
        writer.submit(SampleBlock(np.ascontiguousarray(block[:, :n_ctrl]), np.ascontiguousarray(block[:, n_ctrl:])))
    for e in pending:
        writer.submit(e)
    writer.close(status, reason)
    return out


def simulate_log(
    path: str | Path,
    program: Program,
    config: RigConfig,
    *,
    seed: int | None = None,
    noise: bool = True,
    test_name: str = "",
    overwrite: bool = False,
) -> Path:
    """Run one case of the twin through ``program`` (arming first) and write it as a rig log."""
    from sim_backend.twin.batch import Recording, TwinBatch

    s = config.simulation.seed if seed is None else seed
    batch = TwinBatch([config], [s], noise=noise)
    arm, cycles = batch.arm(Recording(LOG_CHANNELS))
    rec = batch.run(program.force_N, program.position_m, program.compensation, Recording(LOG_CHANNELS))
    assert arm is not None and rec is not None
    rows = np.concatenate([arm[0, : int(cycles[0])], rec[0]])
    env = batch.envelope(0)
    return write_case_log(
        path,
        rows,
        int(cycles[0]),
        program,
        config,
        seed=s,
        test_name=test_name or program.name,
        trip_causes=batch.trip_causes(0),
        trip_at_s=env["trip_at_s"],
        overwrite=overwrite,
    )
