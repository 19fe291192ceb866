"""Events, operator commands and heartbeats over shared memory, and the channel set that holds them."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import threading

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from rig.errors import TransitionError
from rig.stream import Event
from rig.supervisor.channel_set import ChannelSet, ChannelSetSpec
from rig.supervisor.command_channel import CommandChannel
from rig.supervisor.event_ring import EventRing, decode_event, encode_event
from rig.supervisor.heartbeats import P_LAST_NS, PARTY0, PARTY_WORDS, Heartbeats, heartbeat_beat
from rig.supervisor.shared import (
    SHM_DIR,
    ChannelFullError,
    RecordTooLargeError,
    SegmentLayoutError,
    SegmentNotFoundError,
)


@pytest.fixture
def events():
    e = EventRing.create(capacity=4, record_bytes=256)
    yield e
    e.close()
    e.unlink()


@pytest.fixture
def channel():
    c = CommandChannel.create(capacity=4, record_bytes=256)
    yield c
    c.close()
    c.unlink()


# -- events ---------------------------------------------------------------------------------------------
def test_events_round_trip_with_numpy_data(events):
    w, rd = events.writer(), events.reader("recorder")
    ev = Event(1.5, "limit", "running", "force limit: 80 kN > 78 kN", {"value_N": np.float64(80e3), "ch": [1, 2]})
    w.put(ev)
    w.put(Event(float("nan"), "overflow", "", "ü and ß survive", {}))
    got, lost = rd.read()
    assert lost == 0 and got[0] == Event(1.5, "limit", "running", ev.message, {"value_N": 80e3, "ch": [1, 2]})
    assert math.isnan(got[1].time_s) and got[1].message == "ü and ß survive"


def test_every_event_reader_keeps_its_own_place_and_counts_its_losses(events):
    w = events.writer()
    early, late = events.reader("tui"), events.reader("recorder")
    for i in range(3):
        w.put(Event(float(i), "info", "ready", f"e{i}"))
    assert [e.message for e in early.read()[0]] == ["e0", "e1", "e2"]
    for i in range(3, 9):
        w.put(Event(float(i), "info", "ready", f"e{i}"))
    got_early, lost_early = early.read()
    got_late, lost_late = late.read()
    assert lost_early == 2 and [e.message for e in got_early] == ["e5", "e6", "e7", "e8"]
    assert lost_late == 5 and [e.message for e in got_late] == ["e5", "e6", "e7", "e8"]
    assert events.reader("new", start="next").read() == ([], 0)


def test_too_large_event_is_refused_or_truncated_by_rule(events):
    big = Event(2.0, "run_end", "ready", "m" * 300, {"limits": list(range(200))})
    with pytest.raises(RecordTooLargeError, match=r"'run_end'.*the event ring holds 256 B"):
        events.writer().put(big)
    raw = encode_event(big, 256, truncate=True)
    assert len(raw) <= 256
    ev = decode_event(raw)
    assert (ev.time_s, ev.kind, ev.state) == (2.0, "run_end", "ready")
    assert ev.data == {"truncated_from_bytes": len(encode_event(big, 10**6))}
    assert ev.message.startswith("mmm") and ev.message.endswith("...")


@given(st.text(max_size=200), st.dictionaries(st.text(max_size=8), st.integers() | st.text(max_size=20), max_size=6))
def test_truncation_always_fits_and_keeps_the_event_identity(message, data):
    ev = Event(0.25, "operator", "armed", message, data)
    raw = encode_event(ev, 160, truncate=True)
    assert len(raw) <= 160
    got = decode_event(raw)
    assert (got.time_s, got.kind, got.state) == (0.25, "operator", "armed")
    if len(encode_event(ev, 10**6)) <= 160:
        assert got == ev


# -- commands ----------------------------------------------------------------------------------------------
def test_requests_reach_the_loop_and_replies_resolve_futures(channel):
    loop, front = channel.server(), channel.client()
    assert not loop.pending and loop.drain() == []
    arm = front.send("arm")
    run = front.send("run", {"procedure": "procedures/paper/fig08_ramp.toml"})
    assert loop.pending and front.pending == 2
    reqs = loop.drain()
    assert [(r.command, r.payload) for r in reqs] == [
        ("arm", {}),
        ("run", {"procedure": "procedures/paper/fig08_ramp.toml"}),
    ]
    assert not loop.pending
    loop.reply(reqs[1].id, False, "run refused in ready: allowed arm, estop")
    loop.reply(reqs[0].id, True, "armed")
    assert not arm.done()  # nothing resolves until someone polls
    assert front.poll() == 2 and front.pending == 0
    assert arm.result(timeout=0) == "armed"
    with pytest.raises(TransitionError, match="run refused in ready: allowed arm, estop"):
        run.result(timeout=0)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**53), 2**53) | st.text(max_size=10),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3),
    max_leaves=8,
)


@given(st.text(min_size=1, max_size=20), st.dictionaries(st.text(max_size=8), json_values, max_size=4))
def test_any_command_and_json_payload_arrive_as_sent(command, payload):
    ch = CommandChannel.create(capacity=2, record_bytes=4096)
    try:
        loop, front = ch.server(), ch.client()
        fut = front.send(command, payload)
        (req,) = loop.drain()
        assert (req.command, req.payload) == (command, payload)
        loop.reply(req.id, True, command)
        front.poll()
        assert fut.result(timeout=0) == command
    finally:
        ch.close()
        ch.unlink()


@given(st.binary(max_size=64))
@example(b"[]")
@example(b'"text"')
@example(b'{"id": 1}')
@example(b'{"id": 1, "command": "arm", "payload": "notadict"}')
@example(b"\xff\xfe")
def test_garbage_records_are_counted_and_skipped_not_raised(garbage):
    ch = CommandChannel.create(capacity=4, record_bytes=128)
    ev = EventRing.create(capacity=4, record_bytes=128)
    try:
        loop = ch.server()
        ch.requests.record_writer().put(garbage)
        events = ev.reader("r")
        ev.ring.record_writer().put(garbage)
        got = loop.drain()
        evs, _ = events.read()
        assert len(got) + loop.undecodable == 1
        assert len(evs) + events.undecodable == 1
    finally:
        for x in (ch, ev):
            x.close()
            x.unlink()


def test_a_full_channel_refuses_to_send_and_never_overwrites_requests(channel):
    loop, front = channel.server(), channel.client()
    for i in range(4):
        front.send("hold", {"i": i})
    with pytest.raises(ChannelFullError, match="4 requests unread"):
        front.send("stop")
    assert [r.payload["i"] for r in loop.drain()] == [0, 1, 2, 3]
    front.send("stop")
    assert [r.command for r in loop.drain()] == ["stop"]


def test_oversized_request_is_refused_and_long_reply_is_cut(channel):
    loop, front = channel.server(), channel.client()
    with pytest.raises(RecordTooLargeError, match="command 'run'"):
        front.send("run", {"text": "x" * 300})
    f = front.send("arm")
    loop.reply(loop.drain()[0].id, False, "refused: " + "because " * 100)
    front.poll()
    with pytest.raises(TransitionError, match=r"^refused: because .*\.\.\.$"):
        f.result(timeout=0)


def test_replies_a_front_end_did_not_poll_for_are_counted_lost(channel):
    loop, front = channel.server(), channel.client()
    futures = []
    for _ in range(3):
        futures.append(front.send("hold"))
        futures.append(front.send("resume"))
        for r in loop.drain():
            loop.reply(r.id, True, r.command)
    assert front.poll() == 4 and front.lost_replies == 2
    assert [f.done() for f in futures] == [False, False, True, True, True, True]
    assert front.fail_pending(TransitionError("loop process died")) == 2
    with pytest.raises(TransitionError, match="loop process died"):
        futures[0].result(timeout=0)


def test_many_front_end_threads_send_while_one_polls(channel):
    big = CommandChannel.create(capacity=256, record_bytes=256)
    try:
        loop, front = big.server(), big.client()
        results: dict[int, list] = {}

        def sender(k: int) -> None:
            results[k] = [front.send("hold", {"thread": k, "n": n}) for n in range(40)]

        threads = [threading.Thread(target=sender, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        served = 0
        while served < 160:
            for r in loop.drain():
                loop.reply(r.id, r.payload["n"] % 2 == 0, f"{r.payload['thread']}:{r.payload['n']}")
                served += 1
            front.poll()
        for t in threads:
            t.join()
        front.poll()
        for k, futs in results.items():
            for n, f in enumerate(futs):
                if n % 2 == 0:
                    assert f.result(timeout=0) == f"{k}:{n}"
                else:
                    assert isinstance(f.exception(timeout=0), TransitionError)
        assert front.pending == 0 and front.lost_replies == 0
    finally:
        big.close()
        big.unlink()


# -- heartbeats --------------------------------------------------------------------------------------------
def test_heartbeats_count_age_and_leave():
    hb = Heartbeats.create(("loop", "front", "recorder"))
    try:
        assert hb.age_s("loop") == math.inf and not hb.alive("loop", 1e9)
        hb.join("front")
        assert hb.count("front") == 0 and hb.alive("front", 1e9)
        assert hb.beat("front") == 1 and hb.beat("front") == 2
        last = int(hb.header[PARTY0 + hb.index("front") * PARTY_WORDS + P_LAST_NS])
        assert hb.age_s("front", now_ns=last + 2_500_000_000) == pytest.approx(2.5)
        i = hb.index("loop")
        hb.join("loop")
        assert heartbeat_beat(hb.header, i, 123) == 1 and hb.count("loop") == 1
        assert hb.age_s("loop", now_ns=1_000_000_123) == pytest.approx(1.0)
        hb.leave("front")
        assert hb.left("front") and not hb.alive("front", 1e9)
        with pytest.raises(KeyError, match="no party 'tui'"):
            hb.beat("tui")
        other = Heartbeats.attach(hb.name)
        assert other.parties == ("loop", "front", "recorder") and other.count("loop") == 1
        other.close()
    finally:
        hb.close()
        hb.unlink()


def test_a_party_whose_process_exited_is_not_alive_however_recent_its_beat():
    hb = Heartbeats.create()
    try:
        code = (
            f"from rig.supervisor.heartbeats import Heartbeats; h = Heartbeats.attach({hb.name!r}); h.join('recorder')"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        assert out.stderr == ""
        assert hb.count("recorder") == 0 and hb.pid("recorder") > 0 and hb.age_s("recorder") < 1e9
        assert not hb.alive("recorder", timeout_s=1e9)
    finally:
        hb.close()
        hb.unlink()


# -- the channel set ----------------------------------------------------------------------------------------
def test_channel_set_is_attached_by_base_name_or_json():
    spec = ChannelSetSpec(sample_width=26, setpoint_width=3, truth_width=10, sample_capacity_rows=64)
    with ChannelSet.create(spec) as owner:
        names = [n for n in owner.description()["segments"].values() if n is not None]
        assert all(n.startswith(owner.base + "-") and (SHM_DIR / n).exists() for n in names)
        by_name = ChannelSet.attach(owner.base)
        by_json = ChannelSet.attach(owner.to_json())
        assert by_name.description() == by_json.description() == json.loads(owner.to_json())
        owner.samples.writer().write_rows(np.arange(26.0)[None, :])
        assert by_json.samples.local_reader("x", start="oldest").read()[0][0, 25] == 25.0
        assert by_name.truth is not None and by_name.truth.width == 10 and by_name.setpoints.width == 3
        assert (by_name.samples.capacity, by_name.setpoints.slots) == (64, 1)
        assert not by_name.owner and by_name.close() and by_json.close()
    assert not any((SHM_DIR / n).exists() for n in names)


def test_channel_set_without_truth_and_bad_descriptions():
    with ChannelSet.create(ChannelSetSpec(sample_width=4, setpoint_width=2)) as owner:
        assert owner.truth is None and owner.description()["segments"]["truth"] is None
        other = ChannelSet.attach(owner.base)
        assert other.truth is None
        other.close()
        desc = owner.description()
        with pytest.raises(SegmentLayoutError, match="layout_version 7"):
            ChannelSet.attach({**desc, "layout_version": 7})
        with pytest.raises(SegmentLayoutError, match="no events segment"):
            ChannelSet.attach({**desc, "segments": {**desc["segments"], "events": None}})
        with pytest.raises(SegmentLayoutError, match="not JSON"):
            ChannelSet.attach("{broken")
        with pytest.raises(SegmentNotFoundError, match="rig-1-deadbeef-samples"):
            ChannelSet.attach("rig-1-deadbeef")
        with pytest.raises(SegmentLayoutError, match="is a row ring, expected a record ring"):
            ChannelSet.attach({**desc, "segments": {**desc["segments"], "events": desc["segments"]["samples"]}})
