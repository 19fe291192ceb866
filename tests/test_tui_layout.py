"""At 80 x 24: every key in the footer, the whole plan reachable, the event list's coalesced lines;
watching: no control shown or bound, a read-only banner. Headless, with the pilot; the live rig on a
stepped clock (see test_tui.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from textual import events
from textual.binding import Binding
from textual.containers import VerticalScroll
from textual.widgets import Input

from rig.stream import Event
from rig.supervisor.lifecycle import State
from rig.tui.app import RigApp
from rig.tui.bridge import LiveBridge, WatchBridge
from rig.tui.lines import LinesWidget
from rig.tui.screens import AckResetDialog, FileDialog, LimitsScreen, SetupScreen
from rig.tui.stepping import SteppedClock
from rig.tui.widgets import RIG_ACTIONS, EventList, KeyFooter, LimitsTable, key_name
from sim_backend.backend import SimBackend
from sim_backend.faults import Fault

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "procedures" / "paper" / "campaign.toml"  # the widest and longest plan table
SHORT = """
[procedure]
name = "layout-short"
[[segment]]
kind = "ramp"
force_N = 5000.0
duration_s = 0.2
[[segment]]
kind = "ramp"
force_N = 0.0
duration_s = 0.2
"""


def live_app(config, file: Path | str | None = CAMPAIGN, log_dir: Path | None = None) -> tuple[RigApp, SteppedClock]:
    clock = SteppedClock(config.control.rate_Hz)
    bridge = LiveBridge(config, SimBackend(config), backend_name="sim", clock=clock, log_dir=log_dir)
    return RigApp(bridge, file=str(file) if file else None), clock


async def press_in_one_go(pilot, keys: list[str]) -> None:
    """The keys as the terminal delivers them (key events through the app's driver, as Pilot.press
    sends them), then one wait for the screen. Pilot.press waits for the process to go idle after
    each key, which a live supervisor's threads make up to a second a key."""
    app = pilot.app
    for key in keys:
        event = events.Key(key, None)
        event.set_sender(app)
        app._driver.send_message(event)
    await pilot.pause()
    await pilot.wait_for_scheduled_animations()  # a scroll moves in steps
    await pilot.pause()


def footer(app: RigApp) -> str:
    return app.screen.query_one("#footer", KeyFooter).plain


def shown_bindings(*owners: object) -> list[Binding]:
    out = []
    for owner in owners:
        for b in getattr(owner, "BINDINGS", []):
            if isinstance(b, Binding) and b.show:
                out.extend(Binding(k.strip(), b.action, b.description) for k in b.key.split(","))
    return out


def assert_every_key_shown(app: RigApp, *owners: object) -> None:
    text = footer(app)
    lines = text.split("\n")
    assert len(lines) == 2 and all(len(line) <= 80 for line in lines), text  # nothing cut at 80 columns
    assert lines[0].startswith(" SPACE E-STOP ")
    for b in shown_bindings(*owners):
        assert f"{key_name(b)}" in text and b.description in text, (b.key, b.description, text)


async def test_every_key_is_in_the_footer_of_every_screen_and_dialog_at_80x24(cfg):
    app, clock = live_app(cfg)
    async with app.run_test(size=(80, 24)) as pilot:
        for key, screen in (("1", "monitor"), ("2", "limits"), ("3", "setup")):
            await pilot.press(key)
            assert app.current_mode == screen
            owners: list[object] = [RigApp, {"limits": LimitsScreen, "setup": SetupScreen}.get(screen)]
            assert_every_key_shown(app, *owners)
            for b in shown_bindings(RigApp):
                assert f" {b.key} {b.description} " in footer(app) or f"{b.key} {b.description}" in footer(app)
        text = footer(app)
        assert "q quit" in text and "↑↓←→ plan" in text and "f file" in text and "o browse" in text
        await pilot.press("o")
        assert isinstance(app.screen, FileDialog)
        assert_every_key_shown(app, FileDialog)
        await pilot.press("escape")
        await pilot.press("1")
        clock.step(10)
        await pilot.press("a")
        clock.step(400)
        app.tick()
        assert app.view.state == "armed", (app.message, app.focused, app.screen)
        backend = app.bridge.backend
        backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s, duration_s=0.02, channel="p1"))
        clock.step(50)
        app.tick()
        assert app.view.state == "tripped"
        await pilot.press("k")
        assert isinstance(app.screen, AckResetDialog)
        assert_every_key_shown(app, AckResetDialog)
        assert "enter acknowledge and reset" in footer(app) and "esc/n cancel" in footer(app)


async def test_the_whole_plan_is_reachable_with_the_arrow_keys_at_80x24(cfg, tmp_path):
    many = tmp_path / "many.toml"  # 30 segments: taller than the pane, and wider (every table is)
    many.write_text(
        '[procedure]\nname = "many"\n'
        + "".join(f'[[segment]]\nkind = "hold"\nname = "hold {k}"\nduration_s = 0.5\n' for k in range(30))
    )
    app, _ = live_app(cfg, many)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("3")
        box = app.screen.query_one("#plan-box", VerticalScroll)
        await pilot.pause()
        assert box.max_scroll_x > 0 and box.max_scroll_y > 0, "the table is larger than the pane"
        await press_in_one_go(pilot, ["right", "down"] * 40)
        assert (box.scroll_x, box.scroll_y) == (box.max_scroll_x, box.max_scroll_y)
        lines = app.plan_text.splitlines()
        region = box.scrollable_content_region
        assert box.scroll_x + region.width >= max(len(line) for line in lines)  # the widest line's end shown
        assert box.scroll_y + region.height >= len(lines)  # and the last line


async def test_every_limit_detector_is_reachable_with_the_arrow_keys_at_80x24(cfg):
    app, _ = live_app(cfg, file=None)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("2")
        table = app.screen.query_one("#limits", LimitsTable)
        await pilot.pause()
        assert table.row_count == len(cfg.limits.detector) and table.max_scroll_y > 0  # 32: more than fit
        await press_in_one_go(pilot, ["down"] * table.row_count)
        assert table.scroll_y == table.max_scroll_y


async def test_repeated_indications_are_one_line_of_the_event_list_with_a_count(cfg):
    app, clock = live_app(cfg, file=None)
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("2")
        clock.step(10)
        stream = app.bridge.supervisor.stream
        data = {"limit": "loop_overrun", "kind": "overrun", "channel": "lateness", "action": "indicate"}
        for k in range(312):  # as the loop publishes them on a busy machine
            stream.publish(Event(0.1 + 0.13 * k, "limit", "ready", "loop_overrun: late -> indicate", data))
        app.tick()
        await pilot.pause()
        events = app.screen.query_one("#events", EventList)
        text = events.plain.replace("\n", " ")
        assert text.count("loop_overrun") == 1
        assert "loop_overrun: late -> indicate x312, last 40.5 s" in " ".join(text.split())
        assert sum(1 for e in app.view.events if e.kind == "limit") == 312  # the feed keeps each event


@pytest.fixture(scope="module")
def closed_log(tmp_path_factory) -> Path:
    """A short run's log, written as rig tui writes one (a live bridge, its run engine)."""
    from rig.config import load_config

    out = tmp_path_factory.mktemp("watched")
    proc = out / "short.toml"
    proc.write_text(SHORT)
    config = load_config()
    clock = SteppedClock(config.control.rate_Hz)
    bridge = LiveBridge(config, SimBackend(config), backend_name="sim", clock=clock, log_dir=out)
    bridge.start()
    try:
        bridge.load(proc)
        clock.step(10)
        bridge.command("arm")
        clock.step(400)
        assert bridge.supervisor.state is State.ARMED
        bridge.command("run")
        clock.step(1500)
        assert bridge.supervisor.state is State.READY
    finally:
        bridge.close()
    return out / "layout-short.h5"


async def test_watching_shows_and_binds_no_control_and_says_it_only_watches(closed_log):
    bridge = WatchBridge(closed_log)
    app = RigApp(bridge)
    assert app.message[0] == f"watching {closed_log.name}: read-only; this UI sends nothing to the rig"
    async with app.run_test(size=(80, 24)) as pilot:
        for key in ("1", "2", "3"):
            await pilot.press(key)
            text = footer(app)
            assert text.startswith(f" WATCHING {closed_log}: read-only ")
            assert "E-STOP" not in text and "q quit" in text and "1 monitor" in text
            for b in shown_bindings(RigApp, SetupScreen):
                if b.action.startswith(RIG_ACTIONS) or b.action in ("focus_file", "browse"):
                    assert f"{b.key} {b.description}" not in text
            info = app.screen.query_one("#state-info", LinesWidget).plain
            assert info.startswith(f"watching {closed_log.name}: read-only")
        assert app.screen.query_one("#file", Input).disabled
        app.tick()
        message = app.message  # the watched run's end, read from the log
        assert message == ("watched run completed: procedure completed", True)
        for key in ("a", "r", "h", "c", "s", "d", "k", "space", "f", "o"):
            await pilot.press(key)
        app.tick()
        assert app.message == message and not bridge._pending  # nothing was sent, nothing refused
        assert isinstance(app.screen, SetupScreen) and app.focused is None  # no dialog, no field
        for action in ("estop", "command", "reset"):
            assert app.check_action(action, ()) is False
