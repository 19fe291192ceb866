"""Timing of the supervisor's 1 kHz loop paced to the wall clock, on the simulated rig, idle and loaded.

    python bench/loop_timing.py [--quick] [--json] [--seconds 60] [--cpu N] [--no-rt] [--spin-us 50]
                                [--no-stall-trip] [--no-load]

Runs the paper's curve case (33 kN with a +/-12.5 mm, 1 Hz bogie disturbance, speed compensation
on) through ``Supervisor(config, "sim", pacing="paced")``: the loop in a process of its own (real-time
priority and locked memory when the OS grants them), the front end in this one reading its rings.
Twice, for the same wall time (60 s; 3 s with --quick):

  idle    the loop and this front end only;
  loaded  the same loop while the recorder writes the test's HDF5 log (its own process), the terminal
          UI watches that log in another process on a pseudo-terminal (redrawing at 10 Hz), and
          another process generates reports (`rig report`) from a log, one after another.

Figures are for the cycles from arming on. Then the loop process is killed (SIGKILL) and the time the
front end takes to notice is measured. Prints, per run, the period, lateness and compute
percentiles, and one JSON object on the last line with ``lateness_p99_us_idle``,
``lateness_p99_us_loaded``, ``compute_p50_us``, ``compute_p99_us`` (loaded), ``realtime_granted``,
``loaded_over_idle_p99`` (target: <= 2) and ``loop_death_detection_s``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from rig.channels import CONTROL_INDEX  # noqa: E402
from rig.config import load_config  # noqa: E402
from rig.procedure import Envelope, check, load  # noqa: E402
from rig.session.engine import RunEngine  # noqa: E402
from rig.session.jobs import jobs_for  # noqa: E402
from rig.stream import SampleBlock  # noqa: E402
from rig.supervisor import Supervisor  # noqa: E402
from rig.supervisor.lifecycle import State  # noqa: E402
from rig.supervisor.limits import LimitsConfig, limits_config  # noqa: E402
from rig.supervisor.settings import supervisor_settings  # noqa: E402

C = CONTROL_INDEX
REPO = Path(__file__).resolve().parents[1]
RIG = [sys.executable, "-m", "rig.cli"]


def procedure_text(seconds: float) -> str:
    ramp = min(1.0, seconds / 6)
    sine = max(1.0, round(seconds - 2 * ramp - 0.5))
    return (
        '[procedure]\nname = "curve-33kN-1Hz"\n'
        f'[[segment]]\nkind = "ramp"\nforce_N = 33000\nduration_s = {ramp}\n'
        f'[[segment]]\nkind = "sine_disturbance"\namplitude_m = 0.0125\nfrequency_Hz = 1.0\ncycles = {sine}\n'
        f"taper_cycles = {min(1.0, sine / 2)}\n"
        f'[[segment]]\nkind = "ramp"\nforce_N = 0\nduration_s = {ramp}\n'
    )


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def mx(x: np.ndarray) -> float:
    return float(x.max()) if x.size else float("nan")


class Load:
    """The load beside the loaded run: a TUI watching the log on a pseudo-terminal, reports in a loop."""

    def __init__(self, log: Path, report_log: Path, work: Path) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []
        self._stop = threading.Event()
        self.reports = 0
        self.tui_bytes = 0
        env = dict(os.environ, COLUMNS="100", LINES="30", TERM="xterm-256color")
        master, slave = os.openpty()
        self._master = master
        self.procs.append(
            subprocess.Popen(
                [*RIG, "tui", "--watch", str(log)],
                stdin=slave,
                stdout=slave,
                stderr=slave,
                env=env,
                cwd=REPO,
                start_new_session=True,
            )
        )
        os.close(slave)
        self._threads = [
            threading.Thread(target=self._drain_tui, daemon=True),
            threading.Thread(target=self._reports, args=(report_log, work), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _drain_tui(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self._master], [], [], 0.1)
            if r:
                try:
                    self.tui_bytes += len(os.read(self._master, 65536))
                except OSError:
                    return

    def _reports(self, log: Path, work: Path) -> None:
        while not self._stop.is_set():
            out = work / f"report-{self.reports}"
            p = subprocess.Popen(
                [*RIG, "report", str(log), "--out", str(out), "--quiet"],
                cwd=REPO,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            self.procs.append(p)
            p.wait()
            self.reports += 1

    def stop(self) -> None:
        self._stop.set()
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        os.close(self._master)


def timed_run(cfg, settings, proc_file: Path, out_dir: Path | None, on_log=None) -> dict:
    """One paced run of the procedure through the run engine; the loop's timing columns from arming on."""
    sup = Supervisor(cfg, "sim", pacing="paced", settings=settings)
    sub = sup.stream.subscribe("bench", maxsize=1_000_000)
    blocks: list[np.ndarray] = []
    events = []
    done = threading.Event()

    def drain() -> None:
        while not done.is_set():
            for it in sub.get_all(timeout=0.05):
                (blocks.append(it.rows) if isinstance(it, SampleBlock) else events.append(it))

    t = threading.Thread(target=drain, daemon=True)
    try:
        sup.open()
        t.start()
        target = load(proc_file, cfg)
        (job,) = jobs_for(target, check(target, cfg, Envelope.from_config(cfg)))
        engine = RunEngine(sup, cfg, out_dir=out_dir, operator="bench", backend_name="sim", source="bench")
        result = engine.run_test(job, on_log=on_log)
        sup.flush()
    finally:
        done.set()
        t.join(5.0)
        notes = list(sup.realtime_notes)
        method = sup.pacer.method if sup.pacer is not None else ""
        sup.close()
    for it in sub.get_all():
        (blocks.append(it.rows) if isinstance(it, SampleBlock) else events.append(it))
    every = np.vstack(blocks)
    armed_from = int(np.argmax(every[:, C["state"]] != State.READY.code))
    rows = every[armed_from:]
    rows = rows[np.isin(rows[:, C["state"]], (State.ARMED.code, State.RUNNING.code, State.STOPPING.code))]
    period, late, comp = rows[:, C["period"]], rows[:, C["lateness"]], rows[:, C["compute"]]
    return {
        "status": result.status.value,
        "reason": result.reason,
        "cycles": int(rows.shape[0]),
        "period_p50_us": pct(period, 50) * 1e6,
        "period_p99_us": pct(period, 99) * 1e6,
        "period_max_us": mx(period) * 1e6,
        "lateness_p50_us": pct(late, 50) * 1e6,
        "lateness_p99_us": pct(late, 99) * 1e6,
        "lateness_p999_us": pct(late, 99.9) * 1e6,
        "lateness_max_us": mx(late) * 1e6,
        "compute_p50_us": pct(comp, 50) * 1e6,
        "compute_p99_us": pct(comp, 99) * 1e6,
        "compute_max_us": mx(comp) * 1e6,
        "late_over_1ms": int(np.sum(late > 1e-3)),
        "limit_events": dict(Counter(e.data.get("limit") for e in events if e.kind == "limit")),
        "realtime": notes,
        "realtime_granted": {
            str(e.data.get("realtime")): bool(e.data.get("granted")) for e in events if "realtime" in e.data
        },
        "sleep_method": method,
    }


def death_detection_s(cfg) -> float:
    """SIGKILL the loop's process of an open supervisor; seconds until the front end has noticed."""
    sup = Supervisor(cfg, "sim", pacing="paced")
    try:
        sup.open()
        sup.start_thread()
        time.sleep(0.5)
        assert sup._proc is not None
        t0 = time.monotonic()
        os.kill(sup._proc.pid, signal.SIGKILL)
        while not sup._loop_dead:
            time.sleep(0.0005)
        return time.monotonic() - t0
    finally:
        sup.close()


def show(name: str, r: dict) -> None:
    print(f"{name}: {r['cycles']} paced cycles from arming on, run {r['status']}")
    print(
        f"  lateness p50 {r['lateness_p50_us']:8.1f} us  p99 {r['lateness_p99_us']:8.1f}  "
        f"p99.9 {r['lateness_p999_us']:8.1f}  max {r['lateness_max_us']:8.1f}; later than 1 ms: {r['late_over_1ms']}"
    )
    print(
        f"  compute  p50 {r['compute_p50_us']:8.1f} us  p99 {r['compute_p99_us']:8.1f}  max {r['compute_max_us']:8.1f}"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="3 s runs instead of 60 s")
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    ap.add_argument("--seconds", type=float, default=None, help="wall time of each run (default 60)")
    ap.add_argument("--cpu", type=int, default=None, help="pin the loop to this CPU")
    ap.add_argument("--no-rt", action="store_true", help="do not ask for SCHED_FIFO or mlockall")
    ap.add_argument("--spin-us", type=float, default=None, help="spin this long before each deadline")
    ap.add_argument("--no-load", action="store_true", help="the idle run only")
    ap.add_argument(
        "--no-stall-trip",
        action="store_true",
        help="overrun detectors only indicate, so a stall is measured instead of ending the run",
    )
    args = ap.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (3.0 if args.quick else 60.0)
    say = (lambda *a: None) if args.json else print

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

    with tempfile.TemporaryDirectory(prefix="rig-loop-timing-") as tmp:
        work = Path(tmp)
        proc_file = work / "curve.toml"
        proc_file.write_text(procedure_text(seconds))
        idle = timed_run(cfg, s, proc_file, None)
        show("idle", idle)
        loaded = None
        load_info: dict = {}
        if not args.no_load:
            short = work / "short.toml"
            short.write_text(procedure_text(3.0))
            subprocess.run(
                [*RIG, "run", str(short), "--out", str(work / "for-reports"), "--quiet"],
                cwd=REPO,
                check=True,
                stdout=subprocess.DEVNULL,
            )
            report_log = next((work / "for-reports").glob("*.h5"))
            holder: dict = {}

            def started(log: Path) -> None:
                holder["load"] = Load(log, report_log, work)

            (work / "loaded").mkdir()
            try:
                loaded = timed_run(cfg, s, proc_file, work / "loaded", on_log=started)
            finally:
                if "load" in holder:
                    ld = holder["load"]
                    ld.stop()
                    load_info = {"reports_generated": ld.reports, "tui_bytes_drawn": ld.tui_bytes}
            show("loaded (recorder, TUI watching at 10 Hz, reports)", loaded)
            say(f"  load: {load_info}")
        detect = death_detection_s(cfg)
        say(f"loop process killed: the front end noticed after {detect * 1e3:.1f} ms")

    main_run = loaded or idle
    ratio = loaded["lateness_p99_us"] / idle["lateness_p99_us"] if loaded else float("nan")
    out = {
        "bench": "loop_timing",
        "seconds": seconds,
        "idle": idle,
        "loaded": loaded,
        "load": load_info,
        "lateness_p99_us_idle": idle["lateness_p99_us"],
        "lateness_p99_us_loaded": loaded["lateness_p99_us"] if loaded else None,
        "compute_p50_us": main_run["compute_p50_us"],
        "compute_p99_us": main_run["compute_p99_us"],
        "realtime_granted": main_run["realtime_granted"],
        "loaded_over_idle_p99": ratio,
        "loaded_over_idle_target_met": bool(ratio <= 2.0) if loaded else None,
        "loop_death_detection_s": detect,
    }
    say(
        f"lateness p99: idle {idle['lateness_p99_us']:.0f} us, loaded "
        f"{out['lateness_p99_us_loaded'] if loaded else float('nan'):.0f} us: ratio {ratio:.2f} (target <= 2)"
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
