"""The compiled I/O node (sim_backend.io_node): the array cycle agrees with the object cycle, a seed
fixes a run, the node's laws match their references, and a steady cycle creates no Python objects."""

from __future__ import annotations

import dataclasses
import gc
import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numba import njit, prange

from rig.backend import (
    COMMAND_FIELDS,
    SAMPLE_FIELDS,
    SAMPLE_INDEX,
    STATUS_OUTPUTS_DISABLED,
    STATUS_SENSOR_FAULT,
    STATUS_WATCHDOG,
    Command,
    Sample,
    command_from_array,
    command_into,
    sample_from_array,
    sample_into,
)
from rig.channels import TRUTH_CHANNELS, TRUTH_INDEX
from rig.control.position import PositionController, PositionParams
from rig.errors import BackendError, ConfigError
from rig.plant.params import plant_params
from rig.plant.physics import N_STATES, initial_state
from sim_backend.backend import SimBackend
from sim_backend.faults import FAULT_KINDS, KIND_CODES, NO_FAULT, Fault, fault_table
from sim_backend.io_node import (
    M_ENABLED,
    M_SETPOINT,
    initial_inputs,
    initial_memory,
    node_measure,
    node_params,
    node_step,
    position_loop,
)
from sim_backend.sensors import NOISE_WIDTH, dac_top, quantise_bipolar
from sim_backend.simulated_rig import SimulatedRig
from sim_backend.virtual_backends import virtual_rig_backend

# Every fault kind, overlapping, within two seconds; the node's watchdog set; commands that stop.
FAULTS = (
    Fault("sensor_dropout", 0.40, 0.05, channel="p1"),
    Fault("sensor_stuck", 0.42, 0.10, channel="p1"),
    Fault("noise_burst", 0.50, 0.20, channel="p2", value=5.0e5),
    Fault("noise_burst", 0.55, 0.10, channel="p2", value=2.0e5),
    Fault("sensor_stuck", 0.70, None, channel="velocity"),
    Fault("valve_jammed", 0.80, 0.10, value=0.3),
    Fault("bypass_stuck_closed", 0.90, 0.30),
    Fault("bypass_stuck_open", 1.00, 0.05),
    Fault("supply_loss", 1.20, 0.10),
    Fault("shutoff_stuck", 1.35, 0.10),
    Fault("comm_loss", 1.50, 0.02),
    Fault("sensor_dropout", 1.60, None, channel="supply_pressure"),
)
WATCHDOG_PERIODS = 4


def _commands(n: int) -> list[Command | None]:
    """Arming, a moving valve (with values past full scale and not finite), a moving drive setpoint,
    and two gaps in which no command arrives."""
    out: list[Command | None] = []
    for k in range(n):
        t = k * 1e-3
        if 0.30 <= t < 0.31 or 1.70 <= t < 1.702:
            out.append(None)
            continue
        valve = 0.02 * math.sin(2 * math.pi * 7.0 * t)
        valve = 1.5 if 0.2 <= t < 0.205 else math.nan if 0.21 <= t < 0.212 else valve
        out.append(Command(k, valve, 0.05 <= t < 1.9, 0.008 * math.sin(2 * math.pi * 2.0 * t)))
    return out


def _armed_at(k: int) -> bool:
    return 20 <= k < 1950


def _object_run(cfg, n, seed=3, faults=FAULTS):
    rig = SimulatedRig(cfg, seed=seed, faults=faults, watchdog_periods=WATCHDOG_PERIODS)
    samples = [rig.sample]
    truth = [rig.truth_row()]
    for k, c in enumerate(_commands(n)):
        rig.outputs_enabled = _armed_at(k)
        samples.append(rig.step(c))
        truth.append(rig.truth_row())
    return samples, np.array(truth)


def _array_run(cfg, n, seed=3, faults=FAULTS):
    rig = SimulatedRig(cfg, seed=seed, faults=faults, watchdog_periods=WATCHDOG_PERIODS)
    cmd = np.zeros(len(COMMAND_FIELDS))
    samples = np.empty((n + 1, len(SAMPLE_FIELDS)))
    truth = np.empty((n + 1, len(TRUTH_CHANNELS)))
    samples[0] = rig.sample_array
    rig.truth_into(truth[0])
    for k, c in enumerate(_commands(n)):
        rig.outputs_enabled = _armed_at(k)
        if c is not None:
            command_into(c, cmd)
        rig.step_array(cmd, c is not None)
        samples[k + 1] = rig.sample_array
        rig.truth_into(truth[k + 1])
    return samples, truth


def _as_rows(samples: list[Sample]) -> np.ndarray:
    return np.array([[float(getattr(s, f)) for f in SAMPLE_FIELDS] for s in samples])


def test_field_orders_are_the_dataclasses_own():
    assert SAMPLE_FIELDS == tuple(f.name for f in dataclasses.fields(Sample))
    assert COMMAND_FIELDS == tuple(f.name for f in dataclasses.fields(Command))


def test_fault_table_codes_follow_the_fault_kinds():
    assert list(KIND_CODES) == list(FAULT_KINDS)
    table = fault_table(FAULTS, rows=len(FAULTS) + 2)
    kinds = list(FAULT_KINDS)
    assert [kinds[int(k)] for k in table[: len(FAULTS), 0]] == [f.kind for f in FAULTS]
    assert np.all(table[len(FAULTS) :, 0] == NO_FAULT)
    with pytest.raises(ConfigError, match="do not fit"):
        fault_table(FAULTS, rows=2)


def test_array_path_and_object_path_agree_sample_by_sample(cfg):
    n = 2000
    objects, truth_o = _object_run(cfg, n)
    rows, truth_a = _array_run(cfg, n)
    rows_o = _as_rows(objects)
    # bit for bit, NaNs (dropouts) in the same places
    assert np.array_equal(rows_o, rows, equal_nan=True)
    assert np.array_equal(truth_o, truth_a)
    # and the run did exercise the node: dropouts, a watchdog, a comm loss, disabled outputs, a jam
    status = rows[:, SAMPLE_INDEX["status"]].astype(int)
    assert np.bitwise_or.reduce(status) == STATUS_WATCHDOG | STATUS_SENSOR_FAULT | STATUS_OUTPUTS_DISABLED
    seq = rows[:, SAMPLE_INDEX["seq"]]
    assert np.count_nonzero(np.diff(seq) == 0) >= 19  # the comm loss repeats the last sample
    assert np.any(np.isnan(rows[:, SAMPLE_INDEX["p1_Pa"]]))
    assert truth_a[850, TRUTH_INDEX["spool"]] == 0.3  # jammed from 0.80 s to 0.90 s


def test_a_seed_gives_the_same_run_and_another_seed_another(cfg):
    a, _ = _array_run(cfg, 600, seed=5)
    b, _ = _array_run(cfg, 600, seed=5)
    c, _ = _array_run(cfg, 600, seed=6)
    assert np.array_equal(a, b, equal_nan=True)
    p1 = SAMPLE_INDEX["p1_Pa"]
    assert not np.array_equal(a[:, p1], c[:, p1])


def test_noise_blocks_refill_with_the_seeds_next_draws(cfg):
    """Past the 4096-row block the twin keeps drawing from the same generator: a run through
    the refill equals a run whose noise is one long draw of that seed."""
    rig = SimulatedRig(cfg, seed=11)
    cmd = np.zeros(len(COMMAND_FIELDS))
    n = 4200
    seen = np.empty((n + 1, len(SAMPLE_FIELDS)))
    seen[0] = rig.sample_array
    for k in range(n):
        rig.step_array(cmd)
        seen[k + 1] = rig.sample_array
    # the same node stepped by hand over one long noise array
    p, q = plant_params(cfg), node_params(cfg)
    x, u, work, m = initial_state(p), initial_inputs(), np.empty((5, N_STATES)), initial_memory(q)
    noise = np.random.default_rng(11).standard_normal((n + 1, NOISE_WIDTH))
    faults = fault_table(())
    sample = np.zeros(len(SAMPLE_FIELDS))
    node_measure(x, q, m, faults, noise, sample)
    assert np.array_equal(sample, seen[0])
    for k in range(n):
        node_step(x, u, work, p, q, m, faults, noise, cmd, True, sample)
        assert np.array_equal(sample, seen[k + 1]), k


def test_an_exhausted_noise_block_is_refused_not_read_past(cfg):
    p, q = plant_params(cfg), node_params(cfg)
    x, u, work, m = initial_state(p), initial_inputs(), np.empty((5, N_STATES)), initial_memory(q)
    noise = np.zeros((1, NOISE_WIDTH))
    sample = np.zeros(len(SAMPLE_FIELDS))
    node_measure(x, q, m, fault_table(()), noise, sample)
    with pytest.raises(IndexError, match="noise block exhausted"):
        node_step(x, u, work, p, q, m, fault_table(()), noise, np.zeros(len(COMMAND_FIELDS)), True, sample)


def test_the_sim_backend_array_cycle_equals_its_object_cycle(cfg):
    a, b = SimBackend(cfg, seed=2, faults=FAULTS), SimBackend(cfg, seed=2, faults=FAULTS)
    for x in (a, b):
        x.open()
        x.arm()
    s, cmd, truth = np.zeros(len(SAMPLE_FIELDS)), np.zeros(len(COMMAND_FIELDS)), np.zeros(len(TRUTH_CHANNELS))
    for k in range(1800):
        c = Command(k, 0.01 * math.sin(k / 40), True, 0.005 * math.sin(k / 90))
        sample = a.read()
        a.write(c)
        b.read_into(s)
        command_into(c, cmd)
        b.write_array(cmd)
        assert np.array_equal(_as_rows([sample])[0], s, equal_nan=True), k
        assert b.truth_row_into(truth)
        assert np.array_equal(truth, a.truth_row()), k
    assert a.truth() == {ch.name: float(v) for ch, v in zip(TRUTH_CHANNELS, truth, strict=True)}
    b.close()
    with pytest.raises(BackendError, match="not open"):
        b.read_into(s)
    with pytest.raises(BackendError, match="not open"):
        b.write_array(cmd)


class _RecordingBackend(SimBackend):
    """A simulator subclass that changes write(): the array cycle must not bypass it."""

    def __init__(self, config) -> None:
        super().__init__(config)
        self.written: list[Command] = []

    def write(self, command: Command) -> None:
        self.written.append(command)
        super().write(command)


def test_a_subclass_that_changes_read_or_write_keeps_them_in_the_array_cycle(cfg):
    b = _RecordingBackend(cfg)
    b.open()
    cmd = np.array([3.0, 0.25, 1.0, 0.0])
    b.write_array(cmd)
    assert b.written == [Command(3, 0.25, True, 0.0)]
    s = np.zeros(len(SAMPLE_FIELDS))
    b.read_into(s)  # read() is SimBackend's own: the compiled copy, the same sample
    assert sample_from_array(s) == b.read()
    assert _RecordingBackend.read_into is SimBackend.read_into
    assert _RecordingBackend.write_array is not SimBackend.write_array


def test_the_default_array_methods_convert_through_read_and_write(cfg):
    """A backend with only read()/write() (the CAN driver on the virtual rig) runs the array cycle
    unchanged, and says it has no truth."""
    a, b = virtual_rig_backend(cfg, seed=4), virtual_rig_backend(cfg, seed=4)
    s, cmd = np.zeros(len(SAMPLE_FIELDS)), np.zeros(len(COMMAND_FIELDS))
    truth = np.full(len(TRUTH_CHANNELS), 7.0)
    try:
        for x in (a, b):
            x.open()
            x.arm()
        for k in range(60):
            c = Command(k, 0.0, True, 0.001 * k)
            sample = a.read()
            a.write(c)
            b.read_into(s)
            command_into(c, cmd)
            b.write_array(cmd)
            assert sample_from_array(s) == sample, k
        assert b.truth_row_into(truth) is False
        assert np.all(truth == 7.0)
    finally:
        a.close()
        b.close()


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@given(
    seq=st.integers(0, 2**53),
    t=finite,
    values=st.lists(st.floats(width=64), min_size=6, max_size=6),
    flags=st.tuples(st.booleans(), st.booleans()),
    status=st.integers(0, 7),
)
def test_sample_arrays_round_trip(seq, t, values, flags, status):
    sample = Sample(seq, t, *values, *flags, status)
    a = np.empty(len(SAMPLE_FIELDS))
    sample_into(sample, a)
    back = sample_from_array(a)
    assert _as_rows([back]).tobytes() == _as_rows([sample]).tobytes()
    assert type(back.seq) is int and type(back.solenoid_energised) is bool


@given(seq=st.integers(0, 2**53), valve=st.floats(width=64), energise=st.booleans(), setpoint=st.floats(width=64))
def test_command_arrays_round_trip(seq, valve, energise, setpoint):
    command = Command(seq, valve, energise, setpoint)
    a = np.empty(len(COMMAND_FIELDS))
    command_into(command, a)
    back = command_from_array(a)
    assert back.seq == seq and back.solenoid_energise is energise
    assert np.array_equal([back.valve_command, back.position_setpoint_m], [valve, setpoint], equal_nan=True)


def test_a_corrupt_command_array_is_refused_or_fails_safe():
    with pytest.raises(BackendError, match="seq = nan"):
        command_from_array(np.array([math.nan, 0.0, 1.0, 0.0]))
    assert command_from_array(np.array([1.0, 0.0, math.nan, 0.0])).solenoid_energise is False


@given(value=st.floats(-1.5, 1.5), bits=st.sampled_from([8, 12, 16]))
def test_the_dac_is_a_twos_complement_converter(value, bits):
    top = (1 << (bits - 1)) - 1
    clamped = max(-1.0, min(1.0, value))
    code = min(max(round(clamped * top), -top - 1), top)  # Python's round: halves to even
    got = quantise_bipolar(clamped, 1.0, dac_top(bits))
    assert got == code / top
    assert not (got == 0.0 and math.copysign(1.0, got) < 0.0)  # zero is the code 0, never -0


@given(
    steps=st.lists(
        st.tuples(st.floats(-0.02, 0.02), st.floats(-0.02, 0.02), st.floats(-25e6, 25e6)), min_size=1, max_size=30
    ),
)
def test_the_compiled_position_loop_is_the_drives_controller(cfg, steps):
    """The same law, including the flow-gain correction for the drive's load pressure on either side."""
    ref = PositionController(PositionParams.from_config(cfg))
    q, m = node_params(cfg), initial_memory(node_params(cfg))
    for setpoint, measured, load_Pa in steps:
        m[M_SETPOINT] = setpoint
        assert position_loop(q, m, measured, load_Pa) == pytest.approx(ref.step(setpoint, measured, load_Pa), rel=1e-12)


def test_a_stuck_sensor_holds_what_it_reported_last_then_lets_go(cfg):
    rig = SimulatedRig(cfg, faults=[Fault("sensor_stuck", 0.1, 0.05, channel="velocity")])
    readings = []
    for _ in range(200):
        readings.append(rig.step(Command(0, 0.0, False, 0.0)).velocity_m_s)
    before, during, after = readings[98], readings[99:149], readings[149:]  # sample k is at (k + 1) ms
    assert during == [before] * len(during)
    assert len(set(after)) > 10  # noise moves a live reading


def test_a_sensor_stuck_from_the_start_holds_the_first_reading(cfg):
    rig = SimulatedRig(cfg, faults=[Fault("sensor_stuck", 0.0, channel="p2")])
    first = rig.sample.p2_Pa
    for _ in range(50):
        rig.step(Command(0, 0.0, False, 0.0))
    assert rig.sample.p2_Pa == first and rig.sample.seq == 50


def test_a_steady_array_cycle_creates_no_python_objects(cfg):
    b = SimBackend(cfg, faults=[Fault("noise_burst", 100.0, channel="p1", value=1.0)])
    b.open()
    b.arm()
    s, cmd, truth = np.zeros(len(SAMPLE_FIELDS)), np.array([0.0, 0.0, 1.0, 0.0]), np.zeros(len(TRUTH_CHANNELS))

    def cycles(n: int) -> None:
        for k in range(n):
            b.read_into(s)
            cmd[0] = k
            b.write_array(cmd)
            b.truth_row_into(truth)

    cycles(5000)  # past a noise refill, every branch compiled and warm
    gc.collect()
    gc.disable()
    try:
        before = gc.get_count()[0]
        cycles(10_000)
        grown = gc.get_count()[0] - before
    finally:
        gc.enable()
    assert grown < 50, grown  # one object per period would be 10,000
    tracemalloc.start()
    try:
        cycles(100)
        before = tracemalloc.get_traced_memory()[0]
        cycles(10_000)
        grown_bytes = tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()
    assert grown_bytes < 4096, grown_bytes
    assert b.rig.seq == 25_100


@njit(parallel=True, cache=False)
def _advance_cases(x, u, work, p, q, m, faults, noise, cmd, fresh, sample):  # the module docstring's batch
    for c in prange(x.shape[0]):
        node_step(x[c], u[c], work[c], p[c], q[c], m[c], faults[c], noise[c], cmd[c], fresh[c], sample[c])


def test_the_step_runs_per_case_in_a_parallel_loop_and_each_case_is_its_own_rig(cfg):
    """The batched twin's shape: the cases' slices of stacked arrays, in prange; each agrees with a SimulatedRig."""
    seeds = (1, 2, 3)
    faults = ((Fault("noise_burst", 0.1, 0.1, channel="p1", value=1e5),), (), FAULTS[5:7])
    n, cases = 300, len(seeds)
    p = np.stack([plant_params(cfg)] * cases)
    q = np.stack([node_params(cfg)] * cases)
    x = np.stack([initial_state(p[0])] * cases)
    u = np.stack([initial_inputs()] * cases)
    work = np.zeros((cases, 5, N_STATES))
    m = np.stack([initial_memory(q[0])] * cases)
    table = np.stack([fault_table(f, rows=2) for f in faults])
    noise = np.stack([np.random.default_rng(s).standard_normal((n + 1, NOISE_WIDTH)) for s in seeds])
    sample, cmd, fresh = np.zeros((cases, len(SAMPLE_FIELDS))), np.zeros((cases, 4)), np.ones(cases, dtype=np.bool_)
    rigs = [SimulatedRig(cfg, seed=s, faults=f) for s, f in zip(seeds, faults, strict=True)]
    for c in range(cases):
        node_measure(x[c], q[c], m[c], table[c], noise[c], sample[c])
        m[c, M_ENABLED] = 1.0
        rigs[c].outputs_enabled = True
    for k in range(n):
        cmd[:, 1] = 0.01 * math.sin(k / 50)
        cmd[:, 2] = 1.0
        cmd[:, 3] = [0.004 * c * math.sin(k / 30) for c in range(cases)]
        _advance_cases(x, u, work, p, q, m, table, noise, cmd, fresh, sample)
        for c in range(cases):
            rigs[c].step_array(cmd[c].copy())
            assert np.array_equal(rigs[c].sample_array, sample[c], equal_nan=True), (k, c)
    assert not np.array_equal(sample[0], sample[1])
