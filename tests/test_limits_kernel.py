"""The compiled limit checker: the same firings, counts and values as a plain-Python statement of
the detectors, cycle by cycle; nothing made per cycle when nothing fires; the kernel callable alone."""

from __future__ import annotations

import gc
import math

import numpy as np
import pytest
from hypothesis import event, given, settings
from hypothesis import strategies as st
from limits_reference import ReferenceChecker

from rig.channels import CONTROL_CHANNELS, CONTROL_INDEX
from rig.config import load_config
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import NO_FIRINGS, DetectorSpec, LimitChecker

N = len(CONTROL_CHANNELS)
RATE = 1000.0
CHANNELS = ("force", "p1", "velocity", "seq", "period", "bypass_open", "force_command")
STATES = tuple(State)
LEVELS = (-2.0, -1.0, 0.0, 0.5, 1.0, 3.0)  # few values: equal ones make stuck and stale detectors count


@st.composite
def detectors(draw: st.DrawFn, name: str) -> DetectorSpec:
    kind = draw(st.sampled_from(["level", "validity", "stale", "tracking", "overrun", "status", "oscillation"]))
    kw: dict = {
        "persistence_cycles": draw(st.integers(1, 4)),
        "states": tuple(draw(st.sets(st.sampled_from([s.label for s in STATES]), max_size=3))),
    }
    thr = st.sampled_from(LEVELS)
    if kind == "level":
        kw["channel"] = draw(st.sampled_from(CHANNELS))
        choice = draw(st.sampled_from(["low", "high", "abs_max", "both"]))
        if choice in ("low", "both"):
            kw["low"] = draw(thr)
        if choice in ("high", "both"):
            kw["high"] = kw.get("low", -10.0) + draw(st.sampled_from([0.5, 1.0, 2.0]))
        if choice == "abs_max":
            kw["abs_max"] = abs(draw(thr)) + 0.25
    elif kind == "validity":
        kw["channel"] = draw(st.sampled_from(CHANNELS))
        if draw(st.booleans()):
            kw["low"], kw["high"] = -1.5, 1.5
        if draw(st.booleans()):
            kw["max_step"] = draw(st.sampled_from([0.5, 1.5, 2.5]))
        kw["stuck_cycles"] = draw(st.sampled_from([0, 2, 3]))
    elif kind == "tracking":
        kw["abs_max"] = draw(st.sampled_from([0.5, 1.5, 3.0]))
    elif kind == "overrun":
        kw["high"] = draw(st.sampled_from([0.5, 1.0]))
    elif kind == "status":
        kw["status_mask"] = draw(st.integers(1, 7))
    elif kind == "stale":
        if draw(st.booleans()):
            kw["channel"] = draw(st.sampled_from(CHANNELS))
    else:
        kw["abs_max"] = draw(st.sampled_from([0.3, 1.0, 2.0]))
        kw["band_low_Hz"] = draw(st.sampled_from([100.0, 240.0, 400.0]))  # settles in 40, 17, 10 cycles
        kw["band_factor"] = draw(st.sampled_from([0.0, 5.0, 20.0]))
        kw["window_s"] = draw(st.sampled_from([0.002, 0.004, 0.009]))
        kw["window_sections"] = draw(st.integers(1, 3))
        if draw(st.booleans()):
            kw["channel"] = draw(st.sampled_from(("force", "p1")))
    return DetectorSpec(name, draw(st.sampled_from(["indicate", "hold", "stop", "trip"])), kind=kind, **kw)


@st.composite
def cycles(draw: st.DrawFn) -> list[tuple[np.ndarray, State, int, float | None]]:
    out = []
    level = st.one_of(st.sampled_from(LEVELS), st.floats(-3.0, 3.0))
    for _ in range(draw(st.integers(1, 150))):
        r = np.zeros(N)
        for ch in CHANNELS:
            r[CONTROL_INDEX[ch]] = draw(level)
        if draw(st.integers(0, 40)) == 0:  # now and then a sensor reads not-a-number
            r[CONTROL_INDEX[draw(st.sampled_from(CHANNELS))]] = math.nan
        state = draw(st.sampled_from(STATES))
        status = draw(st.integers(0, 7))
        f = draw(st.one_of(st.none(), st.sampled_from([0.0, 2.0, 10.0, 60.0])))  # a segment starts
        out.append((r, state, status, f))
    return out


@settings(max_examples=300, deadline=None)
@given(
    specs=st.lists(st.integers(0, 1_000), min_size=1, max_size=5).flatmap(
        lambda ids: st.tuples(*[detectors(f"d{i}") for i in range(len(ids))])
    ),
    run=cycles(),
    reset_at=st.integers(0, 100),
)
def test_the_kernel_agrees_with_the_reference_cycle_by_cycle(specs, run, reset_at):
    chk = LimitChecker(specs, rate_Hz=RATE)
    ref = ReferenceChecker(specs, rate_Hz=RATE)
    for k, (r, state, status, f) in enumerate(run):
        if k == reset_at:
            chk.reset()
            ref.reset()
        if f is not None:
            chk.set_test_frequency(f)
            ref.set_test_frequency(f)
        got = chk.check(r, state, status)
        want = ref.check(r, state, status)
        assert [x.name for x in got] == want, k
        assert chk.pending_cycles().tolist() == ref.counts(), k
        np.testing.assert_allclose(chk.last_values(), ref.values(), rtol=1e-9, atol=1e-12, equal_nan=True)
        values = dict(zip([d.name for d in specs], ref.values(), strict=True))
        for x in got:  # a firing quotes the value it fired on (a status detector: the status bits)
            quoted = float(status) if x.kind == "status" else values[x.name]
            assert x.value == pytest.approx(quoted, rel=1e-9, abs=1e-12, nan_ok=True)
            event(f"a {x.kind} detector fired")


@pytest.mark.parametrize("seed", range(4))
def test_long_runs_of_an_oscillation_detector_agree(seed):
    """2 s of a force error with bursts of a 78 Hz tone, tone-free stretches, NaNs and segment
    starts: the detector fires and clears many times, the kernel and the reference alike."""
    rng = np.random.default_rng(seed)
    spec = DetectorSpec(
        "osc", "stop", kind="oscillation", abs_max=150.0, window_s=0.05, window_sections=int(rng.integers(1, 5))
    )
    chk, ref = LimitChecker([spec], rate_Hz=RATE), ReferenceChecker([spec], rate_Hz=RATE)
    t = np.arange(2000) / RATE
    burst = (np.sin(2 * np.pi * 1.5 * t + rng.uniform(0, 6)) > 0.0) * 400.0
    e = burst * np.sin(2 * np.pi * 78.0 * t) + rng.normal(0.0, 30.0, t.size) + 3000.0 * np.sin(2 * np.pi * t)
    e[rng.integers(0, t.size, 3)] = math.nan
    fired = 0
    for k, x in enumerate(e):
        if k % 500 == 250:
            f = float(rng.choice([0.0, 2.0, 10.0]))
            chk.set_test_frequency(f)
            ref.set_test_frequency(f)
        r = np.zeros(N)
        r[CONTROL_INDEX["force_command"]] = x
        got = [f.name for f in chk.check(r, State.RUNNING)]
        assert got == ref.check(r, State.RUNNING), k
        assert chk.last_values()[0] == pytest.approx(ref.values()[0], rel=1e-9, abs=1e-9)
        fired += len(got)
    assert fired >= 2


def quiet_checker() -> tuple[LimitChecker, np.ndarray]:
    """The demonstrator's detectors, run until nothing more fires on a steady row."""
    chk = LimitChecker.from_config(load_config())
    r = np.zeros(N)
    for k in range(1000):
        r[CONTROL_INDEX["seq"]] = k
        chk.check(r, State.READY)
    assert chk.check(r, State.READY) is NO_FIRINGS
    return chk, r


def test_a_steady_check_code_makes_no_objects():
    """10,000 cycles with nothing firing: no gc-tracked object made (a compiled cycle can call it)."""
    chk, r = quiet_checker()
    seq = CONTROL_INDEX["seq"]
    for _ in range(100):  # warm: the dispatcher's first calls
        chk.check_code(r, State.READY.code, 0)
    gc.collect()
    gc.disable()
    try:
        before = gc.get_count()
        for _ in range(10_000):
            n = chk.check_code(r, 1, 0)
        after = gc.get_count()
    finally:
        gc.enable()
    assert n == 0
    assert after[0] - before[0] < 5, (before, after)
    r[seq] = -1.0  # and the kernel still sees the row: a stale sequence number stays quiet, a step fires
    assert chk.check_code(r, State.READY.code, 0) == 0


def test_check_returns_the_shared_empty_list_and_it_cannot_be_changed():
    chk, r = quiet_checker()
    out = chk.check(r, State.READY)
    assert out == [] and out is NO_FIRINGS and chk.check(r, State.READY) is out
    with pytest.raises(TypeError, match="cannot be changed"):
        out.append(1)


def test_the_kernel_can_be_called_with_its_arrays():
    chk = LimitChecker([DetectorSpec("f", "trip", channel="force", abs_max=100.0, persistence_cycles=2)])
    r = np.zeros(N)
    r[CONTROL_INDEX["force"]] = 150.0
    assert chk.kernel(r, State.RUNNING.code, 0, *chk.arrays) == 0
    assert chk.kernel(r, State.RUNNING.code, 0, *chk.arrays) == 1 and chk.fired[0] == 0
    assert chk.pending_cycles().tolist() == [2]
    assert chk.check_code(r, State.RUNNING.code, 0) == 0  # fires once, as check() does
