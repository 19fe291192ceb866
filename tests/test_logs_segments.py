"""The log reader's segment API: segments from the segment events, one segment's rows, time ranges,
decimation and the segment column, against row numbers computed here from the known time base."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS
from rig.errors import LogError, LogFormatError
from rig.logs import LoggingSettings, LogWriter, RunInfo, open_log
from rig.logs.reader import OUTSIDE, Segment, SelectionError, segment_codes, segments_from_events
from rig.stream import Event, SampleBlock

NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
FAST = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=64)
RATE_HZ = 1000.0
ROWS = 1100  # 1.1 s at 1 kHz; time of row i is i / 1000 s
# (index, name, kind, start row, planned duration, speed compensation, max frequency, parameters)
PLAN = (
    (0, "hold before", "hold", 100, 0.25, True, 0.0, {"kind": "hold", "name": "hold before", "duration_s": 0.25}),
    (1, "ramp to 5 kN", "ramp", 350, 0.25, True, 0.0, {"kind": "ramp", "force_N": 5000.0, "duration_s": 0.25}),
    (
        2,
        "sine 5 Hz",
        "sine_force",
        600,
        0.4,
        False,
        5.0,
        {"kind": "sine_force", "amplitude_N": 2000.0, "frequency_Hz": 5.0, "cycles": 2},
    ),
)
STOP_ROW = 1000  # running -> stopping: the last segment ends here
SEGMENT_ROWS = {0: (100, 350), 1: (350, 600), 2: (600, 1000)}


def rows_of(start: int, n: int) -> np.ndarray:
    """Deterministic rows: time i/1000 s, i*100 + column elsewhere (exact in float64)."""
    i = np.arange(start, start + n, dtype=np.float64)
    rows = i[:, None] * 100.0 + np.arange(NC)[None, :]
    rows[:, 0] = i / RATE_HZ
    return rows


def segment_event(row: int, index: int, name: str, kind: str, dur: float, comp: bool, fmax: float, params) -> Event:
    """A segment event as the supervisor writes it (rig.supervisor.loop, _running_step)."""
    data = {
        "index": index,
        "name": name,
        "kind": kind,
        "duration_s": dur,
        "speed_compensation": comp,
        "max_frequency_Hz": fmax,
        "parameters": params,
    }
    return Event(row / RATE_HZ, "segment", "running", f"segment {index}: {name} ({kind}, {dur:g} s)", data)


def segment_end_event(row: int, index: int, name: str, cycles: int) -> Event:
    """A segment_end event as the supervisor writes it, with the segment's last row."""
    data = {"index": index, "name": name, "completed": True, "cycles": cycles, "force_error_rms_N": 1.5}
    return Event(row / RATE_HZ, "segment_end", "running", f"segment {index} ended: {name}, {cycles} cycles", data)


def write_segmented_log(
    path: Path,
    rows: int = ROWS,
    block: int = 50,
    stop: bool = True,
    time_shift: tuple[int, float] | None = None,
    segment_ends: bool = True,
) -> Path:
    """A log written by the real writer, with state, segment, segment_end and run_end events as a
    supervisor run has them (segment_end only for segments that ran to their end)."""
    w = LogWriter(
        path,
        RunInfo(test_name="segmented", procedure_name="plan", rate_Hz=RATE_HZ, operator="ana"),
        channels=CONTROL_CHANNELS,
        truth_channels=TRUTH_CHANNELS,
        settings=FAST,
    )
    w.start()
    events = {
        0: [Event(0.0, "state", "arming", "ready -> arming", {"from": "ready", "to": "arming"})],
        100: [Event(0.1, "state", "running", "armed -> running", {"from": "armed", "to": "running"})],
    }
    for p in PLAN:
        events.setdefault(p[3], []).append(segment_event(p[3], p[0], p[1], p[2], p[4], p[5], p[6], p[7]))
        a, b = SEGMENT_ROWS[p[0]]
        if segment_ends and b <= rows and (stop or p[0] < 2):
            events.setdefault(b - 1, []).append(segment_end_event(b - 1, p[0], p[1], b - a))
    if stop:
        t = STOP_ROW / RATE_HZ
        events.setdefault(STOP_ROW, []).append(
            Event(t, "state", "stopping", "running -> stopping", {"from": "running", "to": "stopping"})
        )
        events.setdefault(rows - 1, []).append(Event((rows - 1) / RATE_HZ, "run_end", "ready", "run completed", {}))
    for a in range(0, rows, block):
        r = rows_of(a, min(block, rows - a))
        if time_shift is not None and time_shift[0] < a + len(r):
            r[max(0, time_shift[0] - a) :, 0] += time_shift[1]  # the time column jumps from this row on
        for row in sorted(k for k in events if a <= k < a + len(r)):
            for e in events[row]:
                w.submit(e)
        w.submit(SampleBlock(r, -r[:, :NT]))
    w.close("completed" if stop else "stopped", "end")
    return path


@pytest.fixture(scope="module")
def seglog(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_segmented_log(tmp_path_factory.mktemp("seg") / "segmented.h5")


def expected_codes(n: int = ROWS) -> np.ndarray:
    codes = np.full(n, OUTSIDE)
    for index, (a, b) in SEGMENT_ROWS.items():
        codes[a:b] = index
    return codes


def test_segments_come_from_the_segment_events_with_their_table(seglog: Path) -> None:
    with open_log(seglog) as log:
        segs = log.segments()
    assert [s.index for s in segs] == [0, 1, 2]
    for s, p in zip(segs, PLAN, strict=True):
        a, b = SEGMENT_ROWS[p[0]]
        assert (s.name, s.kind, s.planned_duration_s, s.speed_compensation) == (p[1], p[2], p[4], p[5])
        assert s.parameters == p[7] and s.max_frequency_Hz == p[6]
        assert (s.t_start_s, s.t_end_s) == (a / RATE_HZ, b / RATE_HZ)
        assert s.duration_s == pytest.approx((b - a) / RATE_HZ)
        assert s.completed and not s.note
        assert s.results == {"completed": True, "cycles": b - a, "force_error_rms_N": 1.5}
    assert [s.ended_by for s in segs] == ["segment_end"] * 3
    d = segs[2].to_dict()
    assert json.loads(json.dumps(d)) == d and d["duration_s"] == pytest.approx(0.4)


def test_without_segment_ends_a_segment_ends_at_the_next_or_where_the_run_stopped(tmp_path: Path) -> None:
    """Logs from before segment_end events, and segments cut short, end at the next start or the stop."""
    path = write_segmented_log(tmp_path / "old.h5", segment_ends=False)
    with open_log(path) as log:
        segs = log.segments()
        df = log.frame(["force"])
    assert [s.ended_by for s in segs] == ["next segment", "next segment", "state running -> stopping"]
    assert [(s.t_start_s, s.t_end_s) for s in segs] == [(a / RATE_HZ, b / RATE_HZ) for a, b in SEGMENT_ROWS.values()]
    assert all(s.results == {} and s.completed for s in segs)
    np.testing.assert_array_equal(df["segment"].to_numpy(), expected_codes())


def test_segment_by_index_or_name_and_errors_that_list_the_segments(seglog: Path) -> None:
    with open_log(seglog) as log:
        assert log.segment(1).name == "ramp to 5 kN"
        assert log.segment("sine 5 Hz").index == 2
        assert log.segment(np.int64(0)).kind == "hold"
        with pytest.raises(LogError, match=r"no segment 7 .*0 'hold before', 1 'ramp to 5 kN', 2 'sine 5 Hz'"):
            log.segment(7)
        with pytest.raises(LogError, match="no segment 'sine'"):
            log.segment("sine")


def test_one_segments_rows_are_exactly_its_rows_with_their_values(seglog: Path) -> None:
    with open_log(seglog) as log:
        full = np.column_stack([log.channels[c.name].values for c in CONTROL_CHANNELS])
        for index, (a, b) in SEGMENT_ROWS.items():
            df = log.frame(["force", "p1"], segment=index)
            assert list(df.columns) == ["time", "segment", "force", "p1"]
            np.testing.assert_array_equal(df.index.to_numpy(), np.arange(a, b))
            np.testing.assert_array_equal(df["time"].to_numpy(), full[a:b, 0])
            np.testing.assert_array_equal(df["force"].to_numpy(), full[a:b, 3])
            np.testing.assert_array_equal(df["p1"].to_numpy(), full[a:b, 4])
            assert (df["segment"] == index).all()
        assert df.attrs["units"] == {"time": "s", "segment": "1", "force": "N", "p1": "Pa"}
        assert df.attrs["descriptions"]["force"] == "Force feedback F = A (p1 - p2)"
        assert df.attrs["selection"]["segment"] == 2 and [s["name"] for s in df.attrs["segments"]][0] == "hold before"


def test_segment_column_is_minus_one_outside_any_segment(seglog: Path) -> None:
    with open_log(seglog) as log:
        df = log.frame(["force"])
    assert len(df) == ROWS
    np.testing.assert_array_equal(df["segment"].to_numpy(), expected_codes())
    assert df["segment"].dtype == np.int32


@pytest.mark.parametrize(
    ("t_from", "t_to", "k", "lo", "hi"),
    [(0.2, 0.45, 1, 200, 450), (None, 0.07, 1, 0, 70), (1.05, None, 1, 1050, ROWS), (0.0, 2.0, 7, 0, ROWS)],
)
def test_time_range_and_decimation_select_rows_by_row_number(seglog: Path, t_from, t_to, k, lo, hi) -> None:
    with open_log(seglog) as log:
        df = log.frame(["force", "compute"], t_from_s=t_from, t_to_s=t_to, decimate=k)
        full = log.channels["compute"].values
    want = np.arange(lo, hi)[::k]
    np.testing.assert_array_equal(df.index.to_numpy(), want)
    np.testing.assert_array_equal(df["compute"].to_numpy(), full[want])
    np.testing.assert_array_equal(df["segment"].to_numpy(), expected_codes()[want])


def test_segment_with_range_and_decimation_is_their_intersection_across_blocks(seglog: Path) -> None:
    with open_log(seglog) as log:
        blocks = list(log.iter_rows(["force"], segment=2, t_from_s=0.55, t_to_s=0.9, decimate=3, rows=64))
    rows = np.concatenate([b["row"] for b in blocks])
    np.testing.assert_array_equal(rows, np.arange(600, 900)[::3])  # decimation counts on across block ends
    assert len(blocks) > 1 and all(len(b["row"]) <= 64 for b in blocks)
    assert all(set(b) == {"time", "force", "row", "segment"} for b in blocks)


def test_bad_selections_are_refused(seglog: Path) -> None:
    with open_log(seglog) as log:
        for k in (0, -2, 1.5, True):
            with pytest.raises(SelectionError, match="decimate"):
                next(log.iter_rows(["force"], decimate=k))
        with pytest.raises(SelectionError, match="empty time range"):
            log.frame(["force"], t_from_s=0.5, t_to_s=0.5)
        with pytest.raises(LogError, match="no channel"):
            log.frame(["forse"])
        assert log.frame(["force"], t_from_s=5.0).empty


def test_truth_rows_take_the_control_time(seglog: Path) -> None:
    with open_log(seglog) as log:
        df = log.frame(["force", "spool"], segment=1, truth=True)
        truth = log.truth["spool"].values
    np.testing.assert_array_equal(df["spool"].to_numpy(), truth[350:600])
    np.testing.assert_array_equal(df["time"].to_numpy(), np.arange(350, 600) / RATE_HZ)
    assert df.attrs["units"]["spool"] == "1" and df.attrs["units"]["time"] == "s"


def test_a_segment_reads_only_its_rows(tmp_path: Path) -> None:
    """A chunk damaged far from the segment does not stop the segment from being read."""
    path = write_segmented_log(tmp_path / "damaged.h5")
    with h5py.File(path, "r") as f:
        info = f["control/data"].id.get_chunk_info(2)  # rows 128..191, before segment 1 (rows 350..599)
    assert info.chunk_offset[0] == 128
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\xff" * info.size)
    with open_log(path) as log:
        df = log.frame(["force"], segment="ramp to 5 kN")
        np.testing.assert_array_equal(df.index.to_numpy(), np.arange(350, 600))
        np.testing.assert_array_equal(df["force"].to_numpy(), np.arange(350, 600) * 100.0 + 3)
        with pytest.raises(LogFormatError, match="cannot read"):
            log.frame(["force"], segment=0)


def test_time_that_went_backwards_is_scanned_not_bisected(tmp_path: Path) -> None:
    path = write_segmented_log(tmp_path / "back.h5", time_shift=(900, -0.5))
    with open_log(path) as log:
        df = log.frame(["seq"], t_from_s=0.42, t_to_s=0.45)
    # rows 420..449 and, after the jump back of 0.5 s, rows 920..949 carry those times as well
    np.testing.assert_array_equal(df.index.to_numpy(), np.r_[np.arange(420, 450), np.arange(920, 950)])


def test_last_segment_of_a_run_cut_short_ends_at_the_end_of_the_log(tmp_path: Path) -> None:
    path = write_segmented_log(tmp_path / "cut.h5", rows=800, stop=False)
    with open_log(path) as log:
        last = log.segments()[-1]
        df = log.frame(["force"], segment=2)
    assert last.ended_by == "end of log" and last.t_end_s == pytest.approx(0.8)
    assert not last.completed
    np.testing.assert_array_equal(df.index.to_numpy(), np.arange(600, 800))


def test_a_damaged_segment_event_keeps_what_its_message_says(tmp_path: Path) -> None:
    path = write_segmented_log(tmp_path / "bad_event.h5")
    with h5py.File(path, "r+") as f:
        ev = f["events"]
        table = ev[()]
        (k,) = [i for i, r in enumerate(table) if r["kind"] == b"segment" and b"ramp" in r["message"]]
        row = table[k]
        row["data"] = b'{"index": 1, "name": "ramp'  # cut mid-way: not JSON
        ev[k] = row
    with open_log(path) as log:
        seg = log.segment(1)
        assert (seg.name, seg.kind, seg.planned_duration_s, seg.parameters) == ("ramp to 5 kN", "ramp", 0.25, {})
        assert "undecodable" in seg.note and "parameters lost" in seg.note
        assert (seg.t_start_s, seg.t_end_s) == (0.35, 0.6)


def test_unreadable_events_say_so_and_rows_still_read(tmp_path: Path) -> None:
    path = write_segmented_log(tmp_path / "no_events.h5")
    with h5py.File(path, "r") as f:
        info = f["events"].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\x00" * info.size)
    with open_log(path) as log:
        with pytest.raises(LogFormatError, match="events"):
            log.segments()
        df = log.frame(["force"], segments=())
        assert len(df) == ROWS and (df["segment"] == OUTSIDE).all()
        assert len(log.frame(["force"], t_from_s=0.1, t_to_s=0.2, segments=())) == 100


def test_existing_reader_api_is_unchanged(seglog: Path) -> None:
    with open_log(seglog) as log:
        blocks = list(log.iter_chunks(["time", "force"], rows=500))
        assert [len(b["time"]) for b in blocks] == [500, 500, 100]
        assert log.rows == ROWS and log.channels["force"].unit == "N"


def test_row_at_bisects_the_time_column(seglog: Path) -> None:
    with open_log(seglog) as log:
        assert [log.row_at(t) for t in (-1.0, 0.0, 0.0005, 0.35, 1.0995, 9.0)] == [0, 0, 1, 350, 1100, ROWS]


def test_rows_are_found_by_time_across_a_gap_in_the_time_base(tmp_path: Path) -> None:
    """Rows lost to an overflow leave a jump forward in time: the nominal-rate guess misses, bisection finds."""
    path = write_segmented_log(tmp_path / "gap.h5", time_shift=(500, 0.3))
    probes = np.r_[-0.1, np.linspace(0.0, 1.5, 301), 0.4995, 0.5, 0.8, 0.9]
    with open_log(path) as log:
        t = log.channels["time"].values
        assert [log.row_at(x) for x in probes] == np.searchsorted(t, probes, side="left").tolist()
        df = log.frame(["seq"], t_from_s=0.85, t_to_s=0.95)
    half = 0.5 / RATE_HZ
    np.testing.assert_array_equal(df.index.to_numpy(), np.flatnonzero((t >= 0.85 - half) & (t < 0.95 - half)))
    assert df.index[0] == 550 and len(df) == 100


# --- the pure parts --------------------------------------------------------------------------------------


@given(
    st.lists(st.integers(1, 40), min_size=1, max_size=8),
    st.integers(0, 30),
    st.integers(0, 30),
)
def test_segment_codes_match_a_row_by_row_count(lengths: list[int], lead: int, tail: int) -> None:
    dt = 1e-3
    starts = np.cumsum([lead, *lengths[:-1]])
    segs = [
        Segment(i, f"s{i}", "hold", a * dt, (a + n) * dt, n * dt, None)
        for i, (a, n) in enumerate(zip(starts, lengths, strict=True))
    ]
    n_rows = int(starts[-1] + lengths[-1] + tail)
    t = np.arange(n_rows) * dt  # as the writer stores it: accumulated rounding included
    got = segment_codes(t, segs, dt)
    want = np.full(n_rows, OUTSIDE)
    for i, (a, n) in enumerate(zip(starts, lengths, strict=True)):
        want[a : a + n] = i
    np.testing.assert_array_equal(got, want)


def test_segments_from_events_without_any_end_take_the_log_end() -> None:
    events = [
        Event(0.5, "segment", "running", "segment 0: a (hold, 1 s)", {"index": 0, "name": "a", "kind": "hold"}),
        Event(float("nan"), "segment", "running", "lost time", {}),
        Event(0.7, "segment", "running", "segment 5: b (ramp, 2 s)", {"_truncated": True, "keys": ["index"]}),
    ]
    a, b = segments_from_events(events, log_end_s=3.0)
    assert (a.t_end_s, a.ended_by, a.planned_duration_s, a.speed_compensation) == (0.7, "next segment", None, None)
    assert (b.index, b.name, b.kind, b.planned_duration_s, b.t_end_s) == (5, "b", "ramp", 2.0, 3.0)
    assert "truncated" in b.note
