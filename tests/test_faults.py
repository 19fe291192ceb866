"""Every fault the simulator can inject: caught by a named limit, and the rig ends in the safe state.

For each fault the run must trip; the limit that caught it is named in the trip's state event
and in its own 'limit' event (value, threshold); force command, valve command and shutoff
solenoid are off within two cycles of that detection and stay off; after a further 0.5 s the
simulated hydraulics are depressurised with the bypass open wherever physics allows it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from rig.channels import CONTROL_INDEX, TRUTH_INDEX
from rig.config import RigConfig, load_config
from rig.procedure.segments import Ramp, SineDisturbance
from rig.stream import SampleBlock
from rig.supervisor import Supervisor
from rig.supervisor.lifecycle import State
from sim_backend.backend import SimBackend
from sim_backend.faults import FAULT_KINDS, SENSOR_CHANNELS, Fault

C = CONTROL_INDEX
T_FAULT = 1.5  # simulator seconds: armed at ~0.26 s, the disturbance runs from ~0.76 s


@dataclass(frozen=True)
class Case:
    id: str
    fault: Fault
    caught_by: frozenset[str]
    depressurised: bool = True  # physics lets the supply pressure fall once de-energised
    bypass_opens: bool = True
    backend: dict = field(default_factory=dict)


def _cases() -> list[Case]:
    out = []
    for ch in SENSOR_CHANNELS:
        name = "supply" if ch == "supply_pressure" else ch
        out.append(Case(f"dropout-{ch}", Fault("sensor_dropout", T_FAULT, channel=ch), frozenset({f"{name}_validity"})))
        out.append(Case(f"stuck-{ch}", Fault("sensor_stuck", T_FAULT, channel=ch), frozenset({f"{name}_stuck"})))
    noise = {"p1": 1.0e6, "p2": 1.0e6, "velocity": 0.3, "position": 2.0e-3, "supply_pressure": 1.0e6}
    for ch, std in noise.items():
        name = "supply" if ch == "supply_pressure" else ch
        out.append(
            Case(
                f"noise-{ch}",
                Fault("noise_burst", T_FAULT, 0.5, channel=ch, value=std),
                frozenset({f"{name}_validity"}),
            )
        )
    force = frozenset({"force_trip", "dp_trip", "tracking_trip"})
    out += [
        Case("valve-jammed-open", Fault("valve_jammed", T_FAULT, value=1.0), force),
        Case("valve-jammed-open-negative", Fault("valve_jammed", T_FAULT, value=-1.0), force),
        Case("valve-jammed-null", Fault("valve_jammed", T_FAULT, value=0.0), force),
        # a bypass that fails to open shows when the rig is de-energised at the end of the run
        Case(
            "bypass-stuck-closed", Fault("bypass_stuck_closed", 0.0), frozenset({"bypass_response"}), bypass_opens=False
        ),
        Case("bypass-stuck-open-running", Fault("bypass_stuck_open", T_FAULT), frozenset({"bypass_open_armed"})),
        Case("bypass-stuck-open-arming", Fault("bypass_stuck_open", 0.0), frozenset({"arm_timeout"})),
        Case("supply-loss-running", Fault("supply_loss", T_FAULT), frozenset({"supply_low"})),
        Case("supply-loss-arming", Fault("supply_loss", 0.0), frozenset({"arm_timeout"})),
        # a shutoff valve that does not respond: stuck open shows at the end, stuck shut when arming
        Case(
            "shutoff-stuck-open",
            Fault("shutoff_stuck", T_FAULT),
            frozenset({"shutoff_response"}),
            depressurised=False,
            bypass_opens=False,
        ),
        Case("shutoff-stuck-shut", Fault("shutoff_stuck", 0.0), frozenset({"arm_timeout"})),
        # no fresh samples and no commands: the supervisor trips on stale data; the rig itself
        # only de-energises if its I/O node has a watchdog (the demonstrator's CAN node: 5 ms)
        Case(
            "comm-loss", Fault("comm_loss", T_FAULT), frozenset({"stale_data"}), depressurised=False, bypass_opens=False
        ),
        Case(
            "comm-loss-node-watchdog",
            Fault("comm_loss", T_FAULT),
            frozenset({"stale_data"}),
            backend={"watchdog_periods": 5},
        ),
    ]
    return out


CASES = _cases()


def test_every_fault_kind_has_a_case():
    assert {c.fault.kind for c in CASES} == set(FAULT_KINDS)
    assert {c.fault.channel for c in CASES if c.fault.kind == "sensor_dropout"} == set(SENSOR_CHANNELS)


@pytest.fixture(scope="module")
def config() -> RigConfig:
    return load_config()


def procedure() -> list:
    return [
        Ramp(force_N=20_000.0, duration_s=0.5),
        SineDisturbance(amplitude_m=0.0125, frequency_Hz=1.0, cycles=3.0),
        Ramp(force_N=0.0, duration_s=0.5),
    ]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.id)
def test_fault_is_caught_and_the_rig_ends_safe(config, case):
    backend = SimBackend(config, faults=[case.fault], **case.backend)
    sup = Supervisor(config, backend)
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    result = sup.run(procedure(), max_cycles=20_000)
    sup.step(500)  # half a second more in the tripped state
    sup.flush()
    items = sub.get_all()
    rows = np.vstack([i.rows for i in items if isinstance(i, SampleBlock)])
    truth = np.vstack([i.truth for i in items if isinstance(i, SampleBlock)])
    events = [i for i in items if not isinstance(i, SampleBlock)]

    # it tripped, and the event names the limit that caught it
    assert result.status == "tripped", result.reason
    assert sup.state is State.TRIPPED
    trips = [e for e in events if e.kind == "state" and e.data["to"] == "tripped"]
    assert len(trips) == 1
    limit = trips[0].data["limit"]
    assert limit in case.caught_by, trips[0].message
    assert limit in trips[0].message and result.reason.startswith(limit)
    caught = [e for e in events if e.kind == "limit" and e.data["limit"] == limit][0]
    assert caught.time_s == trips[0].time_s
    assert np.isfinite(caught.data["threshold"]) or caught.data["kind"] == "validity"
    assert "value" in caught.data and caught.data["action"] == "trip"
    run_end = [e for e in events if e.kind == "run_end"]
    assert len(run_end) == 1 and run_end[0].data["status"] == "tripped"

    # force command, valve command and solenoid off within two cycles of the detection, and after
    k = int(np.flatnonzero(np.isclose(rows[:, C["time"]], caught.time_s))[0])
    off = (rows[:, C["force_command"]] == 0) & (rows[:, C["valve_command"]] == 0) & (rows[:, C["solenoid"]] == 0)
    first_off = k + int(np.argmax(off[k:]))
    assert first_off - k <= 2
    assert np.all(off[first_off:])
    assert np.all(rows[first_off:, C["state"]] == State.TRIPPED.code)
    # the fault was not caught before it began
    assert caught.time_s >= case.fault.start_s - 1e-9

    # safe state at the end, physically where the fault allows it
    end = truth[-1]
    if case.depressurised:
        assert end[TRUTH_INDEX["supply_pressure"]] < 2.0e6
    if case.bypass_opens:
        assert end[TRUTH_INDEX["bypass_opening"]] > 0.5
    assert abs(end[TRUTH_INDEX["force"]]) < 20_000.0 or not case.bypass_opens


def test_a_fault_free_run_of_the_same_procedure_completes(config):
    """The detectors above do not fire on the procedure itself."""
    sup = Supervisor(config, SimBackend(config))
    sub = sup.stream.subscribe("test", maxsize=1_000_000)
    result = sup.run(procedure())
    assert result.status == "completed"
    limits = [i for i in sub.get_all() if not isinstance(i, SampleBlock) and i.kind == "limit"]
    assert [e.data["action"] for e in limits if e.data["action"] != "indicate"] == []
