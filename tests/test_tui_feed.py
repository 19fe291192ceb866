"""The UI's pure parts: the feed (stream items into what is shown), the braille plot, limit states."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.cli import build_parser
from rig.stream import Event
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec
from rig.tui.feed import Feed
from rig.tui.plot import braille_codes, dot_grid, nice_ticks, plot_lines, time_axis, y_range
from rig.tui.view import limit_views

C = CONTROL_INDEX


def rows(n: int, t0: float = 0.0, seq0: int = 0, state: State = State.RUNNING, **values: float) -> np.ndarray:
    r = np.zeros((n, len(CONTROL_CHANNELS)))
    r[:, C["time"]] = t0 + np.arange(n) * 1e-3
    r[:, C["seq"]] = seq0 + np.arange(n)
    r[:, C["period"]] = 1e-3
    r[:, C["state"]] = state.code
    for name, v in values.items():
        r[:, C[name]] = v
    return r


def test_the_window_keeps_the_last_seconds_in_time_order_across_the_ring_edge():
    feed = Feed(rate_Hz=1000.0, window_s=0.1)  # 100 rows
    for k in range(7):
        feed.add_rows(rows(30, t0=k * 0.03, seq0=k * 30))
    t = feed.window([C["time"]])[C["time"]]
    assert t.shape == (100,)
    assert np.all(np.diff(t) > 0) and t[-1] == pytest.approx(0.209)
    assert feed.time_s == pytest.approx(0.209) and feed.rows_seen == 210


def test_running_time_counts_only_running_rows_and_segments_follow_events():
    feed = Feed(rate_Hz=1000.0)
    feed.add_event(Event(0.0, "run_start", "armed", "run started: x", {"procedure": "x"}))
    feed.add_event(
        Event(0.0, "segment", "running", "segment 0", {"index": 0, "name": "up", "kind": "ramp", "duration_s": 1.0})
    )
    feed.add_rows(rows(200))
    feed.add_rows(rows(300, t0=0.2, seq0=200, state=State.HOLDING))
    feed.add_rows(rows(100, t0=0.5, seq0=500))
    assert feed.run_running_s == pytest.approx(0.3)
    assert feed.segment is not None and feed.segment.running_s == pytest.approx(0.3)
    assert feed.state == "running"
    feed.add_event(Event(0.6, "run_end", "ready", "run completed", {"status": "completed"}))
    assert not feed.run_active and feed.run_ends[-1]["status"] == "completed"


def test_trip_reason_and_fired_limits_last_until_a_reset():
    feed = Feed()
    feed.add_event(
        Event(
            1.0,
            "limit",
            "running",
            "p1_validity: p1 is not a number -> trip",
            {"limit": "p1_validity", "action": "trip"},
        )
    )
    feed.add_event(
        Event(
            1.0,
            "state",
            "tripped",
            "running -> tripped",
            {"from": "running", "to": "tripped", "trigger": "trip", "reason": "p1_validity: ..."},
        )
    )
    assert feed.state == "tripped" and feed.trip_state == "tripped" and feed.trip_reason == "p1_validity: ..."
    assert "p1_validity" in feed.fired
    feed.add_event(
        Event(
            2.0,
            "state",
            "ready",
            "tripped -> ready",
            {"from": "tripped", "to": "ready", "trigger": "reset", "reason": "reset"},
        )
    )
    assert feed.fired == {} and feed.trip_reason == "p1_validity: ..."  # the last trip stays on show


def test_missed_frames_count_repeats_and_gaps_at_the_source_but_not_ui_drops():
    feed = Feed()
    r = rows(10)
    r[5:, C["seq"]] -= 1  # one repeated seq (no fresh sample)
    r[8:, C["seq"]] += 3  # three skipped
    feed.add_rows(r)
    assert feed.missed_frames == 4
    feed.add_rows(rows(10, seq0=100))  # a jump across blocks may be rows this UI dropped: not counted
    assert feed.missed_frames == 4
    feed.add_event(Event(math.nan, "overflow", "", "fell behind", {"dropped_blocks": 2, "dropped_rows": 100}))
    assert feed.health().dropped_rows == 100


def test_loop_health_from_period_lateness_and_compute():
    feed = Feed(paced=True)
    r = rows(1000)
    r[:, C["period"]] = 1.25e-3
    r[:, C["lateness"]] = 1e-4
    r[:, C["compute"]] = 2e-4
    r[10, C["lateness"]] = 0.9e-3  # ends after the next deadline: an overrun
    feed.add_rows(r)
    h = feed.health()
    assert h.rate_Hz == pytest.approx(800.0) and h.paced
    assert h.lateness_max_s == pytest.approx(0.9e-3) and h.overruns == 1 and h.compute_max_s == 2e-4
    lockstep = Feed()
    lockstep.add_rows(rows(100))
    assert not lockstep.health().paced and lockstep.health().overruns == 0


def test_limit_views_say_off_armed_warning_or_fired():
    specs = (
        DetectorSpec("a", "trip", channel="force", abs_max=1.0, persistence_cycles=5),
        DetectorSpec("b", "trip", channel="force", abs_max=1.0, states=("armed",)),
        DetectorSpec("c", "indicate", channel="force", abs_max=1.0, persistence_cycles=3),
        DetectorSpec("d", "stop", channel="force", abs_max=1.0),
    )
    views = limit_views(specs, "running", {"d": "d: force = 2 beyond +/- 1 -> stop"}, np.array([2, 0, 3, 0]))
    assert [v.status for v in views] == ["warning", "off", "fired", "fired"]
    assert views[0].detail == "violated 2/5 cycles" and views[3].detail.startswith("d: force = 2")


def test_a_sine_is_drawn_as_a_continuous_line_within_the_grid():
    v = np.sin(np.linspace(0, 4 * np.pi, 5000))
    g = dot_grid(v, 40, 16, *y_range(v, None, 0.1))
    assert g.shape == (16, 40)
    assert np.all(g.any(axis=0))  # every column has a dot
    assert g[1].any() and g[-2].any() and not g[0].any()  # peaks and troughs reach the margins
    codes = braille_codes(g)
    assert codes.shape == (4, 20) and codes.max() <= 255


@given(
    st.lists(st.floats(allow_nan=True, allow_infinity=False, width=32), min_size=0, max_size=300),
    st.integers(1, 60),
    st.integers(1, 6),
)
def test_any_series_fits_the_grid(values, width, rows_):
    v = np.array(values, dtype=float)
    lo, hi = y_range(v, None, 1.0)
    g = dot_grid(v, 2 * width, 4 * rows_, lo, hi)
    assert g.shape == (4 * rows_, 2 * width)
    assert braille_codes(g).shape == (rows_, width)
    if np.isfinite(v).any():
        assert g.any()


@given(st.floats(-1e6, 1e6), st.floats(1e-3, 1e6))
def test_axis_limits_are_round_numbers_that_hold_the_data(lo, span):
    hi = lo + span
    a, b, ticks = nice_ticks(lo, hi)
    step = ticks[1] - ticks[0]
    assert a <= lo + 1e-6 * step and b >= hi - 1e-6 * step  # within float noise of a step
    assert 2 <= len(ticks) <= 6 and ticks[0] == a and ticks[-1] == pytest.approx(b)
    mantissa = step / 10 ** math.floor(math.log10(step) + 1e-12)
    assert min(abs(mantissa - m) for m in (1.0, 2.0, 2.5, 5.0, 10.0)) < 1e-6
    assert b - a < 5 * span + 1e-9 * max(abs(a), abs(b))  # round, but not much wider than the data


def test_a_plot_has_y_ticks_with_values_at_their_rows_and_its_unit_in_the_title():
    v = np.linspace(-12.0, 13.0, 5000)  # mm
    lines = plot_lines(v, None, 5000, 50, 6, "position", "mm", 1.0)
    title = "".join(t for t, _ in lines[0])
    assert title.startswith("position [mm]  +13.00 mm")
    labels = ["".join(t for t, _ in line)[:7] for line in lines[1:]]
    assert len(labels) == 5 and all(lab.endswith(("┤", "│")) for lab in labels)
    ticked = [float(lab[:-1]) for lab in labels if lab.endswith("┤")]
    assert len(ticked) >= 2 and ticked == sorted(ticked, reverse=True)  # top row the largest
    assert labels[0].endswith("┤") and labels[-1].endswith("┤")  # the limits are labelled
    assert ticked[0] >= 13.0 and ticked[-1] <= -12.0
    assert all(len("".join(t for t, _ in line)) == 50 for line in lines[1:])


def test_the_time_axis_labels_seconds_before_now_from_left_to_right():
    runs = time_axis(60, 5.0)
    text = "".join(t for t, _ in runs)
    assert len(text) == 60 and text.endswith("0 s")
    assert [int(w) for w in text.split()[1:-2]] == [-5, -4, -3, -2, -1] and text.split()[-2:] == ["0", "s"]
    positions = [text.index(f"-{k}") for k in (5, 4, 3, 2, 1)]
    assert positions == sorted(positions)


def test_rig_tui_is_a_subcommand_with_its_options():
    args = build_parser().parse_args(["tui", "p.toml", "--backend", "sim", "--config", "c.toml"])
    assert args.file == "p.toml" and args.backend == "sim" and args.config.paths == ["c.toml"] and args.watch is None
    args = build_parser().parse_args(["tui", "--watch", "run.h5"])
    assert args.watch == "run.h5" and args.file is None


# -- the event list: repeats coalesced ----------------------------------------------------------------------------
def overrun(t: float, late_ms: float) -> Event:
    data = {"limit": "loop_overrun", "kind": "overrun", "channel": "lateness", "action": "indicate"}
    return Event(t, "limit", "running", f"loop_overrun: late by {late_ms:.1f} ms -> indicate", data)


def test_repeated_indications_of_one_detector_are_one_line_with_a_count_and_the_last_time():
    feed = Feed()
    feed.add_event(Event(0.0, "state", "running", "armed -> running", {"to": "running"}))
    for k in range(312):
        feed.add_event(overrun(1.0 + 0.13 * k, 1.0 + k % 7))
        if k == 100:  # other events between the repeats do not split them
            feed.add_event(Event(14.0, "segment", "running", "segment 1: hold", {"index": 1}))
    lines = list(feed.lines)
    assert [ln.event.kind for ln in lines] == ["state", "limit", "segment"]
    over = lines[1]
    assert over.count == 312 and over.event.time_s == 1.0 and over.last is not None
    assert over.text == "loop_overrun: late by 4.0 ms -> indicate x312, last 41.4 s"
    assert len(feed.events) == 314 and feed.events_seen == 314  # every event is still there (the log has all)


def test_a_limit_that_acts_and_different_detectors_are_never_coalesced():
    feed = Feed()
    trip = {"limit": "p1_validity", "action": "trip"}
    for t in (1.0, 2.0):
        feed.add_event(Event(t, "limit", "running", "p1_validity: nan -> trip", trip))
    feed.add_event(overrun(3.0, 1.0))
    other = {"limit": "force_high", "action": "indicate"}
    feed.add_event(Event(4.0, "limit", "running", "force_high: 80 kN -> indicate", other))
    feed.add_event(overrun(5.0, 2.0))
    assert [(ln.event.data["limit"], ln.count) for ln in feed.lines] == [
        ("p1_validity", 1),
        ("p1_validity", 1),
        ("loop_overrun", 2),
        ("force_high", 1),
    ]


def test_identical_info_events_coalesce_and_a_state_change_starts_a_new_count():
    feed = Feed()
    for t in (0.1, 0.2, 0.3):
        feed.add_event(Event(t, "info", "ready", "realtime: timer slack 1 ns"))
    feed.add_event(Event(0.35, "info", "ready", "realtime: GIL switch interval 100 us"))
    feed.add_event(Event(0.4, "state", "armed", "ready -> armed", {"to": "armed"}))
    feed.add_event(Event(0.5, "info", "armed", "realtime: timer slack 1 ns"))
    feed.add_event(overrun(0.6, 1.0))
    feed.add_event(Event(0.7, "state", "running", "armed -> running", {"to": "running"}))
    feed.add_event(overrun(0.8, 1.0))
    assert [(ln.event.message[:14], ln.count) for ln in feed.lines] == [
        ("realtime: time", 3),
        ("realtime: GIL ", 1),
        ("ready -> armed", 1),
        ("realtime: time", 1),
        ("loop_overrun: ", 1),
        ("armed -> runni", 1),
        ("loop_overrun: ", 1),
    ]
    assert feed.lines[0].text == "realtime: timer slack 1 ns x3, last 0.3 s"


def test_coalescing_follows_its_line_when_old_lines_fall_off_the_list():
    feed = Feed(max_events=5)
    feed.add_event(overrun(0.0, 1.0))
    for k in range(6):  # pushes the overrun's line off the kept lines
        feed.add_event(Event(1.0 + k, "segment", "running", f"segment {k}", {"index": k}))
    feed.add_event(overrun(9.0, 1.0))  # a new line: its first one is gone
    feed.add_event(overrun(9.5, 1.0))
    assert len(feed.lines) == 5
    assert (feed.lines[-1].event.time_s, feed.lines[-1].count) == (9.0, 2)
    assert [ln.event.kind for ln in feed.lines][:4] == ["segment"] * 4
