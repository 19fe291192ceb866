"""Real-time factor of the digital twin with the full control law, on one core.

    python bench/sim_speed.py [--quick] [--json] [--seconds 10]

Runs the paper's 0 N, +/-12.5 mm, 2 Hz test with speed compensation for 10 s of simulated time
(2 s with --quick) through the simulator backend and the adaptive force law, stepped by a plain
loop (backend.read() -> law.step_array -> backend.write(Command)), and prints simulated seconds per
wall second: ``realtime_factor``, the bare twin + law. Then the same run over the backend's array
cycle (read_into -> law.step_array -> write_array), and the commands that run wrote replayed
through the array path alone (write_array + read_into: one compiled I/O node and plant period), so
the cost of the twin itself shows apart from the law and the object glue.

Then the same test in lockstep through the whole supervisor, as `rig run` runs it: the procedure
checked and streamed by the front end (this process), the loop in its own process (limits,
interlocks, publishing), the recorder in its own writing the HDF5 log. ``supervisor_realtime_factor``
is the run's simulated seconds (from its start event to the last row of its log, the recorded tail
after its end included) per wall second from its start event, as the front end receives it, until
its log is closed with every row on disk (the processes' start is not counted: a warm-up test runs
first on the same supervisor). The loop, the recorder and
the front end are processes of their own, on the machine's cores (the bare loop above is pinned to
one); ``supervisor_over_bare`` divides it by ``realtime_factor`` (target >= 0.5).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rig.backend import COMMAND_FIELDS, SAMPLE_FIELDS, SAMPLE_INDEX, Command  # noqa: E402
from rig.config import RigConfig, load_config  # noqa: E402
from rig.control.law import AdaptiveForceLaw  # noqa: E402
from sim_backend.backend import SimBackend  # noqa: E402

_P1, _P2, _VEL = SAMPLE_INDEX["p1_Pa"], SAMPLE_INDEX["p2_Pa"], SAMPLE_INDEX["velocity_m_s"]


def _setpoints(cfg: RigConfig, n: int) -> list[float]:
    period = 1.0 / cfg.control.rate_Hz
    w = 2 * math.pi * 2.0
    return [0.0125 * math.sin(w * k * period) for k in range(n)]


def _armed(cfg: RigConfig) -> SimBackend:
    backend = SimBackend(cfg)
    backend.open()
    backend.arm()
    return backend


def run_objects(cfg: RigConfig, n: int) -> tuple[float, np.ndarray, np.ndarray]:
    """The bare loop, as today: objects in, objects out. Returns wall seconds, the commands written
    (COMMAND_FIELDS rows) and the last sample (SAMPLE_FIELDS)."""
    backend = _armed(cfg)
    law = AdaptiveForceLaw.from_config(cfg)
    sp = _setpoints(cfg, n)
    valves = np.empty(n)
    t0 = time.perf_counter()
    for k in range(n):
        s = backend.read()
        out = law.step_array(0.0, s.p1_Pa, s.p2_Pa, s.velocity_m_s, True)
        valve = float(out[0])
        backend.write(Command(k, valve, True, sp[k]))
        valves[k] = valve
    wall = time.perf_counter() - t0
    cmds = np.empty((n, len(COMMAND_FIELDS)))
    cmds[:, 0] = np.arange(n)
    cmds[:, 1] = valves
    cmds[:, 2] = 1.0
    cmds[:, 3] = sp
    last = np.zeros(len(SAMPLE_FIELDS))
    backend.read_into(last)
    return wall, cmds, last


def run_arrays(cfg: RigConfig, n: int) -> float:
    """The same loop over the array cycle: read_into -> law.step_array -> write_array."""
    backend = _armed(cfg)
    law = AdaptiveForceLaw.from_config(cfg)
    sp = np.asarray(_setpoints(cfg, n))
    s = np.zeros(len(SAMPLE_FIELDS))
    cmd = np.zeros(len(COMMAND_FIELDS))
    cmd[2] = 1.0
    t0 = time.perf_counter()
    for k in range(n):
        backend.read_into(s)
        out = law.step_array(0.0, s[_P1], s[_P2], s[_VEL], True)
        cmd[0] = k
        cmd[1] = out[0]
        cmd[3] = sp[k]
        backend.write_array(cmd)
    return time.perf_counter() - t0


def run_node_alone(cfg: RigConfig, cmds: np.ndarray) -> tuple[float, np.ndarray]:
    """Replay recorded commands through read_into + write_array only. Returns wall seconds and the
    last sample (the recorded run's, exactly: the twin is deterministic)."""
    backend = _armed(cfg)
    s = np.zeros(len(SAMPLE_FIELDS))
    rows = list(cmds)  # one array per period, made before timing
    t0 = time.perf_counter()
    for cmd in rows:
        backend.read_into(s)
        backend.write_array(cmd)
    wall = time.perf_counter() - t0
    backend.read_into(s)
    return wall, s


def procedure_text(seconds: float) -> str:
    """The paper's 0 N, +/-12.5 mm, 2 Hz test with speed compensation, ``seconds`` long."""
    return (
        '[procedure]\nname = "sim-speed"\n'
        f'[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.0125\nfrequency_Hz = 2.0\n'
        f"cycles = {max(1, int(round(seconds * 2.0)))}\ntaper_cycles = 0.5\nspeed_compensation = true\n"
    )


def run_supervised(cfg: RigConfig, seconds: float) -> tuple[float, float, float, str]:
    """(simulated s, wall s of the run, wall s closing its log, status) of the test run in lockstep
    through the supervisor, recorded.

    One supervisor (its loop's and its recorder's processes) runs a short warm-up test first (their
    compiled code and lazy imports load), then the test: timed from its start event, as the front end
    receives it, until its log is closed (every row on disk: the recorder's work is all counted)."""
    import tempfile
    import threading

    from rig.procedure import Envelope, check, load
    from rig.session.engine import RunEngine
    from rig.session.jobs import jobs_for
    from rig.stream import Event
    from rig.supervisor import Supervisor

    with tempfile.TemporaryDirectory(prefix="rig-sim-speed-") as tmp:
        work = Path(tmp)
        jobs = []
        for name, length in (("warm-up", 0.5), ("timed", seconds)):
            (work / f"{name}.toml").write_text(procedure_text(length))
            target = load(work / f"{name}.toml", cfg)
            jobs.extend(jobs_for(target, check(target, cfg, Envelope.from_config(cfg))))
        sup = Supervisor(cfg, "sim")
        seen: dict[str, tuple[float, float]] = {}
        try:
            engine = RunEngine(sup, cfg, out_dir=work, operator="bench", backend_name="sim", source="bench")
            engine.run_test(jobs[0])
            sub = sup.stream.subscribe("bench", maxsize=1_000_000)

            def watch() -> None:
                while "run_end" not in seen and not sub.closed:
                    for it in sub.get_all(timeout=0.01):
                        if isinstance(it, Event) and it.kind in ("run_start", "run_end"):
                            seen.setdefault(it.kind, (time.perf_counter(), it.time_s))

            t = threading.Thread(target=watch, daemon=True)
            t.start()
            result = engine.run_test(jobs[1])
            closed = time.perf_counter()
            t.join(10.0)
        finally:
            sup.close()
        (w0, t0), (w1, _t1) = seen["run_start"], seen["run_end"]
        from rig.logs import open_log

        assert result.log is not None
        with open_log(result.log) as log:  # the run and its recorded tail (the depressurisation)
            # the log's own time starts at 0; the events' time is the loop's clock: back to the loop's
            t_last = float(log.channels["time"].values[-1]) + (log.time_offset_s or 0.0)
        return t_last - t0, w1 - w0, closed - w1, result.status.value


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="2 s of simulated time instead of 10 s")
    ap.add_argument("--json", action="store_true", help="print only the JSON line")
    ap.add_argument("--seconds", type=float, default=None)
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core, as the figure asks
    seconds = args.seconds or (2.0 if args.quick else 10.0)
    cfg = load_config()
    n = int(seconds * cfg.control.rate_Hz)
    warm = int(0.2 * cfg.control.rate_Hz)  # compile and warm the caches
    _, warm_cmds, _ = run_objects(cfg, warm)
    run_arrays(cfg, warm)
    run_node_alone(cfg, warm_cmds)
    wall_obj, cmds, last_obj = run_objects(cfg, n)
    wall_arr = run_arrays(cfg, n)
    wall_node, last_node = run_node_alone(cfg, cmds)
    rtf = seconds / wall_obj
    figures = {
        "simulated_s": seconds,
        "wall_s": round(wall_obj, 4),
        "realtime_factor": round(rtf, 2),
        "per_cycle_us": round(wall_obj / n * 1e6, 2),
        "array_loop_realtime_factor": round(seconds / wall_arr, 2),
        "array_loop_per_cycle_us": round(wall_arr / n * 1e6, 2),
        "node_step_realtime_factor": round(seconds / wall_node, 2),
        "node_step_per_period_us": round(wall_node / n * 1e6, 2),
        "replay_identical": bool(np.array_equal(last_obj, last_node, equal_nan=True)),
        "target": 50,
    }
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, set(range(os.cpu_count() or 1)))  # the supervisor's processes on every core
    sim_s, wall_run, wall_close, status = run_supervised(cfg, seconds)
    wall_sup = wall_run + wall_close
    sup_rtf = sim_s / wall_sup
    figures.update(
        supervisor_simulated_s=round(sim_s, 3),
        supervisor_wall_s=round(wall_sup, 4),
        supervisor_run_wall_s=round(wall_run, 4),
        supervisor_log_close_wall_s=round(wall_close, 4),
        supervisor_status=status,
        supervisor_realtime_factor=round(sup_rtf, 2),
        supervisor_over_bare=round(sup_rtf / rtf, 3),
        supervisor_over_bare_target=0.5,
    )
    if not args.json:
        print(f"{seconds:g} s simulated in {wall_obj:.3f} s wall: {rtf:.1f} x real time (target >= 50)")
        rows = (
            ("bare loop, objects (read -> law -> write)", "per_cycle_us"),
            ("array cycle (read_into -> law -> write_array)", "array_loop_per_cycle_us"),
            ("array path alone (read_into + write_array)", "node_step_per_period_us"),
        )
        for label, key in rows:
            print(f"  {label:48s} {figures[key]:8.2f} us per period")
        print(
            f"through the supervisor (lockstep, loop and recorder processes, log written): {sim_s:.2f} s simulated "
            f"in {wall_sup:.3f} s: {sup_rtf:.1f} x real time, {sup_rtf / rtf:.2f} of the bare loop (target >= 0.5)"
        )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
