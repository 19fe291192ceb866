"""Snapshots of the main screens at 80 x 24 (pytest-textual-snapshot; update with --snapshot-update).

Deterministic: the supervisor thread runs on a stepped clock, granted an exact number of cycles
before the UI starts and none after, so the feed is frozen; the simulated rig is seeded; nothing
on screen shows the wall clock (times are the run's simulated time, loop timing is the stepped
clock's exact period).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rig.config import load_config
from rig.supervisor.lifecycle import State
from rig.tui.app import RigApp
from rig.tui.bridge import LiveBridge
from rig.tui.stepping import SteppedClock
from sim_backend.backend import SimBackend
from sim_backend.faults import Fault

ROOT = Path(__file__).resolve().parents[1]
PROCEDURE = "procedures/paper/fig13_33kN_0p5Hz.toml"
SIZE = (80, 24)


@pytest.fixture(autouse=True)
def _in_repo(monkeypatch):
    monkeypatch.chdir(ROOT)  # relative paths on screen, the same on every machine


def frozen_app(trip: bool = False) -> RigApp:
    """The UI on a run of the paper's Figure 13 procedure, 6 s in (or tripped at 6 s), feed frozen."""
    config = load_config()
    clock = SteppedClock(config.control.rate_Hz)
    backend = SimBackend(config)
    bridge = LiveBridge(config, backend, backend_name="sim", clock=clock)
    bridge.start()
    bridge.load(PROCEDURE)
    clock.step(10)
    bridge.command("arm")
    clock.step(400)
    assert bridge.supervisor.state is State.ARMED
    bridge.command("run")
    clock.step(6000)
    if trip:
        backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s, duration_s=0.02, channel="p2"))
        clock.step(100)
        assert bridge.supervisor.state is State.TRIPPED
    return RigApp(bridge)


def test_monitor_screen(snap_compare):
    assert snap_compare(frozen_app(), terminal_size=SIZE)


def test_limits_and_events_screen(snap_compare):
    assert snap_compare(frozen_app(), press=["2"], terminal_size=SIZE)


def test_setup_screen(snap_compare):
    assert snap_compare(frozen_app(), press=["3"], terminal_size=SIZE)


def test_tripped_with_the_acknowledge_dialog(snap_compare):
    assert snap_compare(frozen_app(trip=True), press=["k"], terminal_size=SIZE)
