"""Watch mode: the UI reads the log of a run that 'rig run' is writing in another process.

The run is a real ``rig run`` subprocess on the simulated rig. The UI shows it live, offers and
binds no command (it cannot reach that supervisor), and closing it leaves the run going; the run
is then ended with Ctrl-C (SIGINT) as an engineer would, and its closed log reads as aborted.
"""

from __future__ import annotations

import asyncio
import signal
import subprocess
import sys
import time
from pathlib import Path

from rig.errors import LogError
from rig.tui.app import RigApp
from rig.tui.bridge import WatchBridge
from rig.tui.lines import LinesWidget
from rig.tui.widgets import KeyFooter

ROOT = Path(__file__).resolve().parents[1]

LONG = """
[procedure]
name = "watched"
[[segment]]
kind = "ramp"
name = "up"
force_N = 10000.0
duration_s = 0.3
[[segment]]
kind = "hold"
name = "hold 10 kN"
duration_s = 3600.0
"""


def open_when_ready(path: Path, timeout_s: float = 60.0) -> WatchBridge:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if path.exists():
                return WatchBridge(path)
        except LogError:  # being created (locked) or not yet a complete rig log
            pass
        if time.monotonic() > deadline:
            raise AssertionError(f"{path}: never became readable")
        time.sleep(0.05)


async def until(app: RigApp, cond, what: str, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        app.tick()
        if cond():
            return
        if time.monotonic() > deadline:
            raise AssertionError(
                f"gave up waiting for {what}; view state {app.view.state if app.view else '?'}, message {app.message}"
            )
        await asyncio.sleep(0.05)


async def test_watching_a_run_in_another_process_shows_it_and_leaves_it_alone(tmp_path):
    proc_file = tmp_path / "watched.toml"
    proc_file.write_text(LONG)
    out = tmp_path / "out"
    run = subprocess.Popen(
        [sys.executable, "-m", "rig.cli", "run", str(proc_file), "--backend", "sim", "--out", str(out), "--quiet"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        bridge = open_when_ready(out / "watched.h5")
        app = RigApp(bridge)
        async with app.run_test(size=(80, 24)) as pilot:
            await until(app, lambda: app.view.state == "running" and bridge.feed.rows_seen > 0, "the run live")
            rows = bridge.feed.rows_seen
            await until(app, lambda: bridge.feed.rows_seen > rows, "more rows as the log grows")
            assert app.view.mode == "watch" and app.view.note == "log running"
            assert "watching watched.h5: read-only" in app.screen.query_one("#state-info", LinesWidget).plain
            q = app.view.queue  # the procedure from the log, checked again
            assert q.items[0][:2] == ("watched", "running") and q.segment == "2/2 hold 10 kN (hold)"
            assert 0 < q.progress < 0.01 and 3590 < q.time_left_s < 3600.3
            assert abs(bridge.feed.value("force_command") - 10_000.0) < 1.0
            footer = app.screen.query_one("#footer", KeyFooter).plain
            assert footer.startswith(" WATCHING ") and "read-only" in footer and "E-STOP" not in footer
            for key in ("s", "space", "a", "h"):  # no control is offered, nor bound: nothing is sent
                await pilot.press(key)
            app.tick()
            assert not bridge._pending and "refused" not in app.message[0]
            assert app.view.state == "running"
            await pilot.press("q")  # watching: quits at once, the run goes on
        assert bridge.closed
        time.sleep(0.3)
        assert run.poll() is None, "closing the watching UI stopped the run"
        run.send_signal(signal.SIGINT)  # the engineer at the other terminal stops it
        _, err = run.communicate(timeout=60)
        assert run.returncode == 4, err
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    bridge = WatchBridge(out / "watched.h5")  # the closed log
    app = RigApp(bridge)
    async with app.run_test(size=(80, 24)):
        await until(app, lambda: app.view.state == "ready", "the final state")
        assert app.view.note.startswith("log aborted")
        assert bridge.feed.run_ends and bridge.feed.run_ends[-1]["status"] == "stopped"
        assert app.view.queue.items[0][1] == "stopped"
