"""CPU cost of the terminal UI's redraws at the chosen UI rate, while a test runs.

    python bench/tui_cost.py [--quick] [--json] [--seconds 20] [--rate 20] [--rounds 5]

Runs ``rig tui`` as the command does (simulated rig paced at real time on its own thread, the
UI polling it at ``--rate`` Hz) headless at 80x24 on the monitor screen (the plots: the most
expensive screen), runs the paper's Figure 13 procedure and measures, over ``--seconds`` of the
run, the CPU time of the UI thread (``time.thread_time()`` in that thread: the stream drain, the
view, every widget update and the compositor's redraw). The headless driver does not write to a
terminal; that write is the terminal emulator's work, not this process's. Also reports what the
loop saw meanwhile (its lateness and overruns, with the loop-timing limit detectors set to
indicate so that a stall of the machine does not trip the run halfway), the rows the UI dropped,
and the same figures for a baseline: the same process and run with the UI not redrawing.

Then, on the same headless app and live rig, the time of a screen switch: from the key press to the
new screen's first complete render, the first time a screen is shown (built) and again.

Targets: under 10 % of one core; a screen switch under 300 ms. The last line is one JSON object
(``--json``: only that line).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from rig.channels import CONTROL_INDEX  # noqa: E402
from rig.config import RigConfig, load_config  # noqa: E402
from rig.stream import SampleBlock  # noqa: E402
from rig.supervisor.lifecycle import State  # noqa: E402
from rig.supervisor.limits import LimitsConfig, limits_config  # noqa: E402
from rig.tui.app import UI_RATE_HZ, RigApp  # noqa: E402
from rig.tui.bridge import LiveBridge  # noqa: E402

PROCEDURE = ROOT / "procedures" / "paper" / "fig13_33kN_0p5Hz.toml"
TARGET = 0.10


def indicate_overruns(config: RigConfig) -> RigConfig:
    """The configuration with the loop-timing detectors only indicating: a stall of this (virtual)
    machine must not trip the run halfway and change what is being measured; the lateness figures
    are reported instead."""
    dets = tuple(
        dataclasses.replace(d, action="indicate") if d.kind == "overrun" else d for d in limits_config(config).detector
    )
    return config.replace(limits=LimitsConfig(dets))


async def wait_state(app: RigApp, state: State, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while app.bridge.supervisor.state is not state:
        if time.monotonic() > deadline:
            raise RuntimeError(f"not {state.label} after {timeout_s} s: {app.bridge.state.label}, {app.message}")
        await asyncio.sleep(0.05)


async def start_the_run(app: RigApp, pilot) -> None:  # type: ignore[no-untyped-def]
    """Arm (once the loop is ready: an arm before is refused) and run the loaded procedure."""
    await wait_state(app, State.READY)
    await pilot.press("a")
    await wait_state(app, State.ARMED)
    await pilot.press("r")
    await wait_state(app, State.RUNNING)


async def measure(seconds: float, rate_Hz: float, ui: bool = True) -> dict:
    config = indicate_overruns(load_config())
    bridge = LiveBridge.create(config, "sim", realtime=True)
    app = RigApp(bridge, ui_rate_Hz=rate_Hz, file=str(PROCEDURE))
    ticks = 0
    tick = app.tick

    def counted() -> None:
        nonlocal ticks
        ticks += 1
        tick()

    app.tick = counted  # type: ignore[method-assign]
    async with app.run_test(size=(80, 24)) as pilot:
        await start_the_run(app, pilot)
        await asyncio.sleep(1.0)  # the plots fill, the procedure is well under way
        app.polling = ui  # baseline: the same process and run, no UI redraws
        pacer = bridge.supervisor.pacer
        over0 = pacer.overruns if pacer else 0
        ticks0, drop0 = ticks, bridge.feed.dropped_rows
        loop = bridge.supervisor.stream.subscribe("bench", maxsize=1_000_000)  # the loop's own timing
        cpu0, wall0 = time.thread_time(), time.perf_counter()
        await asyncio.sleep(seconds)
        cpu, wall = time.thread_time() - cpu0, time.perf_counter() - wall0
        n_ticks = ticks - ticks0
        state = bridge.supervisor.state.label
        overruns = (pacer.overruns - over0) if pacer else None
        bridge.supervisor.stream.unsubscribe(loop)
        blocks = [it.rows for it in loop.get_all() if isinstance(it, SampleBlock)]
        await pilot.press("s")
    rows = np.vstack(blocks)
    late = rows[:, CONTROL_INDEX["lateness"]]
    period = rows[:, CONTROL_INDEX["period"]]
    fraction = cpu / wall
    return {
        "bench": "tui_cost",
        "ui_rate_Hz": rate_Hz,
        "screen": "monitor 80x24",
        "measured_s": round(wall, 3),
        "state_at_end": state,  # running: nothing stopped the run meanwhile
        "ticks": n_ticks,
        "ticks_per_s": round(n_ticks / wall, 2),
        "ui_thread_cpu_s": round(cpu, 4),
        "ui_cpu_fraction_of_core": round(fraction, 4),
        "ms_per_tick": round(1e3 * cpu / max(n_ticks, 1), 3),
        "target_fraction": TARGET,
        "ok": fraction < TARGET,
        "loop_cycles_during": int(rows.shape[0]),
        "loop_overruns_during": overruns,
        "loop_lateness_p99_ms": round(float(np.percentile(late, 99)) * 1e3, 3),
        "loop_lateness_max_ms": round(float(late.max()) * 1e3, 3),
        "loop_period_max_ms": round(float(period.max()) * 1e3, 3),
        "ui_dropped_rows": bridge.feed.dropped_rows - drop0,
        "realtime_notes": bridge.supervisor.realtime_notes,
    }


SWITCH_TARGET_MS = 300.0
SWITCH_KEYS = (("2", "limits"), ("3", "setup"), ("1", "monitor"))


async def measure_switch(rounds: int, rate_Hz: float) -> dict:
    """Screen switches on the headless app with the live simulated rig running Figure 13: the time
    from the key press to the new screen's first complete render (the compositor's update of that
    screen handed to the display; the headless driver then writes nothing). The first switch to a
    screen builds it (cold); the later ones show it again (warm)."""
    config = indicate_overruns(load_config())
    bridge = LiveBridge.create(config, "sim", realtime=True)
    app = RigApp(bridge, ui_rate_Hz=rate_Hz, file=str(PROCEDURE))
    shown: list[tuple[float, object]] = []
    display = app._display

    def timed_display(screen, renderable) -> None:  # type: ignore[no-untyped-def]
        display(screen, renderable)
        if renderable is not None:
            shown.append((time.perf_counter(), screen))

    app._display = timed_display  # type: ignore[method-assign]
    built = {"monitor"}  # shown at start
    cold: dict[str, float] = {}
    warm: dict[str, list[float]] = {name: [] for _, name in SWITCH_KEYS}
    async with app.run_test(size=(80, 24)) as pilot:
        await start_the_run(app, pilot)
        await asyncio.sleep(1.0)  # the plots fill, events accumulate
        for _ in range(rounds):
            for key, name in SWITCH_KEYS:
                before = app.screen
                app.set_focus(None)  # the screen keys act when no field has the focus
                del shown[:]
                t0 = time.perf_counter()
                await pilot.press(key)
                while not any(scr is app.screen and scr is not before for _, scr in shown):
                    if time.perf_counter() - t0 > 60:
                        raise RuntimeError(f"key {key}: {name} not shown; focus {app.focused}, on {app.screen}")
                    await asyncio.sleep(0.001)
                t = next(t for t, scr in shown if scr is app.screen) - t0
                assert app.current_mode == name
                if name in built:
                    warm[name].append(1e3 * t)
                else:
                    cold[name] = 1e3 * t
                    built.add(name)
                await asyncio.sleep(0.3)  # a few UI ticks on the new screen, as an operator would look
        await pilot.press("s")
    worst = max(list(cold.values()) + [max(w) for w in warm.values() if w])
    return {
        "switch_rounds": rounds,
        "switch_cold_ms": {k: round(v, 1) for k, v in cold.items()},
        "switch_warm_ms_max": {k: round(max(v), 1) for k, v in warm.items() if v},
        "switch_warm_ms_median": {k: round(float(np.median(v)), 1) for k, v in warm.items() if v},
        "switch_worst_ms": round(worst, 1),
        "switch_target_ms": SWITCH_TARGET_MS,
        "switch_ok": worst < SWITCH_TARGET_MS,
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="measure 4 s instead of 20")
    p.add_argument("--seconds", type=float, default=None, help="seconds of the run to measure (default 20)")
    p.add_argument("--rate", type=float, default=UI_RATE_HZ, help=f"UI rate in Hz (default {UI_RATE_HZ:g})")
    p.add_argument("--rounds", type=int, default=None, help="rounds of screen switches 1-2-3 (default 5)")
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    args = p.parse_args(argv)
    seconds = args.seconds if args.seconds is not None else (4.0 if args.quick else 20.0)
    rounds = args.rounds if args.rounds is not None else (2 if args.quick else 5)
    base = asyncio.run(measure(seconds, args.rate, ui=False))
    result = asyncio.run(measure(seconds, args.rate))
    result.update(asyncio.run(measure_switch(rounds, args.rate)))
    result["baseline_no_ui"] = {
        k: base[k]
        for k in (
            "ui_cpu_fraction_of_core",
            "loop_overruns_during",
            "loop_lateness_p99_ms",
            "loop_lateness_max_ms",
            "loop_period_max_ms",
        )
    }
    result["ok"] = bool(result["ok"] and result["switch_ok"])
    if args.json:
        print(json.dumps(result))
        return 0 if result["ok"] else 1
    print(
        f"UI thread at {args.rate:g} Hz: {100 * result['ui_cpu_fraction_of_core']:.1f} % of one core "
        f"({result['ms_per_tick']:.2f} ms CPU per tick, {result['ticks']} ticks in {result['measured_s']:.1f} s); "
        f"loop meanwhile: {result['loop_overruns_during']} overruns in {result['loop_cycles_during']} cycles, "
        f"lateness p99 {result['loop_lateness_p99_ms']} ms, max {result['loop_lateness_max_ms']} ms",
        file=sys.stderr,
    )
    b = result["baseline_no_ui"]
    print(
        f"baseline without UI redraws: {100 * b['ui_cpu_fraction_of_core']:.1f} % in the UI thread; loop "
        f"{b['loop_overruns_during']} overruns, lateness p99 {b['loop_lateness_p99_ms']} ms, max "
        f"{b['loop_lateness_max_ms']} ms",
        file=sys.stderr,
    )
    print(
        f"screen switch, key press to the new screen's first render: first time {result['switch_cold_ms']} ms, "
        f"again (max) {result['switch_warm_ms_max']} ms; worst {result['switch_worst_ms']} ms "
        f"(target {SWITCH_TARGET_MS:g} ms)",
        file=sys.stderr,
    )
    print(json.dumps(result))
    return 0 if result["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
