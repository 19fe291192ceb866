"""HDF5 test logs: round trip of data and metadata, events, overflow, errors, CLI, bus capture."""

from __future__ import annotations

import json
import math
import threading
from pathlib import Path

import can
import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.channels import CONTROL_CHANNELS, TRUTH_CHANNELS, Channel
from rig.cli import EXIT_LOG, EXIT_OK, main
from rig.config import load_config
from rig.errors import LogError, LogFormatError
from rig.logs import LoggingSettings, LogWriter, RunInfo, config_as_dict, open_log, recover_log
from rig.logs import format as fmt
from rig.logs.bus_capture import BusCapture, capture_path
from rig.stream import Event, SampleBlock, Stream

NC, NT = len(CONTROL_CHANNELS), len(TRUTH_CHANNELS)
FAST = LoggingSettings(flush_interval_s=0.05, poll_interval_s=0.005, chunk_rows=64)


def signal(start: int, n: int, width: int = NC) -> np.ndarray:
    """Deterministic rows: time i/1000 s in column 0, i*100 + column elsewhere (exact in float64)."""
    i = np.arange(start, start + n, dtype=np.float64)
    rows = i[:, None] * 100.0 + np.arange(width)[None, :]
    rows[:, 0] = i / 1000.0
    return rows


CONFIG_TEXT = '[actuator]\nmax_force_N = 78000.0  # section 4\n\n[limits]\nstates = ["armed", "running"]\n'


def full_info() -> RunInfo:
    parsed = {
        "actuator": {"max_force_N": 78000.0, "area_m2": 2.8e-3},
        "limits": {"states": ("armed", "running"), "high": float("inf"), "detector": [{"name": "f", "n": 3}]},
        "logging": {"flush_interval_s": 0.5, "compression": "gzip"},
    }
    return RunInfo(
        test_name="step response 10 kN",
        campaign="commissioning-2024",
        procedure_name="step_10kN",
        procedure_text='[[segment]]\nkind = "ramp"\nforce_N = 1e4\n',
        config_text=CONFIG_TEXT,
        config_parsed=parsed,
        operator="A. Operator",
        backend="sim",
        seed=42,
        rate_Hz=1000.0,
        parameters={
            "amplitude_N": 1.0e4,
            "repeat": 3,
            "label": "é",
            "on": True,
            "list": [1, 2.5],
            "gain": np.float64(0.25),
        },
        notes="first run after valve change",
    )


def write_log(
    path: Path,
    blocks: int = 10,
    rows: int = 50,
    info: RunInfo | None = None,
    truth: bool = True,
    status: str = "completed",
    reason: str = "end of procedure",
) -> int:
    w = LogWriter(
        path,
        info or RunInfo(test_name="t"),
        channels=CONTROL_CHANNELS,
        truth_channels=TRUTH_CHANNELS if truth else None,
        settings=FAST,
    )
    w.start()
    n = 0
    for b in range(blocks):
        rows_b = signal(n, rows)
        w.submit(SampleBlock(rows_b, -rows_b[:, :NT] if truth else None))
        if b == 1:
            w.submit(Event(rows_b[0, 0], "state", "running", "procedure started", {"segment": 0}))
        n += rows
    w.close(status, reason)
    return n


def test_rows_truth_units_and_time_base_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "run.h5"
    n = write_log(path, blocks=13, rows=37)  # 481 rows: several chunks and a partial one
    with open_log(path) as log:
        assert log.complete and log.status == "completed" and log.reason == "end of procedure"
        assert log.rows == n
        got = np.column_stack([log.channels[c.name].values for c in CONTROL_CHANNELS])
        np.testing.assert_array_equal(got, signal(0, n))
        truth = np.column_stack([log.truth[c.name].values for c in TRUTH_CHANNELS])
        np.testing.assert_array_equal(truth, -signal(0, n)[:, :NT])
        for c in CONTROL_CHANNELS:
            ch = log.channels[c.name]
            assert (ch.unit, ch.description) == (c.unit, c.description)
        assert log.truth["force"].description == "True hydraulic force A (p1 - p2)"
        assert log.duration_s == pytest.approx((n - 1) / 1000.0)
        assert log.rate_Hz == 1000.0
    with h5py.File(path, "r") as f:  # self-describing with plain h5py, no rig code (strings: fixed-length UTF-8)
        ds = f["control/data"]
        assert [c.decode() for c in ds.attrs["columns"]] == [c.name for c in CONTROL_CHANNELS]
        assert [u.decode() for u in ds.attrs["units"]] == [c.unit for c in CONTROL_CHANNELS]
        assert ds.compression == "gzip" and ds.shuffle and ds.fletcher32 and ds.chunks == (64, NC)
        assert f["control"].attrs["start_time_utc"].decode().endswith("+00:00")
        assert f["control/channels"][3]["name"] == b"force"
        assert "NOT measurements" in f["truth"].attrs["description"].decode()
        assert f["status"][0]["rows"] == n and f["status"][0]["status"] == b"completed"
        assert json.loads(f["provenance/config_parsed"][()]) == {}  # RunInfo(test_name="t"): nothing parsed
        np.testing.assert_array_equal(f["control/data"][()], signal(0, n))  # HDF5 checks each chunk's Fletcher-32


def test_every_metadata_item_round_trips(tmp_path: Path) -> None:
    path = tmp_path / "meta.h5"
    info = full_info()
    write_log(path, info=info, status="tripped", reason="force limit 80 kN exceeded")
    with open_log(path) as log:
        assert log.run_info == info
        md = log.metadata
    assert md["status"] == "tripped" and md["reason"] == "force limit 80 kN exceeded" and md["complete"]
    assert md["procedure_sha256"] == info.procedure_sha256 and len(md["procedure_sha256"]) == 64
    assert md["config_parsed"]["actuator"]["max_force_N"] == 78000.0
    assert md["config_parsed"]["logging"]["flush_interval_s"] == 0.5
    assert md["config_parsed"]["limits"]["states"] == ["armed", "running"]  # JSON: tuples are lists
    assert md["config_parsed"]["limits"]["high"] == float("inf") and md["config_text"] == CONFIG_TEXT
    assert md["parameters"]["gain"] == 0.25 and type(md["parameters"]["gain"]) is float
    assert md["parameters"] == info.parameters and md["seed"] == 42
    for key in ("test_name", "campaign", "procedure_name", "operator", "backend", "notes"):
        assert md[key] == getattr(info, key)
    assert md["software"] == "rig" and md["software_version"]
    assert md["git_commit"] and md["host_hostname"] and md["host_pid"] > 0
    assert md["libraries"]["h5py"] == h5py.__version__ and md["libraries"]["hdf5"] == h5py.version.hdf5_version
    assert md["format"] == fmt.FORMAT_NAME and md["format_version"] == fmt.FORMAT_VERSION
    assert md["start_time_utc"] <= md["end_time_utc"]
    with h5py.File(path, "r") as f:  # browsable tree beside the JSON
        assert f["provenance/config/actuator"].attrs["max_force_N"] == 78000.0
        assert f["provenance/parameter_values"].attrs["repeat"] == 3


def test_seed_none_and_empty_info_round_trip(tmp_path: Path) -> None:
    path = tmp_path / "empty.h5"
    write_log(path, blocks=0, truth=False)
    with open_log(path) as log:
        assert log.run_info == RunInfo(test_name="t")
        assert log.rows == 0 and log.duration_s == 0.0 and log.truth == {} and log.events == []
        assert log.channels["force"].values.shape == (0,)


def test_events_table_and_json_data(tmp_path: Path) -> None:
    path = tmp_path / "events.h5"
    w = LogWriter(path, RunInfo(), settings=FAST)
    w.start()
    w.submit(SampleBlock(signal(0, 10)))
    w.submit(Event(0.005, "limit", "running", "force 81 kN > 80 kN", {"channel": "force", "value_N": 81e3}))
    w.submit(Event(float("nan"), "operator", "", "stop pressed"))  # no time: takes the last row's time
    w.submit(Event(0.009, "info", "stopping", "x" * 5000, {"big": list(range(3000))}))
    w.close("stopped", "operator stop")
    with open_log(path) as log:
        ev = log.events
    assert [e.kind for e in ev] == ["limit", "operator", "info"]
    assert ev[0] == Event(0.005, "limit", "running", "force 81 kN > 80 kN", {"channel": "force", "value_N": 81e3})
    assert ev[1].time_s == pytest.approx(0.009) and ev[1].data == {}
    assert ev[2].message.endswith("\u2026") and len(ev[2].message.encode()) <= fmt.MESSAGE_BYTES
    assert ev[2].data["_truncated"] is True and ev[2].data["keys"] == ["big"]


TEXT = st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",))  # HDF5 fixed strings end at NUL


@settings(max_examples=60, deadline=None)
@given(
    kind=st.text(TEXT, max_size=40),
    message=st.text(TEXT, max_size=1200),
    data=st.dictionaries(
        st.text(max_size=10),
        st.one_of(st.integers(-(2**53), 2**53), st.text(max_size=20), st.floats(allow_nan=False), st.booleans()),
        max_size=20,
    ),
)
def test_event_record_decodes_to_the_event_or_a_marked_prefix(kind: str, message: str, data: dict) -> None:
    ev = Event(1.5, kind, "armed", message, data)
    back = fmt.decode_event(np.array([fmt.event_record(ev)], dtype=fmt.EVENT_DTYPE)[0])
    for sent, got, limit in ((kind or "info", back.kind, fmt.KIND_BYTES), (message, back.message, fmt.MESSAGE_BYTES)):
        if len(sent.encode()) <= limit:
            assert got == sent
        else:
            assert got.endswith("\u2026") and sent.startswith(got[:-1])
    assert back.data == data and back.time_s == 1.5 and back.state == "armed"


def test_unencodable_text_is_replaced_not_fatal() -> None:
    rec = fmt.event_record(Event(0.0, "info", "", "bad \ud800 char", {"k": "\udcff"}))
    back = fmt.decode_event(np.array([rec], dtype=fmt.EVENT_DTYPE)[0])
    assert back.message == "bad ? char" and back.data == {"k": "?"}


@given(st.text(TEXT, max_size=300), st.integers(4, 64))
def test_fit_utf8_cuts_on_a_character_boundary(text: str, nbytes: int) -> None:
    raw = fmt.fit_utf8(text, nbytes)
    assert len(raw) <= nbytes
    decoded = raw.decode("utf-8")  # never a broken character
    assert decoded == text or decoded.endswith("\u2026")


def test_queue_overflow_is_counted_and_recorded_as_an_event(tmp_path: Path) -> None:
    path = tmp_path / "overflow.h5"
    w = LogWriter(path, RunInfo(), settings=LoggingSettings(queue_blocks=4, flush_interval_s=0.05, chunk_rows=64))
    accepted = [w.submit(SampleBlock(signal(10 * b, 10))) for b in range(10)]  # thread not started: queue fills
    assert accepted == [True] * 4 + [False] * 6
    w.start()
    w.close("completed")
    with open_log(path) as log:
        assert log.rows == 40
        np.testing.assert_array_equal(log.channels["seq"].values, signal(0, 40)[:, 1])
        over = [e for e in log.events if e.kind == "overflow"]
        assert log.metadata["dropped_blocks"] == 6 and log.metadata["dropped_rows"] == 60
    assert len(over) == 1 and over[0].data["dropped_blocks"] == 6 and over[0].data["dropped_rows"] == 60
    assert over[0].time_s == pytest.approx(0.039) and "gap" in over[0].message


def test_subscription_overflow_is_recorded_too(tmp_path: Path) -> None:
    path = tmp_path / "sub.h5"
    stream = Stream()
    sub = stream.subscribe("log", maxsize=2)
    for b in range(5):
        stream.publish(SampleBlock(signal(10 * b, 10)))
    stream.publish(Event(0.0, "state", "idle", "ready"))
    w = LogWriter(path, RunInfo(), settings=FAST)
    w.start(sub)
    w.close("completed")
    with open_log(path) as log:
        kinds = [e.kind for e in log.events]
        assert log.rows == 20 and log.metadata["dropped_blocks"] == 3
    assert kinds == ["state", "overflow"]


def test_submitted_items_keep_their_order_with_stream_items(tmp_path: Path) -> None:
    path = tmp_path / "order.h5"
    stream = Stream()
    w = LogWriter(path, RunInfo(), settings=FAST)
    w.start(stream.subscribe("log"))
    for k in range(20):
        (stream.publish if k % 2 else w.submit)(Event(k * 1e-3, "info", "", f"event {k}"))
    w.close("completed")
    with open_log(path) as log:
        assert [e.message for e in log.events] == [f"event {k}" for k in range(20)]


def test_bad_blocks_and_backwards_time_are_events_not_silence(tmp_path: Path) -> None:
    path = tmp_path / "bad.h5"
    w = LogWriter(path, RunInfo(), settings=FAST)
    w.submit(SampleBlock(signal(0, 10)))
    w.submit(SampleBlock(np.zeros((3, NC - 1))))
    w.submit(SampleBlock(signal(5, 10)))  # time goes back from 0.009 to 0.005
    w.close("aborted", "test")  # never started: close drains in the writer thread
    with open_log(path) as log:
        assert log.rows == 20 and log.status == "aborted"
        msgs = [e.message for e in log.events]
    assert any("rejected" in m for m in msgs) and any("backwards" in m for m in msgs)


def test_close_validates_status_and_is_idempotent(tmp_path: Path) -> None:
    w = LogWriter(tmp_path / "s.h5", RunInfo())
    w.start()
    with pytest.raises(LogError, match="expected one of completed, stopped, tripped, aborted"):
        w.close("done")
    w.close("completed")
    w.close("completed")
    with pytest.raises(LogError, match="refusing to overwrite"):
        LogWriter(tmp_path / "s.h5", RunInfo())


def test_context_manager_marks_an_exception_aborted(tmp_path: Path) -> None:
    path = tmp_path / "cm.h5"
    with pytest.raises(RuntimeError), LogWriter(path, RunInfo()) as w:
        w.start()
        raise RuntimeError("boom")
    with open_log(path) as log:
        assert log.status == "aborted" and "boom" in log.reason


def test_iter_chunks_reads_in_blocks(tmp_path: Path) -> None:
    path = tmp_path / "big.h5"
    n = write_log(path, blocks=20, rows=100)
    with open_log(path) as log:
        blocks = list(log.iter_chunks(["time", "force"], rows=300))
        truth = list(log.iter_chunks(["spool"], rows=1000, truth=True))
        with pytest.raises(LogError, match="no channel"):
            list(log.iter_chunks(["nope"]))
    assert [len(b["force"]) for b in blocks] == [300] * 6 + [200]
    np.testing.assert_array_equal(np.concatenate([b["force"] for b in blocks]), signal(0, n)[:, 3])
    np.testing.assert_array_equal(np.concatenate([b["spool"] for b in truth]), -signal(0, n)[:, 7])


def test_missing_truth_rows_are_nan(tmp_path: Path) -> None:
    path = tmp_path / "t.h5"
    w = LogWriter(path, RunInfo(), truth_channels=TRUTH_CHANNELS, settings=FAST)
    w.submit(SampleBlock(signal(0, 5)))
    w.close("completed")
    with open_log(path) as log:
        assert np.isnan(log.truth["p1"].values).all() and log.truth["p1"].values.shape == (5,)


def test_uncompressed_and_inline_compression_settings(tmp_path: Path) -> None:
    for i, s in enumerate(
        [
            LoggingSettings(compression="none", chunk_rows=32),
            LoggingSettings(compress_threads=0, compression_level=9, chunk_rows=32),
            LoggingSettings(deflate_strategy="default", chunk_rows=32),
        ]
    ):
        path = tmp_path / f"c{i}.h5"
        w = LogWriter(path, RunInfo(), settings=s)
        w.submit(SampleBlock(signal(0, 100)))
        w.close("completed")
        with open_log(path) as log:
            np.testing.assert_array_equal(log.channels["p2"].values, signal(0, 100)[:, 5])
        with h5py.File(path, "r") as f:  # closed log: every chunk went through the filters
            ds = f["control/data"]
            assert [ds.id.get_chunk_info(k).filter_mask for k in range(ds.id.get_num_chunks())] == [0] * 4


def test_a_flush_stores_the_partial_chunk_unfiltered_and_readable(tmp_path: Path) -> None:
    path = tmp_path / "partial.h5"
    on_disk = threading.Event()
    w = LogWriter(path, RunInfo(), settings=FAST, on_flush=lambda rows: rows >= 100 and on_disk.set())
    w.submit(SampleBlock(signal(0, 100)))  # one full chunk of 64 rows and 36 in the next
    w.start()
    assert on_disk.wait(60.0), "writer never flushed"  # a safety net, not a timing assertion
    with h5py.File(path, "r", swmr=True) as f:
        ds = f["control/data"]
        masks = [ds.id.get_chunk_info(k).filter_mask for k in range(ds.id.get_num_chunks())]
        np.testing.assert_array_equal(ds[:], signal(0, 100))
    assert masks == [0, 0b11]
    w.close("completed")


def test_not_hdf5_truncated_and_foreign_hdf5_files_are_refused(tmp_path: Path) -> None:
    text = tmp_path / "notes.h5"
    text.write_text("not a log")
    with pytest.raises(LogFormatError, match=r"notes\.h5: not an HDF5 file"):
        open_log(text)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(LogFormatError, match=r"foreign\.h5: an HDF5 file but not a rig log"):
        open_log(foreign)
    good = tmp_path / "good.h5"
    write_log(good, blocks=40, rows=100)
    cut = tmp_path / "cut.h5"
    data = good.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogFormatError, match=r"cut\.h5: .*truncated"):
        open_log(cut)
    with pytest.raises(LogError, match="no such file"):
        open_log(tmp_path / "missing.h5")
    newer = tmp_path / "newer.h5"
    write_log(newer, blocks=1)
    with h5py.File(newer, "r+") as f:
        f.attrs["format_version"] = fmt.FORMAT_VERSION + 1
    with pytest.raises(LogFormatError, match="format version"):
        open_log(newer)


def test_cli_info_export_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cli.h5"
    n = write_log(path, info=full_info(), blocks=4, rows=25)
    assert main(["log", "info", str(path)]) == EXIT_OK
    out = capsys.readouterr().out
    for text in (
        "completed: end of procedure",
        "step response 10 kN",
        "A. Operator",
        "seed 42",
        "force ",
        f"{n} rows at 1000 Hz",
        "truth",
        "events     1",
    ):
        assert text in out
    assert main(["log", "info", "--json", str(path)]) == EXIT_OK
    md = json.loads(capsys.readouterr().out)
    assert md["rows"] == n and md["channels"][3] == ["force", "N", "Force feedback F = A (p1 - p2)"]
    csv_path = tmp_path / "cli.csv"
    assert main(["log", "export", str(path), "--out", str(csv_path), "--channels", "time,force"]) == EXIT_OK
    lines = csv_path.read_text().splitlines()
    assert lines[0] == "time [s],segment [1],force [N]" and len(lines) == n + 1  # no segment events: -1
    assert [float(v) for v in lines[2].split(",")] == [0.001, -1.0, 103.0]
    assert main(["log", "export", str(path), "--out", str(csv_path), "--channels", "forse"]) == EXIT_LOG
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"\x00" * 100)
    assert main(["log", "info", str(junk)]) == EXIT_LOG
    assert "junk.h5: not an HDF5 file" in capsys.readouterr().err
    assert main(["log", "recover", str(path)]) == EXIT_OK
    assert "nothing to recover" in capsys.readouterr().err


def test_recover_refuses_complete_logs(tmp_path: Path) -> None:
    path = tmp_path / "done.h5"
    write_log(path, blocks=1)
    with pytest.raises(LogError, match="nothing to recover"):
        recover_log(path)


def test_logging_section_in_the_default_config() -> None:
    cfg = load_config()
    s = cfg.logging
    assert s.flush_interval_s <= 1.0
    assert s == LoggingSettings()
    parsed = config_as_dict(cfg)
    assert parsed["logging"]["queue_blocks"] == 4096 and parsed["actuator"]["max_force_N"] == 78000.0
    assert RunInfo(config_parsed=parsed).config_parsed == parsed  # already JSON-normalised


def test_bus_capture_writes_blf_and_asc(tmp_path: Path) -> None:
    log_path = tmp_path / "run.h5"
    assert capture_path(log_path, "blf") == tmp_path / "run.h5.blf"
    msgs = [
        can.Message(timestamp=100.0 + i * 1e-3, arbitration_id=0x200 + i, data=bytes([i, 0xAA]), is_extended_id=False)
        for i in range(50)
    ]
    for fmt_name, reader in (("blf", can.BLFReader), ("asc", can.ASCReader)):
        cap = BusCapture.for_log(log_path, fmt_name)
        tx = can.Bus(interface="virtual", channel=f"rig-log-test-{fmt_name}")
        rx = can.Bus(interface="virtual", channel=f"rig-log-test-{fmt_name}")
        try:
            for m in msgs:
                tx.send(m)
                received = rx.recv(timeout=5.0)
                assert received is not None
                cap.on_message_received(received)  # what a can.Notifier does in its thread
        finally:
            tx.shutdown()
            rx.shutdown()
            cap.stop()
        back = list(reader(str(capture_path(log_path, fmt_name))))
        assert [(m.arbitration_id, bytes(m.data)) for m in back] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
        assert cap.dropped == 0
    with pytest.raises(LogError, match="expected one of blf, asc"):
        BusCapture(tmp_path / "x.trc", "trc")


def test_custom_channels_without_time(tmp_path: Path) -> None:
    path = tmp_path / "custom.h5"
    chans = (Channel("a", "V", "first"), Channel("b", "A", "second"))
    w = LogWriter(path, RunInfo(rate_Hz=50.0), channels=chans)
    w.submit(SampleBlock(np.array([[1.0, 2.0], [3.0, 4.0]])))
    w.close("completed")
    with open_log(path) as log:
        assert log.channels["b"].values.tolist() == [2.0, 4.0] and log.channels["a"].unit == "V"
        assert math.isclose(log.duration_s, 2 / 50.0)
    with pytest.raises(LogError, match="duplicate channel names"):
        LogWriter(tmp_path / "dup.h5", RunInfo(), channels=(chans[0], chans[0]))
