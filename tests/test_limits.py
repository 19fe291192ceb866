"""Limit detectors: their configuration, and the one checker that evaluates them every cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.backend import STATUS_SENSOR_FAULT, STATUS_WATCHDOG
from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.config import default_config_text, load_config, parse_config
from rig.errors import ConfigError
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec, Firing, LimitChecker, LimitsConfig, limits_config, most_severe

N = len(CONTROL_CHANNELS)


def row(**values: float) -> np.ndarray:
    r = np.zeros(N)
    for k, v in values.items():
        r[CONTROL_INDEX[k]] = v
    return r


def names(firings: list[Firing]) -> list[str]:
    return [f.name for f in firings]


# -- the demonstrator's table ------------------------------------------------------------------------
def test_demonstrator_configures_every_required_detector():
    cfg = load_config()
    dets = {d.name: d for d in limits_config(cfg).detector}
    by = lambda pred: [d for d in dets.values() if pred(d)]  # noqa: E731
    for ch in ("force", "p1", "p2", "dp", "position", "velocity"):
        assert by(lambda d, ch=ch: d.kind == "level" and d.channel == ch), ch
    for ch in ("p1", "p2", "velocity", "position"):
        assert by(lambda d, ch=ch: d.kind == "validity" and d.channel == ch and d.stuck_cycles > 0), ch
        assert by(lambda d, ch=ch: d.kind == "validity" and d.channel == ch and math.isfinite(d.high)), ch
    for kind in ("tracking", "stale", "overrun", "status"):
        assert by(lambda d, kind=kind: d.kind == kind and d.action == "trip"), kind
    # position: indicate beyond the 40 mm nominal travel, trip before the hard stops
    nominal = cfg.actuator.stroke_nominal_m / 2
    assert dets["position_nominal"].action == "indicate"
    assert dets["position_nominal"].abs_max == pytest.approx(nominal)
    trip = dets["position_trip"]
    assert trip.action == "trip"
    assert nominal < trip.abs_max < min(cfg.actuator.stroke_total_m / 2, cfg.driving_actuator.stroke_half_m)
    assert dets["force_trip"].abs_max < cfg.actuator.max_force_N


def _with_extra(table: str) -> str:
    return default_config_text() + "\n[[limits.detector]]\n" + table


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('name = "x"\nchannel = "nope"\nhigh = 1.0\naction = "trip"', "channel = 'nope': expected one of"),
        ('name = "x"\nchannel = "force"\naction = "trip"', "needs low, high or abs_max"),
        ('name = "x"\nkind = "tracking"\naction = "trip"', "needs abs_max"),
        ('name = "x"\nkind = "tracking"\nchannel = "force"\nabs_max = 1.0\naction = "trip"', "watches force_error"),
        ('name = "x"\nkind = "status"\naction = "trip"', "needs status_mask"),
        ('name = "x"\nkind = "overrun"\naction = "trip"', "needs high"),
        ('name = "x"\nchannel = "p1"\nlow = 5.0\nhigh = 1.0\naction = "trip"', "must be below high"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\nmax_step = 1.0\naction = "trip"', "only apply to validity"),
        ('name = "force_trip"\nchannel = "p1"\nhigh = 1.0\naction = "trip"', "'force_trip': name used twice"),
        ('name = "9x"\nchannel = "p1"\nhigh = 1.0\naction = "trip"', "name = '9x'"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\naction = "explode"', "action = 'explode': expected one of"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\naction = "trip"\nstates = ["sleeping"]', "expected one of off"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\naction = "trip"\npersistence_cycles = 0', "persistence_cycles"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\naction = "trip"\ncolour = "red"', "unknown key"),
    ],
)
def test_bad_detector_tables_are_refused_with_the_key(table, message):
    with pytest.raises(ConfigError, match="limits.detector") as info:
        parse_config(_with_extra(table), "demo.toml")
    assert message in str(info.value)


def test_a_config_without_limits_has_an_empty_table():
    assert LimitsConfig().detector == ()
    assert LimitChecker(()).check(row(), State.RUNNING) == []


# -- the checker -----------------------------------------------------------------------------------------
def test_level_detector_fires_once_after_persistence_and_again_after_clearing():
    chk = LimitChecker([DetectorSpec("f", "trip", channel="force", abs_max=100.0, persistence_cycles=3)])
    fired = [names(chk.check(row(force=v), State.RUNNING)) for v in (150, 150, -150, 150, 150, 50, 150, 150, 150)]
    assert fired == [[], [], ["f"], [], [], [], [], [], ["f"]]


def test_firing_names_itself_its_value_threshold_and_action():
    chk = LimitChecker([DetectorSpec("p1_high", "stop", channel="p1", high=30e6)])
    (f,) = chk.check(row(p1=31e6), State.ARMED)
    assert (f.name, f.channel, f.action, f.value, f.threshold) == ("p1_high", "p1", "stop", 31e6, 30e6)
    assert "p1_high" in f.message and "3.1e+07" in f.message and "above 3e+07" in f.message
    assert f.as_data()["limit"] == "p1_high"


def test_low_high_and_abs_max():
    chk = LimitChecker(
        [
            DetectorSpec("lo", "indicate", channel="supply_pressure", low=15e6),
            DetectorSpec("hi", "indicate", channel="velocity", high=0.3),
            DetectorSpec("ab", "indicate", channel="position", abs_max=0.02),
        ]
    )
    assert names(chk.check(row(supply_pressure=14e6, velocity=0.31, position=-0.021), State.RUNNING)) == [
        "lo",
        "hi",
        "ab",
    ]
    chk.reset()
    assert chk.check(row(supply_pressure=16e6, velocity=-0.31, position=0.019), State.RUNNING) == []


def test_nan_does_not_fire_a_level_detector_but_fires_validity():
    chk = LimitChecker(
        [
            DetectorSpec("lvl", "trip", channel="p1", high=30e6),
            DetectorSpec("val", "trip", kind="validity", channel="p1"),
        ]
    )
    (f,) = chk.check(row(p1=math.nan), State.RUNNING)
    assert f.name == "val" and "not a number" in f.message


def test_validity_range():
    chk = LimitChecker([DetectorSpec("v", "trip", kind="validity", channel="p2", low=-0.5e6, high=35.5e6)])
    assert chk.check(row(p2=35e6), State.RUNNING) == []
    (f,) = chk.check(row(p2=36e6), State.RUNNING)
    assert f.threshold == 35.5e6 and "outside the transducer range" in f.message


def test_stuck_counts_only_while_checked():
    chk = LimitChecker(
        [DetectorSpec("s", "trip", kind="validity", channel="velocity", stuck_cycles=10, states=("running",))]
    )
    for _ in range(50):  # constant while ready: not checked, not counted
        assert chk.check(row(velocity=0.0), State.READY) == []
    out = [names(chk.check(row(velocity=0.0), State.RUNNING)) for _ in range(10)]
    assert out == [[]] * 9 + [["s"]]  # the 10th checked cycle with the value unchanged


def test_stuck_is_reset_by_any_change():
    chk = LimitChecker([DetectorSpec("s", "trip", kind="validity", channel="p1", stuck_cycles=5)])
    values = [1, 1, 1, 1, 2, 2, 2, 2, 2, 2]
    out = [names(chk.check(row(p1=v), State.RUNNING)) for v in values]
    assert out == [[]] * 9 + [["s"]]


def test_a_fast_ramp_is_not_a_spike_but_out_and_back_is():
    chk = LimitChecker([DetectorSpec("v", "trip", kind="validity", channel="p1", max_step=1e6)])
    for k in range(10):  # 5 MPa per cycle, one direction: a real flow
        assert chk.check(row(p1=k * 5e6), State.RUNNING) == []
    assert chk.check(row(p1=45e6 + 0.5e6), State.RUNNING) == []  # slows down: still one way
    assert chk.check(row(p1=45e6), State.RUNNING) == []  # back by less than max_step
    assert chk.check(row(p1=50e6), State.RUNNING) == []  # a big step up again ...
    (f,) = chk.check(row(p1=44e6), State.RUNNING)  # ... and straight back: a spike
    assert "spiked" in f.message and f.threshold == 1e6


def test_stale_fires_after_n_cycles_without_a_fresh_sequence_number():
    chk = LimitChecker([DetectorSpec("stale", "trip", kind="stale", persistence_cycles=3)])
    out = [names(chk.check(row(seq=s), State.RUNNING)) for s in (1, 2, 3, 3, 3, 4, 4, 4, 4)]
    assert out == [[], [], [], [], [], [], [], [], ["stale"]]


def test_tracking_error_is_command_minus_force():
    chk = LimitChecker([DetectorSpec("trk", "trip", kind="tracking", abs_max=1000.0, persistence_cycles=2)])
    assert chk.check(row(force_command=5000, force=4500), State.RUNNING) == []
    assert chk.check(row(force_command=5000, force=3900), State.RUNNING) == []
    (f,) = chk.check(row(force_command=-5000, force=-3900), State.RUNNING)
    assert f.channel == "force_error" and f.value == pytest.approx(-1100.0)


def test_overrun_looks_at_the_period():
    chk = LimitChecker([DetectorSpec("ovr", "trip", kind="overrun", high=0.002)])
    assert chk.check(row(period=0.001), State.RUNNING) == []
    (f,) = chk.check(row(period=0.005), State.RUNNING)
    assert f.channel == "period" and f.threshold == 0.002


def test_status_bits():
    chk = LimitChecker([DetectorSpec("wd", "trip", kind="status", status_mask=STATUS_WATCHDOG)])
    assert chk.check(row(), State.RUNNING, STATUS_SENSOR_FAULT) == []
    (f,) = chk.check(row(), State.RUNNING, STATUS_WATCHDOG | STATUS_SENSOR_FAULT)
    assert "0x1" in f.message


def test_states_restrict_a_detector():
    chk = LimitChecker([DetectorSpec("b", "trip", channel="bypass_open", high=0.5, states=("armed", "running"))])
    assert chk.check(row(bypass_open=1.0), State.READY) == []
    assert names(chk.check(row(bypass_open=1.0), State.ARMED)) == ["b"]


def test_most_severe_prefers_trip_then_the_first():
    f = lambda n, a: Firing(n, "level", "p1", a, 0.0, 0.0, "")  # noqa: E731
    assert most_severe([]) is None
    assert most_severe([f("a", "indicate"), f("b", "stop"), f("c", "trip"), f("d", "trip")]).name == "c"
    assert most_severe([f("a", "hold"), f("b", "indicate")]).name == "a"


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.floats(-200.0, 200.0, allow_nan=False), min_size=1, max_size=60), persistence=st.integers(1, 6)
)
def test_level_detector_matches_a_reference(values, persistence):
    """Fires exactly where a run of consecutive violations reaches ``persistence``."""
    chk = LimitChecker([DetectorSpec("f", "indicate", channel="force", abs_max=100.0, persistence_cycles=persistence)])
    run = 0
    for v in values:
        run = run + 1 if abs(v) > 100.0 else 0
        assert bool(chk.check(row(force=v), State.RUNNING)) == (run == persistence)


# -- the oscillation detector --------------------------------------------------------------------------
RATE = 1000.0


def osc(**kw) -> DetectorSpec:
    return DetectorSpec("osc", "stop", kind="oscillation", **{"abs_max": 300.0, **kw})


def error_rows(e: np.ndarray) -> list[np.ndarray]:
    """Rows whose force_command - force is ``e`` (the tracking error the detector watches)."""
    return [row(force_command=20000.0 + x, force=20000.0) for x in e]


def first_firing(chk: LimitChecker, rows: list[np.ndarray], state: State = State.RUNNING) -> int | None:
    for k, r in enumerate(rows):
        if chk.check(r, state):
            return k
    return None


def test_the_demonstrator_watches_force_oscillation_and_stops():
    (d,) = [d for d in limits_config(load_config()).detector if d.kind == "oscillation"]
    assert (d.channel, d.action, d.band_low_Hz, d.band_factor) == ("force_error", "stop", 30.0, 5.0)
    assert 0.05 <= d.window_s <= 0.5 and 100.0 < d.abs_max < 2400.0


def test_a_limit_cycle_fires_within_the_window_and_names_its_frequency():
    t = np.arange(2000) / RATE
    e = np.where(t >= 0.5, 1000.0 * np.sin(2 * np.pi * 78.0 * t), 0.0)  # 707 N rms from 0.5 s
    chk = LimitChecker([osc(window_s=0.2)], rate_Hz=RATE)
    k = first_firing(chk, error_rows(e))
    assert k is not None and 500 < k <= 500 + 200
    chk.reset()
    rows = error_rows(e)
    for r in rows[:k]:
        chk.check(r, State.RUNNING)
    (f,) = chk.check(rows[k], State.RUNNING)
    assert f.kind == "oscillation" and f.channel == "force_error" and f.threshold == 300.0 and f.value > 300.0
    assert f.frequency_Hz == pytest.approx(78.0, abs=5.0) and f.as_data()["frequency_Hz"] == f.frequency_Hz
    assert "oscillates at about 80 Hz" in f.message and "in each 0.05 s of the last 0.2 s" in f.message


def test_content_below_the_band_and_a_large_slow_error_do_not_fire():
    t = np.arange(3000) / RATE
    e = 20000.0 * np.sin(2 * np.pi * 2.0 * t) + 600.0 * np.sin(2 * np.pi * 12.0 * t)
    chk = LimitChecker([osc()], rate_Hz=RATE)
    assert first_firing(chk, error_rows(e)) is None
    assert chk.last_values()[0] < 50.0


def test_the_band_follows_the_test_frequency_and_restarts_without_a_transient():
    t = np.arange(3000) / RATE
    e = 5000.0 * np.sin(2 * np.pi * 20.0 * t) + 800.0 * np.sin(2 * np.pi * 60.0 * t + 1.0)
    chk = LimitChecker([osc()], rate_Hz=RATE)
    assert first_firing(chk, error_rows(e)) is not None  # read as a hold: 20 and 60 Hz pass 30 Hz
    chk = LimitChecker([osc()], rate_Hz=RATE)
    chk.set_test_frequency(20.0)  # a 20 Hz test: its band starts at 100 Hz
    assert chk.band_Hz("osc") == 100.0
    assert first_firing(chk, error_rows(e)) is None
    # back to a hold mid-way through a 20 kN error swinging at 2 Hz: the filter restarts settled
    slow = error_rows(20000.0 * np.sin(2 * np.pi * 2.0 * t))
    chk = LimitChecker([osc()], rate_Hz=RATE)
    chk.set_test_frequency(20.0)
    assert first_firing(chk, slow[:1100]) is None
    chk.set_test_frequency(0.0)
    assert first_firing(chk, slow[1100:]) is None


def test_a_band_above_nyquist_watches_nothing():
    t = np.arange(1000) / RATE
    chk = LimitChecker([osc()], rate_Hz=RATE)
    chk.set_test_frequency(100.0)  # 500 Hz > 0.9 x 500 Hz
    assert first_firing(chk, error_rows(3000.0 * np.sin(2 * np.pi * 470.0 * t))) is None


def test_not_a_number_restarts_it_and_states_restrict_it():
    t = np.arange(1500) / RATE
    e = 1000.0 * np.sin(2 * np.pi * 78.0 * t)
    e[600] = math.nan
    chk = LimitChecker([osc(window_s=0.1)], rate_Hz=RATE)
    rows = error_rows(e)
    fired = [k for k in range(650) if chk.check(rows[k], State.RUNNING)]
    assert fired and fired[-1] < 600  # fired before the NaN, then not again
    assert chk.last_values()[0] == 0.0  # restarted, settling
    assert first_firing(chk, rows[650:]) is not None  # and watching again
    chk = LimitChecker([osc(states=("running",))], rate_Hz=RATE)
    assert first_firing(chk, rows[:600], State.READY) is None


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ('name = "x"\nkind = "oscillation"\naction = "stop"', "needs abs_max"),
        ('name = "x"\nkind = "oscillation"\nabs_max = 300.0\nhigh = 5.0\naction = "stop"', "leave low and high out"),
        ('name = "x"\nkind = "oscillation"\nabs_max = 300.0\nwindow_s = 0.0\naction = "stop"', "window_s"),
        ('name = "x"\nkind = "oscillation"\nabs_max = 300.0\nband_low_Hz = -1.0\naction = "stop"', "band_low_Hz"),
        ('name = "x"\nchannel = "p1"\nhigh = 1.0\nwindow_s = 0.5\naction = "trip"', "only apply to oscillation"),
    ],
)
def test_bad_oscillation_tables_are_refused(table, message):
    with pytest.raises(ConfigError, match="limits.detector") as info:
        parse_config(_with_extra(table), "demo.toml")
    assert message in str(info.value)


def test_an_oscillation_detector_needs_the_control_rate():
    with pytest.raises(ConfigError, match="needs the control rate"):
        LimitChecker([osc()])
    assert LimitChecker.from_config(load_config()).band_Hz("force_oscillation") == 30.0
