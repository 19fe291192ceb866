"""The terminal UI driven headless with its pilot, on the in-process simulated rig.

The supervisor runs on its own thread, lockstep (as fast as it computes), so a few seconds of
simulated time pass in a fraction of a second. Tests wait for what the UI shows (state, messages),
never for a time; the timeouts only guard against a hang.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

import pytest
from textual.widgets import Input, Select, Static

from rig.channels import CONTROL_INDEX as C
from rig.config import RigConfig, load_config
from rig.logs import open_log
from rig.supervisor.lifecycle import State
from rig.tui.app import RigApp
from rig.tui.bridge import LiveBridge
from rig.tui.lines import LinesWidget
from rig.tui.screens import AckResetDialog, FileDialog
from rig.tui.stepping import SteppedClock
from rig.tui.widgets import KeyFooter, LimitsTable, MessageBar
from sim_backend.backend import SimBackend
from sim_backend.faults import Fault

SHORT = """
[procedure]
name = "tui-short"
[[segment]]
kind = "ramp"
name = "up"
force_N = 10000.0
duration_s = 0.3
[[segment]]
kind = "hold"
name = "hold 10 kN"
duration_s = 0.4
[[segment]]
kind = "ramp"
name = "down"
force_N = 0.0
duration_s = 0.3
"""

LONG = """
[procedure]
name = "tui-long"
[[segment]]
kind = "ramp"
name = "up"
force_N = 10000.0
duration_s = 0.3
[[segment]]
kind = "hold"
name = "hold 10 kN"
duration_s = 600.0
"""

CAMPAIGN = """
[campaign]
name = "tui-two"
[[test]]
name = "first"
[[test.segment]]
kind = "ramp"
force_N = 5000.0
duration_s = 0.2
[[test.segment]]
kind = "ramp"
force_N = 0.0
duration_s = 0.2
[[test]]
name = "second"
[[test.segment]]
kind = "hold"
duration_s = 0.3
"""

TOO_BIG = """
[procedure]
name = "tui-too-big"
[[segment]]
kind = "ramp"
force_N = 900000.0
duration_s = 1.0
"""


@pytest.fixture(scope="module")
def config() -> RigConfig:
    return load_config()


def write(tmp_path: Path, name: str, text: str) -> str:
    p = tmp_path / name
    p.write_text(text)
    return str(p)


class Rig:
    """The app, its bridge and the simulated rig, with the loop's thread run in granted steps."""

    def __init__(self, config: RigConfig, file: str | None = None, log_dir: Path | None = None) -> None:
        self.backend = SimBackend(config)
        self.clock = SteppedClock(config.control.rate_Hz)
        self.bridge = LiveBridge(
            config, self.backend, backend_name="sim", clock=self.clock, log_dir=log_dir, operator="tess"
        )
        self.app = RigApp(self.bridge, file=file)

    @property
    def state(self) -> str:
        return self.app.view.state if self.app.view is not None else ""

    def run_until(self, cond: Callable[[], bool], what: str, chunk: int = 50, max_s: float = 120.0) -> None:
        """Let the loop run, ``chunk`` cycles at a time, until the UI shows ``cond`` (after a poll)."""
        limit = self.clock.cycles_done + int(max_s * self.clock.rate_Hz)
        while True:
            self.app.tick()
            if cond():
                return
            if self.clock.cycles_done > limit:
                raise AssertionError(
                    f"{what}: not shown after {max_s} s of simulated time; state {self.state}, "
                    f"message {self.app.message}"
                )
            target = self.clock.grant(chunk)
            assert self.clock.wait_done(target, timeout_s=30.0), "the loop thread stopped taking cycles"

    def reach(self, state: str, max_s: float = 120.0) -> None:
        self.run_until(lambda: self.state == state, f"state {state}", max_s=max_s)

    def run_for(self, seconds: float) -> None:
        t0 = self.bridge.feed.time_s
        self.run_until(lambda: self.bridge.feed.time_s >= t0 + seconds, f"{seconds} s more")

    def banner_word(self) -> str:
        return str(self.app.screen.query_one("#state-word", Static).content).replace(" ", "")

    async def arm(self, pilot) -> None:
        await pilot.press("a")
        self.reach("armed")

    async def arm_and_run(self, pilot) -> None:
        await self.arm(pilot)
        await pilot.press("r")
        self.reach("running")

    def supply_down(self) -> None:
        limit = self.bridge.supervisor.settings.safe_supply_pressure_Pa
        self.run_until(lambda: self.bridge.feed.value("supply_pressure") < 0.5 * limit, "supply pressure down")

    def loaded(self) -> None:
        assert self.bridge.queue is not None, self.app.message


# -- a run ---------------------------------------------------------------------------------------------
async def test_arm_and_run_a_short_procedure_to_completion(config, tmp_path):
    rig = Rig(config, write(tmp_path, "short.toml", SHORT))
    app, feed = rig.app, rig.bridge.feed
    async with app.run_test(size=(80, 24)) as pilot:
        rig.loaded()
        assert "estimated duration: 1.0 s in 3 segment(s)" in app.plan_text  # the 'rig check' table
        rig.reach("ready")
        await rig.arm(pilot)
        assert rig.banner_word() == "ARMED"
        await pilot.press("r")
        rig.run_until(lambda: rig.state == "running" and feed.segment is not None, "the first segment")
        assert app.view.queue.segment == "1/3 up (ramp)"
        assert app.view.queue.items[0][1] == "running"
        rig.run_until(lambda: bool(feed.run_ends), "the end of the run")
        rig.reach("ready")
        assert feed.run_ends[-1]["status"] == "completed"
        assert app.message == ("run completed: procedure completed", True)
        assert app.view.queue.items == (("tui-short", "completed", pytest.approx(1.0)),)
        assert rig.banner_word() == "READY"
        assert "all 1 test(s) done" in app.screen.query_one("#queue", LinesWidget).plain
        assert feed.segment is not None and feed.segment.name == "down"


async def test_the_monitor_shows_readouts_with_units_and_progress(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app = rig.app
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        rig.run_for(1.0)  # up to 10 kN in 0.3 s, then holding it
        labels = {label: (value, unit) for label, value, unit in app.view.readouts}
        assert set(labels) == {
            "force cmd",
            "force",
            "p1",
            "p2",
            "dp",
            "velocity",
            "position",
            "valve cmd",
            "supply",
            "speed comp",
        }
        assert labels["force cmd"] == ("  +10.00", "kN") and labels["supply"][1] == "MPa"
        assert abs(float(labels["force"][0]) - 10.0) < 0.5
        assert labels["speed comp"][1] == ""
        text = app.screen.query_one("#readouts", LinesWidget).plain
        assert " force cmd    +10.00 kN\n" in text and re.search(r"\n supply +28\.\d\d MPa\n", text)
        q = app.view.queue
        assert q.segment == "2/2 hold 10 kN (hold)" and 0 < q.progress < 0.01
        assert q.time_left_s == pytest.approx(600.3 - rig.bridge.feed.run_running_s)
        health = app.screen.query_one("#health", LinesWidget).plain
        assert health == " loop 1000 Hz  late 0.00/0.00 ms  overruns 0  missed 0  dropped 0"


async def test_hold_freezes_the_procedure_and_resume_continues_it(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, feed = rig.app, rig.bridge.feed
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        rig.run_for(0.1)
        await pilot.press("h")
        rig.reach("holding")
        assert rig.banner_word() == "HOLDING"
        held, fc = feed.run_running_s, feed.value("force_command")
        rig.run_for(0.5)
        assert feed.run_running_s == held  # progress does not move while held
        assert feed.value("force_command") == fc  # nor does the force command
        await pilot.press("c")
        rig.reach("running")
        rig.run_until(lambda: feed.run_running_s > held + 0.1, "progress after resume")
        await pilot.press("s")
        rig.reach("ready")
        assert feed.run_ends[-1]["status"] == "stopped"
        assert app.view.queue.items[0][1] == "stopped"


async def test_a_campaign_runs_its_tests_in_turn(config, tmp_path):
    rig = Rig(config, write(tmp_path, "campaign.toml", CAMPAIGN))
    app, feed = rig.app, rig.bridge.feed
    async with app.run_test(size=(80, 24)) as pilot:
        rig.loaded()
        assert [i[0] for i in app.view.queue.items] == ["first", "second"]
        await rig.arm(pilot)
        await pilot.press("r")
        rig.run_until(lambda: len(feed.run_ends) == 2, "both tests")
        rig.reach("ready")
        assert [i[1] for i in app.view.queue.items] == ["completed", "completed"]
        assert [e["status"] for e in feed.run_ends] == ["completed", "completed"]


# -- trips, refusals ---------------------------------------------------------------------------------------
async def test_a_fault_trips_the_rig_and_a_reset_needs_an_acknowledgement(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, feed, backend = rig.app, rig.bridge.feed, rig.backend
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s + 0.01, duration_s=0.05, channel="p1"))
        rig.reach("tripped")
        assert rig.banner_word() == "TRIPPED"
        assert "p1_validity" in app.view.trip_reason
        assert "last tripped: p1_validity" in app.screen.query_one("#state-info", LinesWidget).plain
        assert feed.run_ends[-1]["status"] == "tripped"
        await pilot.press("2")
        assert str(app.screen.query_one(LimitsTable).get_cell("p1_validity", "state")) == "fired"
        rig.supply_down()
        await pilot.press("k")
        assert isinstance(app.screen, AckResetDialog)
        assert "p1_validity" in str(app.screen.query_one("#ack-reason", Static).content)
        await pilot.press("escape")  # not acknowledged: nothing is sent
        assert not isinstance(app.screen, AckResetDialog)
        assert app.message == ("reset cancelled: the trip is not acknowledged", False)
        rig.run_for(0.1)
        assert rig.state == "tripped"
        await pilot.press("k")
        await pilot.press("enter")
        rig.reach("ready")
        assert str(app.screen.query_one(LimitsTable).get_cell("p1_validity", "state")) == "armed"
        await rig.arm(pilot)  # and the rig arms again after the reset


async def test_a_reset_refused_by_the_supervisor_shows_why(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, backend = rig.app, rig.backend
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s, duration_s=0.02, channel="p1"))
        rig.reach("tripped")  # still pressurised this cycle
        await pilot.press("k")
        await pilot.press("enter")
        rig.run_until(lambda: "refused" in app.message[0], "the refusal")
        text, ok = app.message  # the supervisor's reason: supply still up, or bypass still closed
        assert not ok and text.startswith(("reset refused: supply pressure", "reset refused: the bypass valves"))
        assert rig.state == "tripped"


async def test_an_action_refused_in_this_state_shows_why(config, tmp_path):
    rig = Rig(config, write(tmp_path, "short.toml", SHORT))
    app = rig.app
    async with app.run_test(size=(80, 24)) as pilot:
        rig.reach("ready")
        await pilot.press("r")
        rig.run_until(lambda: "refused" in app.message[0], "the refusal")
        text, ok = app.message
        assert not ok
        assert text.startswith("'run' refused in state ready: allowed from ready: arm")
        bar = app.screen.query_one("#message", MessageBar)
        assert bar.has_class("-refused") and "'run' refused in state ready" in str(bar.content)
        await pilot.press("h")
        rig.run_until(lambda: app.message[0].startswith("'hold' refused"), "the hold refusal")
        await pilot.press("k")  # reset with nothing to reset
        rig.run_until(lambda: app.message[0].startswith("'reset' refused"), "the reset refusal")
        assert rig.state == "ready"
        await rig.arm(pilot)
        rig.bridge.queue = None  # armed, but nothing to run
        await pilot.press("r")
        rig.run_until(lambda: "no procedure loaded" in app.message[0], "no-procedure refusal")
        assert rig.state == "armed"


async def test_a_file_the_check_refuses_is_not_queued_and_says_why(config, tmp_path):
    rig = Rig(config, write(tmp_path, "big.toml", TOO_BIG))
    app = rig.app
    async with app.run_test(size=(80, 24)) as pilot:
        assert rig.bridge.queue is None
        assert app.message[0].startswith("check failed:") and not app.message[1]
        assert "force_N" in app.plan_text and "900000" in app.plan_text
        await pilot.press("3")
        assert str(app.screen.query_one("#plan", Static).content).startswith("check failed:")
        await pilot.press("f")  # type a path and press enter
        field = app.screen.query_one("#file", Input)
        field.value = write(tmp_path, "short.toml", SHORT)
        await pilot.press("enter")
        rig.loaded()
        assert app.message == ("checked short.toml: 1 test(s), may run (arm, then run)", True)
        assert app.focused is None  # keys act on the rig again


# -- emergency stop from every screen ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "where",
    [
        "monitor-ready",
        "monitor-running",
        "limits-armed",
        "setup-typing-running",
        "file-dialog-holding",
        "ack-dialog-tripped",
    ],
)
async def test_the_emergency_stop_key_works_from_every_screen(config, tmp_path, where):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, feed, backend = rig.app, rig.bridge.feed, rig.backend
    async with app.run_test(size=(80, 24)) as pilot:
        rig.reach("ready")
        if where.endswith("armed"):
            await rig.arm(pilot)
        elif not where.endswith("ready"):
            await rig.arm_and_run(pilot)
        if where.endswith("holding"):
            await pilot.press("h")
            rig.reach("holding")
        if where.endswith("tripped"):
            backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s + 0.01, duration_s=0.05, channel="p2"))
            rig.reach("tripped")
            await pilot.press("k")
            assert isinstance(app.screen, AckResetDialog)
        if where.startswith("limits"):
            await pilot.press("2")
        elif where.startswith("setup"):
            await pilot.press("3")
            await pilot.press("f")  # typing in the file field
            assert isinstance(app.focused, Input)
            await pilot.press("x")
        elif where.startswith("file-dialog"):
            await pilot.press("3")
            await pilot.press("o")
            assert isinstance(app.screen, FileDialog)
        assert app.screen.query_one("#footer", KeyFooter).plain.startswith(" SPACE E-STOP ")  # always shown
        await pilot.press("space")
        rig.reach("estopped")
        assert rig.bridge.supervisor.state is State.ESTOPPED
        rig.run_until(lambda: feed.latest[C["state"]] == State.ESTOPPED.code, "an estopped row")
        row = feed.latest
        assert row[C["solenoid"]] == 0 and row[C["valve_command"]] == 0 and row[C["force_command"]] == 0
        if where.startswith("setup"):
            assert app.screen.query_one("#file", Input).value.endswith("x")  # the space was not typed
        estops = [e for e in feed.events if e.kind == "operator" and e.data.get("command") == "estop"]
        assert estops and estops[-1].data["accepted"]


# -- closing -----------------------------------------------------------------------------------------------------
async def test_quitting_during_a_run_stops_the_rig_safely_first(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, bridge = rig.app, rig.bridge
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        await pilot.press("q")
        assert app.message[0].startswith("quitting: stopping the rig safely first")
        rig.run_until(lambda: bridge.supervisor.state is State.READY, "the safe stop")
        app.tick()  # the next poll sees it safe and exits
    assert bridge.closed and bridge.supervisor.state is State.OFF
    result = bridge.supervisor.last_result
    assert result is not None and result.status == "stopped" and result.reason == "stop by operator"


async def test_closing_the_ui_during_a_run_stops_the_rig_safely(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, bridge = rig.app, rig.bridge
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        app.exit()  # the terminal went away: no safe-stop request from the UI
    assert bridge.closed and bridge.supervisor.state is State.OFF
    result = bridge.supervisor.last_result
    assert result is not None and result.status == "stopped" and result.reason == "supervisor shutting down"


# -- logs ------------------------------------------------------------------------------------------------------
async def test_a_test_run_from_the_ui_leaves_a_log_like_rig_run(config, tmp_path):
    rig = Rig(config, write(tmp_path, "short.toml", SHORT), log_dir=tmp_path / "logs")
    app = rig.app
    log_file = tmp_path / "logs" / "tui-short.h5"
    async with app.run_test(size=(80, 24)) as pilot:
        await pilot.press("3")
        assert f"logs: one HDF5 log per test in {tmp_path / 'logs'}" in str(
            app.screen.query_one("#setup-note", Static).content
        )
        await pilot.press("1")
        await rig.arm_and_run(pilot)
        assert app.message == (f"test 1/1 tui-short started; log {log_file}", True)
        rig.run_until(lambda: app.message[0].startswith("test 1/1 tui-short: OK in"), "the log closed")
        text, ok = app.message  # the run's time includes its safe stop
        assert ok and re.fullmatch(rf"test 1/1 tui-short: OK in 1\.\d s; log {re.escape(str(log_file))}", text)
        assert rig.bridge.logs == (log_file,)
    log = open_log(log_file)
    assert (log.status, log.reason) == ("completed", "procedure completed")
    info = log.run_info
    assert (info.test_name, info.procedure_name, info.operator, info.backend) == ("tui-short",) * 2 + ("tess", "sim")
    assert info.procedure_text == SHORT and info.config_text == config.text and info.seed == config.simulation.seed
    assert log.rows >= 1000  # the 1 s procedure, then the safe stop
    assert log.channels["force_command"].values.max() == pytest.approx(10000.0)
    kinds = [e.kind for e in log.events]
    assert kinds[0] == "run_start" and kinds.count("segment") == 3 and kinds[-2:] == ["tail_end", "result"]
    assert "run_end" in kinds  # then the tail: the way to the safe state, on record
    assert log.events[-1].message == "rig tui: OK: procedure completed"


async def test_a_campaign_from_the_ui_logs_each_test_under_its_number(config, tmp_path):
    rig = Rig(config, write(tmp_path, "campaign.toml", CAMPAIGN), log_dir=tmp_path)
    app = rig.app
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm(pilot)
        await pilot.press("r")
        rig.run_until(lambda: app.message[0].startswith("test 2/2 second: OK"), "both logs closed")
    assert rig.bridge.logs == (tmp_path / "01-first.h5", tmp_path / "02-second.h5")
    for path, name in zip(rig.bridge.logs, ("first", "second"), strict=True):
        log = open_log(path)
        assert (log.status, log.run_info.test_name, log.run_info.campaign) == ("completed", name, "tui-two")


async def test_closing_the_ui_mid_run_closes_the_log_as_aborted(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG), log_dir=tmp_path)
    app, bridge = rig.app, rig.bridge
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        rig.run_for(0.5)
        app.exit()  # the terminal went away mid-run
    assert bridge.closed and bridge.supervisor.state is State.OFF
    log = open_log(tmp_path / "tui-long.h5")
    assert log.complete and log.status == "aborted"
    assert log.reason == "rig tui closed during the run: stopped safely (supervisor shutting down)"
    assert log.duration_s >= 0.5 and log.events[-1].data["verdict"] == "ABORTED"


async def test_a_trip_closes_the_log_as_tripped(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG), log_dir=tmp_path)
    app, backend = rig.app, rig.backend
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        backend.inject(Fault("sensor_dropout", start_s=backend.rig.t_s + 0.01, duration_s=0.05, channel="p1"))
        rig.reach("tripped")
        rig.run_until(lambda: app.message[0].startswith("test 1/1 tui-long: TRIPPED"), "the log closed")
        assert not app.message[1] and app.message[0].endswith(f"; log {tmp_path / 'tui-long.h5'}")
    log = open_log(tmp_path / "tui-long.h5")
    assert log.status == "tripped" and log.reason.startswith("p1_validity")


# -- timing limits on the simulated rig -------------------------------------------------------------------------
async def test_on_the_simulated_rig_timing_limits_only_indicate_and_the_ui_says_so(config, tmp_path):
    rig = Rig(config)  # no file: the note is the first message
    app = rig.app
    note = "sim: timing limits only indicate (loop_stall); its plant waits for late cycles"
    async with app.run_test(size=(80, 24)) as pilot:
        assert rig.bridge.supervisor.timing_limits == "indicate"
        assert app.message == (note, True)
        await pilot.press("3")
        assert str(app.screen.query_one("#setup-note", Static).content).splitlines()[1] == note
        await pilot.press("2")
        assert str(app.screen.query_one(LimitsTable).get_cell("loop_stall", "action")) == "indicate"
        rig.run_until(
            lambda: any(e.kind == "info" and "timing limits only indicate" in e.message for e in app.view.events),
            "the supervisor's info event",
        )


def test_a_paced_backend_keeps_its_timing_limits(config):
    backend = SimBackend(config)
    backend.paced = True  # as hardware is
    bridge = LiveBridge(config, backend, clock=SteppedClock(config.control.rate_Hz))
    assert bridge.supervisor.timing_limits == "act" and bridge.timing_note == ""
    assert {d.name: d.action for d in bridge.supervisor.limits.detectors}["loop_stall"] == "trip"
    assert len(bridge.setup_notes) == 1


# -- choosing the backend --------------------------------------------------------------------------------------
async def test_the_backend_is_changed_only_in_a_safe_state(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, old = rig.app, rig.bridge
    made: list[LiveBridge] = []

    def factory(name: str) -> LiveBridge:
        made.append(
            LiveBridge(config, SimBackend(config), backend_name=name, clock=SteppedClock(1000.0), timing_limits="act")
        )  # as the real can-virtual's paced link
        return made[-1]

    app.bridge_factory = factory
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        await pilot.press("3")
        select = app.screen.query_one("#backend", Select)
        select.value = "can-virtual"
        await pilot.pause()
        assert app.message == ("backend change refused in state running: stop and disarm first", False)
        assert select.value == "sim" and app.bridge is old and not made
        await pilot.press("s")
        rig.reach("ready")
        select.value = "can-virtual"
        await pilot.pause()
        assert app.message == ("backend can-virtual open", True)
        assert app.bridge is made[0] and old.closed and old.supervisor.state is State.OFF
        assert app.bridge.queue is old.queue  # the checked file stays loaded
        assert (
            app.view.source == "can-virtual"
            and "live: can-virtual" in app.screen.query_one("#state-info", LinesWidget).plain
        )


async def test_a_second_quit_exits_at_once_and_the_rig_still_ends_safe(config, tmp_path):
    rig = Rig(config, write(tmp_path, "long.toml", LONG))
    app, bridge = rig.app, rig.bridge
    async with app.run_test(size=(80, 24)) as pilot:
        await rig.arm_and_run(pilot)
        await pilot.press("q")
        await pilot.press("q")
    assert bridge.closed and bridge.supervisor.state is State.OFF
    result = bridge.supervisor.last_result
    assert result is not None and result.status == "stopped"
    assert not result.ok
