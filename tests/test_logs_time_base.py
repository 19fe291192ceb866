"""Each log has its own time base: the writer subtracts the offset from the time column and from event
times and keeps it as an attribute; a log whose time does not start at 0 (written before) still reads."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from rig.channels import CONTROL_CHANNELS
from rig.errors import LogError
from rig.logs import LoggingSettings, LogWriter, RunInfo, open_log
from rig.logs import format as fmt
from rig.stream import Event, SampleBlock

FAST = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=64)
NC = len(CONTROL_CHANNELS)
T0 = 44.4  # where a campaign's loop clock stood when its fourth test began


def rows_from(t0_s: float, n: int) -> np.ndarray:
    rows = np.zeros((n, NC))
    rows[:, 0] = t0_s + np.arange(n) / 1000.0
    rows[:, 1] = np.arange(n)  # seq
    return rows


def write(path: Path, *, offset: float | None, t0_s: float = T0, blocks: int = 4, rows: int = 50) -> list[np.ndarray]:
    w = LogWriter(path, RunInfo(test_name="t", rate_Hz=1000.0), settings=FAST, time_offset_s=offset)
    w.start()
    # before the first row: events with and without a time (the offset is not known yet when None)
    w.submit(Event(t0_s, "run_start", "ready", "run started"))
    w.submit(Event(float("nan"), "operator", "ready", "arm"))
    sent = []
    for b in range(blocks):
        block = rows_from(t0_s + b * rows / 1000.0, rows)
        sent.append(block.copy())
        w.submit(SampleBlock(block, None))
        if b == 1:
            w.submit(Event(t0_s + 0.06, "segment", "running", "segment 0: s (hold, 0.1 s)", {"index": 0, "name": "s"}))
        assert np.array_equal(block, sent[-1])  # the caller's block is left as it was
    w.close("completed", "done")
    return sent


def test_a_log_starts_at_zero_with_the_offset_in_its_attributes(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    sent = write(path, offset=None)
    with open_log(path) as log:
        assert log.complete, log.problems
        t = log.channels["time"].values
        assert t[0] == 0.0
        assert t == pytest.approx(np.concatenate(sent)[:, 0] - T0, abs=1e-12)
        assert log.time_offset_s == T0
        assert log.file.attrs["time_offset_s"] == T0
        assert fmt.attr_text(log.file.attrs["start_time_utc"]).endswith("+00:00")  # the wall-clock start, zoned
        kinds = [(e.kind, e.time_s) for e in log.events]
        assert kinds[0] == ("run_start", 0.0)
        assert kinds[1][0] == "operator" and np.isnan(kinds[1][1])  # no time and no row yet: none given
        assert dict(kinds)["segment"] == pytest.approx(0.06, abs=1e-12)
        status = fmt.decode_status(log.file[fmt.STATUS][0])
        assert status["duration_s"] == pytest.approx(log.duration_s, abs=1e-12)  # /status agrees with rig log info
        seg = log.segment(0)
        assert seg.t_start_s == pytest.approx(0.06, abs=1e-12)
        assert log.frame(["force"], segment=0)["time"].iloc[0] == pytest.approx(0.06, abs=1e-12)


def test_a_given_offset_is_subtracted_and_kept(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    write(path, offset=40.0)
    with open_log(path) as log:
        assert log.complete
        assert log.time_offset_s == 40.0
        assert log.channels["time"].values[0] == pytest.approx(T0 - 40.0, abs=1e-12)
        assert log.events[0].time_s == pytest.approx(T0 - 40.0, abs=1e-12)


def test_an_offset_that_is_not_a_number_is_refused(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="time_offset_s"):
        LogWriter(tmp_path / "t.h5", RunInfo(), time_offset_s=float("nan"))
    assert not (tmp_path / "t.h5").exists()


def test_a_log_with_only_events_takes_the_first_event_as_its_start(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    w = LogWriter(path, RunInfo(), settings=FAST, time_offset_s=None)
    w.start()
    w.submit(Event(12.5, "run_start", "ready", "run started"))
    w.submit(Event(12.75, "run_end", "ready", "refused"))
    w.close("error", "refused")
    with open_log(path) as log:
        assert log.time_offset_s == 12.5
        assert [e.time_s for e in log.events] == [0.0, 0.25]


def test_a_log_whose_time_is_the_loop_clock_still_reads(tmp_path: Path) -> None:
    """Logs written before each had its own time base: no attribute, time from 44.4 s."""
    path = tmp_path / "old.h5"
    write(path, offset=0.0)
    with h5py.File(path, "r+") as f:
        del f.attrs["time_offset_s"]
    with open_log(path) as log:
        assert log.time_offset_s is None
        assert log.channels["time"].values[0] == pytest.approx(T0)
        assert log.duration_s == pytest.approx(0.199)
        seg = log.segment(0)
        assert seg.t_start_s == pytest.approx(T0 + 0.06)
        df = log.frame(["force"], segment=0)
        assert df["time"].iloc[0] == pytest.approx(T0 + 0.06) and (df["segment"] == 0).all()
        assert log.row_at(T0 + 0.1) == 100
