"""The supervisor's oscillation limit on the twin: silent through the paper's whole campaign, and a
stop within its window, named in the events, when too high a gain drives the force loop unstable."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from rig.channels import CONTROL_INDEX
from rig.config import RigConfig, load_config
from rig.procedure.loader import load
from rig.procedure.segments import Hold, Ramp, SineDisturbance, Sweep
from rig.stream import Event, SampleBlock
from rig.supervisor import Supervisor
from rig.supervisor.lifecycle import State
from rig.supervisor.limits import DetectorSpec, LimitChecker, limits_config
from sim_backend.backend import SimBackend

C = CONTROL_INDEX
CFG = load_config()
CAMPAIGN = load("procedures/paper/campaign.toml", CFG)
(SPEC,) = [d for d in limits_config(CFG).detector if d.kind == "oscillation"]


def run(config: RigConfig, segments) -> tuple[object, np.ndarray, list[Event]]:
    sup = Supervisor(config, SimBackend(config))
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    result = sup.run(list(segments))
    items = sub.get_all()
    rows = np.vstack([i.rows for i in items if isinstance(i, SampleBlock)])
    return result, rows, [i for i in items if isinstance(i, Event)]


def replayed_rms(rows: np.ndarray, events: list[Event], spec: DetectorSpec = SPEC) -> np.ndarray:
    """The detector's windowed rms on every recorded cycle: the same rows through a checker of that
    detector alone, told the segment frequencies where the supervisor told its own."""
    chk = LimitChecker([spec], rate_Hz=CFG.control.rate_Hz)
    starts = {e.time_s: e.data["max_frequency_Hz"] for e in events if e.kind == "segment"}
    ends = {e.time_s for e in events if e.kind == "run_end"}
    out = np.zeros(rows.shape[0])
    for k, r in enumerate(rows):
        t = r[C["time"]]
        if t in starts:
            chk.set_test_frequency(starts[t])
        state = State.from_code(int(r[C["state"]]))
        chk.check(r, state, 0)
        if state.label in spec.states:  # where it is checked
            out[k] = chk.last_values()[0]
        if t in ends:
            chk.set_test_frequency(0.0)
    return out


TESTS = {t.name: t for t in CAMPAIGN.tests}
SWEPT_60 = [
    Hold(duration_s=0.5, name="before"),
    Sweep(
        start_frequency_Hz=1.0,
        stop_frequency_Hz=60.0,
        amplitude_N=5000.0,
        mean_N=0.0,
        mode="swept",
        duration_s=10.0,
        name="swept sine 1-60 Hz",
    ),
    Hold(duration_s=0.5, name="after"),
]


@pytest.mark.parametrize("name", [*TESTS, "swept sine to 60 Hz"])
def test_the_paper_campaign_never_sets_it_off(name: str) -> None:
    """Each test of procedures/paper/campaign.toml as it is (about a second each on the twin), and
    the swept sine to 60 Hz: completed, the detector silent, its rms well below the threshold."""
    segments = SWEPT_60 if name not in TESTS else TESTS[name].procedure.segments
    result, rows, events = run(CFG, segments)
    assert result.status == "completed", result.reason
    assert not [e for e in events if e.kind == "limit" and e.data.get("limit") == SPEC.name]
    rms = replayed_rms(rows, events)
    print(f"{name}: largest least-section rms above the band over {SPEC.window_s:g} s: {rms.max():.0f} N")
    assert rms.max() < SPEC.abs_max / 2.0  # a margin, not a near miss


def unstable(config: RigConfig, factor: float) -> RigConfig:
    """A multiple of the designed proportional gain: from about four times, the force loop
    oscillates and grows at once (three times still completes on the twin)."""
    return config.replace(control={"proportional_gain_1_N": factor * config.control.proportional_gain_1_N})


def test_an_unstable_gain_is_stopped_within_the_window_and_named() -> None:
    result, rows, events = run(unstable(CFG, 4.0), [Ramp(force_N=5000.0, duration_s=0.3), Hold(duration_s=3.0)])
    assert result.status == "stopped" and SPEC.name in result.reason
    (fired,) = [e for e in events if e.kind == "limit" and e.data["limit"] == SPEC.name]
    assert fired.data["kind"] == "oscillation" and fired.data["action"] == "stop"
    assert fired.data["value"] > SPEC.abs_max and fired.data["threshold"] == SPEC.abs_max
    assert 40.0 <= fired.data["frequency_Hz"] <= 200.0
    stop = [e for e in events if e.kind == "state" and e.data.get("limit") == SPEC.name]
    assert stop and stop[0].data["to"] == "stopping"
    # onset: the causal high-passed error first swings beyond the amplitude whose rms is the threshold
    t, e = rows[:, C["time"]], rows[:, C["force_command"]] - rows[:, C["force"]]
    sos = signal.butter(4, SPEC.band_low_Hz, "highpass", fs=CFG.control.rate_Hz, output="sos")
    y = signal.sosfilt(sos, e, zi=signal.sosfilt_zi(sos) * e[0])[0]
    onset = t[int(np.argmax(np.abs(y) > math.sqrt(2.0) * SPEC.abs_max))]
    print(f"oscillation from {onset:.3f} s, {SPEC.name} fired at {fired.time_s:.3f} s")
    assert onset <= fired.time_s <= onset + SPEC.window_s
    # without the detector, nothing else would have stopped it this soon
    others = [e for e in events if e.kind == "limit" and e.data["limit"] != SPEC.name and e.time_s <= fired.time_s]
    assert not others


def test_a_violent_oscillation_is_stopped_first_and_the_stop_escalates_to_the_safe_state() -> None:
    """At five times the gain the ramp-down of a stop cannot calm the loop: the detector still
    acts first, and what the pressures do on the way down trips the rig into the safe state."""
    result, rows, events = run(unstable(CFG, 5.0), [Ramp(force_N=5000.0, duration_s=0.3), Hold(duration_s=3.0)])
    limits = [e for e in events if e.kind == "limit"]
    assert limits and limits[0].data["limit"] == SPEC.name and limits[0].data["action"] == "stop"
    assert result.status in ("stopped", "tripped")
    moves = [e.data["to"] for e in events if e.kind == "state" and e.time_s >= limits[0].time_s]
    assert moves[0] == "stopping"
    if result.status == "tripped":
        assert "tripped" in moves and all(e.data["action"] == "trip" for e in limits[1:])
    last = rows[-1]
    assert last[C["force_command"]] == 0.0 and last[C["solenoid"]] == 0.0


def test_the_issue_case_50_kN_1_Hz_without_compensation_no_longer_oscillates() -> None:
    """50 kN, +/-12.5 mm, 1 Hz, compensation off: once a 78 Hz limit cycle the detector had to
    stop; with X and Y read from the metering direction the loop keeps its margin there, so the
    run completes and the detector's rms stays far below its threshold."""
    segs = [
        Ramp(force_N=50000.0, duration_s=2.0),
        Hold(duration_s=1.0),
        SineDisturbance(amplitude_m=0.0125, frequency_Hz=1.0, cycles=6, taper_cycles=1.0, speed_compensation=False),
    ]
    result, rows, events = run(CFG, segs)
    assert result.status == "completed", result.reason
    assert not [e for e in events if e.kind == "limit" and e.data.get("limit") == SPEC.name]
    rms = replayed_rms(rows, events)
    print(f"50 kN, 1 Hz, no compensation: largest rms above the band {rms.max():.0f} N")
    assert rms.max() < SPEC.abs_max / 2.0
