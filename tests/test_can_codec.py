"""The rig's CAN protocol: DBC, codec, counters, checksums, bus load and the [can] settings."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.bus_load import bus_load, frame_bits
from drivers.can_codec import (
    COUNTER_MODULO,
    SAMPLE_SEQ_BITS,
    CounterCheck,
    Decoded,
    Emergency,
    Frame,
    RigCodec,
    SampleAssembler,
    SequenceUnwrapper,
    crc8_sae_j1850,
    frame_crc,
    load_database,
)
from rig.backend import STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Command, Sample
from rig.config import load_config, parse_config
from rig.errors import ConfigError, ProtocolError

CODEC = RigCodec()
DB = load_database()


def _in_range(sc, *, nan: bool = True):
    """Values the signal can represent (half a step beyond its end codes), NaN sometimes."""
    lo = sc.lo * sc.scale + sc.offset - 0.49 * sc.scale
    hi = sc.hi * sc.scale + sc.offset + 0.49 * sc.scale
    finite = st.floats(lo, hi, allow_nan=False)
    return st.one_of(finite, st.just(math.nan)) if nan else finite


samples = st.builds(
    Sample,
    seq=st.integers(0, 2**40),
    t_s=st.just(0.0),
    p1_Pa=_in_range(CODEC.p1),
    p2_Pa=_in_range(CODEC.p2),
    velocity_m_s=_in_range(CODEC.velocity),
    position_m=_in_range(CODEC.position),
    supply_pressure_Pa=_in_range(CODEC.supply),
    valve_command=_in_range(CODEC.echo),
    solenoid_energised=st.booleans(),
    bypass_open=st.booleans(),
    status=st.integers(0, 7),
)

commands = st.builds(
    Command,
    seq=st.integers(0, 2**40),
    valve_command=_in_range(CODEC.valve, nan=False),
    solenoid_energise=st.booleans(),
    position_setpoint_m=_in_range(CODEC.setpoint, nan=False),
)


def _close(decoded: float, original: float, step: float) -> bool:
    if math.isnan(original):
        return math.isnan(decoded)
    return abs(decoded - original) <= step


# -- the DBC and the checksum ---------------------------------------------------------------


def test_crc8_sae_j1850_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_dbc_messages_and_identifiers():
    names = {m.name: m.frame_id for m in DB.messages}
    assert names == {
        "SYNC": 0x080,
        "IO_EMCY": 0x081,
        "IO_PRESSURES": 0x181,
        "SV_COMMAND": 0x201,
        "IO_MOTION": 0x281,
        "IO_HEARTBEAT": 0x701,
        "SV_HEARTBEAT": 0x77F,
    }
    for m in DB.messages:
        sig = {s.name: s for s in m.signals}
        assert sig["Counter"].length == 4, m.name
        crc = sig["CRC"]
        assert crc.length == 8 and crc.start == 8 * (m.length - 1), m.name


def test_scaling_resolves_at_least_a_16_bit_converter_over_the_configured_sensor_ranges():
    sn = load_config().sensors
    ranges = {
        (CODEC.p1, CODEC.p2, CODEC.supply): (sn.pressure_min_Pa, sn.pressure_max_Pa),
        (CODEC.velocity,): (-sn.velocity_max_m_s, sn.velocity_max_m_s),
        (CODEC.position, CODEC.setpoint): (-sn.position_max_m, sn.position_max_m),
    }
    for scalings, (lo, hi) in ranges.items():
        lsb = (hi - lo) / 2**sn.adc_bits
        for sc in scalings:
            assert sc.scale <= lsb * (1 + 1e-12)
            assert sc.lo * sc.scale + sc.offset <= lo + sc.scale
            assert sc.hi * sc.scale + sc.offset >= hi - 2 * sc.scale  # top code reserved: invalid
            assert not sc.lo <= sc.invalid <= sc.hi
    assert CODEC.valve.scale <= 2.0 / 2 ** load_config().sensors.dac_bits


# -- round trips ----------------------------------------------------------------------------


@given(samples)
def test_sample_round_trip_within_one_step(s):
    a, b = CODEC.encode_sample(s)
    got = CODEC.decode_sample(CODEC.decode(a), CODEC.decode(b), rate_Hz=1000.0)
    assert got.seq == s.seq % 2**SAMPLE_SEQ_BITS
    assert got.t_s == pytest.approx(got.seq / 1000.0)
    for name, sc in (
        ("p1_Pa", CODEC.p1),
        ("p2_Pa", CODEC.p2),
        ("supply_pressure_Pa", CODEC.supply),
        ("velocity_m_s", CODEC.velocity),
        ("position_m", CODEC.position),
        ("valve_command", CODEC.echo),
    ):
        assert _close(getattr(got, name), getattr(s, name), sc.scale), name
    assert (got.solenoid_energised, got.bypass_open, got.status) == (s.solenoid_energised, s.bypass_open, s.status)


@given(commands, st.booleans())
def test_command_round_trip_within_one_step(c, enable):
    got, got_enable = CODEC.decode_command(CODEC.decode(CODEC.encode_command(c, enable)))
    assert got.seq == c.seq % 2**16 and got_enable == enable
    assert got.solenoid_energise == c.solenoid_energise
    assert abs(got.valve_command - c.valve_command) <= CODEC.valve.scale
    assert abs(got.position_setpoint_m - c.position_setpoint_m) <= CODEC.setpoint.scale


def test_out_of_range_values_saturate_and_nan_is_invalid():
    s = Sample(
        seq=1,
        t_s=0.0,
        p1_Pa=99e6,
        p2_Pa=-5e6,
        velocity_m_s=math.inf,
        position_m=-1.0,
        supply_pressure_Pa=math.nan,
        valve_command=2.0,
        solenoid_energised=False,
        bypass_open=True,
    )
    got = CODEC.decode_sample(*(CODEC.decode(f) for f in CODEC.encode_sample(s)), rate_Hz=1000.0)
    assert got.p1_Pa == pytest.approx(35e6, abs=3 * CODEC.p1.scale)
    assert got.p2_Pa == 0.0
    assert got.velocity_m_s == pytest.approx(0.5, abs=CODEC.velocity.scale)
    assert got.position_m == pytest.approx(-0.15, abs=CODEC.position.scale)
    assert math.isnan(got.supply_pressure_Pa)
    assert got.valve_command == pytest.approx(1.0, abs=CODEC.echo.scale)


def test_non_finite_command_is_refused():
    with pytest.raises(ProtocolError, match="valve_command"):
        CODEC.encode_command(
            Command(seq=1, valve_command=math.nan, solenoid_energise=True, position_setpoint_m=0.0), True
        )


def test_heartbeat_sync_and_emergency_round_trip():
    hb = CODEC.decode_heartbeat(CODEC.decode(CODEC.encode_heartbeat("io", 5, True, 9)))
    assert (hb.state, hb.lockstep, hb.counter) == (5, True, 9)
    sync = CODEC.decode(CODEC.encode_sync(17))
    assert sync.name == "SYNC" and sync.counter == 1 and CODEC.ids["SYNC"] == 0x080
    e = Emergency(error_code=0x8130, error_register=1, bad_frames=70000, detail=3)
    got = CODEC.decode_emcy(CODEC.decode(CODEC.encode_emcy(e, 2)))
    assert got == Emergency(0x8130, 1, 0xFFFF, 3)


# -- faults: random frames, bad checksum, length, identifier, counter -----------------------


@settings(max_examples=400)
@given(st.sampled_from(sorted(CODEC.ids.values())) | st.integers(0, 0x7FF), st.binary(max_size=8))
def test_random_frames_decode_or_raise_protocol_error(arb, data):
    try:
        d = CODEC.decode(Frame(arb, data))
    except ProtocolError:
        return
    assert d.name == CODEC.name_of(arb)
    for fn in (CODEC.decode_command, CODEC.decode_heartbeat, CODEC.decode_emcy):
        try:
            fn(d)
        except ProtocolError:
            pass
    try:
        CODEC.decode_sample(d, d, 1000.0)
    except ProtocolError:
        pass


@given(samples, st.integers(0, 63), st.integers(0, 1))
def test_any_single_bit_error_is_detected(s, bit, which):
    frame = CODEC.encode_sample(s)[which]
    data = bytearray(frame.data)
    data[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(ProtocolError, match="checksum"):
        CODEC.decode(Frame(frame.arbitration_id, bytes(data)))


def test_bad_length_unknown_id_and_foreign_node():
    a, _ = CODEC.encode_sample(Sample(1, 0.0, 1e6, 1e6, 0.0, 0.0, 28e6, 0.0, True, False))
    with pytest.raises(ProtocolError, match="length"):
        CODEC.decode(Frame(a.arbitration_id, a.data[:7]))
    with pytest.raises(ProtocolError, match="not a rig message"):
        CODEC.decode(Frame(0x123, a.data))
    # The checksum covers the identifier: the same bytes from node 2 do not pass as node 1's.
    other = RigCodec(io_node_id=2)
    assert other.ids["IO_PRESSURES"] == 0x182 and other.ids["SV_COMMAND"] == 0x202
    with pytest.raises(ProtocolError):
        other.decode(Frame(0x182, a.data))
    assert other.decode(other.encode_sample(Sample(1, 0.0, 1e6, 1e6, 0.0, 0.0, 28e6, 0.0, True, False))[0])


def test_codec_refuses_bad_node_ids():
    with pytest.raises(ProtocolError, match="io_node_id"):
        RigCodec(io_node_id=0)
    with pytest.raises(ProtocolError, match="differ"):
        RigCodec(io_node_id=5, supervisor_node_id=5)


def _decoded(counter: int, arb: int = 0x181) -> Decoded:
    return Decoded("IO_PRESSURES", arb, counter, {})


def test_counter_check_drops_repeats_and_counts_lost_frames():
    cc = CounterCheck()
    cc.check(_decoded(14))
    cc.check(_decoded(15))
    cc.check(_decoded(0))  # wraps
    with pytest.raises(ProtocolError, match="repeated"):
        cc.check(_decoded(0))
    with pytest.raises(ProtocolError, match="out of order"):
        cc.check(_decoded(15))
    cc.check(_decoded(3))  # 1 and 2 were lost
    assert cc.lost == 2
    cc.check(_decoded(7, arb=0x281))  # identifiers are tracked apart
    cc.reset()
    cc.check(_decoded(3))


@given(st.integers(0, 2**20), st.lists(st.integers(1, 1000), max_size=50))
def test_sequence_unwrapper_follows_gaps_below_half_the_modulo(start, steps):
    u = SequenceUnwrapper(SAMPLE_SEQ_BITS)
    seq = start
    assert u.unwrap(seq % 2**SAMPLE_SEQ_BITS) == start % 2**SAMPLE_SEQ_BITS
    offset = start - start % 2**SAMPLE_SEQ_BITS
    for step in steps:
        seq += step
        assert u.unwrap(seq % 2**SAMPLE_SEQ_BITS) + offset == seq


def test_sample_assembler_pairs_frames_of_one_period_and_unwraps_seq():
    asm = SampleAssembler(CODEC, rate_Hz=1000.0)
    out = []
    for seq in range(2040, 2060):
        s = Sample(seq, 0.0, 2e6, 1e6, 0.01, 0.002, 28e6, 0.1, True, False, STATUS_SENSOR_FAULT)
        a, b = (CODEC.decode(f) for f in CODEC.encode_sample(s))
        if seq == 2050:
            assert asm.add(b) is None  # motion without its pressures: dropped
            continue
        assert asm.add(a) is None
        got = asm.add(b)
        assert got is not None
        out.append(got.seq)
    assert out == [s for s in range(2040, 2060) if s != 2050]
    assert asm.unpaired == 1
    # A pressures frame followed by the motion frame of another period: both dropped.
    s1 = Sample(3000, 0.0, 2e6, 1e6, 0.0, 0.0, 28e6, 0.0, True, False)
    s2 = Sample(3001, 0.0, 2e6, 1e6, 0.0, 0.0, 28e6, 0.0, True, False)
    asm.add(CODEC.decode(CODEC.encode_sample(s1)[0]))
    assert asm.add(CODEC.decode(CODEC.encode_sample(s2)[1])) is None
    assert asm.unpaired == 3


def test_status_bits_travel():
    for status in (STATUS_WATCHDOG, STATUS_SENSOR_FAULT, STATUS_OUTPUTS_DISABLED, 7):
        s = Sample(1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, False, status)
        assert CODEC.decode_sample(*(CODEC.decode(f) for f in CODEC.encode_sample(s)), 1000.0).status == status


def test_frame_crc_is_in_the_last_byte():
    f = CODEC.encode_sync(3)
    assert len(f.data) == 2 and f.data[-1] == frame_crc(0x080, f.data)
    assert f.data[0] & 0x0F == 3 % COUNTER_MODULO


# -- bus load ---------------------------------------------------------------------------------


def test_frame_bits_worst_case_stuffing():
    assert frame_bits(8) == 135 and frame_bits(0) == 55
    assert frame_bits(8, worst_case=False) == 111
    assert frame_bits(8, extended=True) == 160
    with pytest.raises(ValueError):
        frame_bits(9)


def test_bus_load_at_1_kHz_matches_the_hand_count():
    # Per period: IO_PRESSURES, IO_MOTION, SV_COMMAND (8 bytes each, 135 bits worst case);
    # 10 Hz: two 4-byte heartbeats (95 bits); lockstep adds a 2-byte SYNC (75 bits) per period.
    assert bus_load(DB, 1e6).bits_per_s_worst == pytest.approx(3 * 135 * 1000 + 2 * 95 * 10)
    assert bus_load(DB, 500e3).load_worst == pytest.approx(406_900 / 500e3)
    assert bus_load(DB, 1e6, lockstep=True).load_worst == pytest.approx((406_900 + 75_000) / 1e6)
    assert bus_load(DB, 1e6, control_rate_Hz=500.0).bits_per_s_worst == pytest.approx(3 * 135 * 500 + 1900)
    assert bus_load(DB, 500e3).load_nominal < bus_load(DB, 500e3).load_worst < 1.0


# -- settings ---------------------------------------------------------------------------------


def test_can_and_serial_settings_load_from_the_demonstrator():
    cfg = load_config()
    can, serial = cfg.can, cfg.serial
    assert can.bitrate_bit_s == 1_000_000 and can.io_node_id == 1 and not can.lockstep
    assert serial.baudrate == 921_600 and serial.watchdog_ms > 0


def test_settings_refuse_udp_multicast_and_out_of_range_values():
    text = load_config().text
    with pytest.raises(ConfigError, match="can.interface"):
        parse_config(text.replace('interface = "socketcan"', 'interface = "udp_multicast"'), "t.toml")
    with pytest.raises(ConfigError, match="can.io_node_id"):
        parse_config(text.replace("io_node_id = 1\n", "io_node_id = 200\n"), "t.toml")


def test_protocol_doc_states_the_computed_bus_load():
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "protocol.md").read_text(encoding="utf-8")
    for lockstep in (False, True):
        for br in (500e3, 1e6):
            bl = bus_load(DB, br, lockstep=lockstep)
            assert f"{100 * bl.load_worst:.1f} % | {100 * bl.load_nominal:.1f} %" in text
