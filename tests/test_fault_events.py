"""An injected fault is named in an event when it starts, and a trip's log runs on to the safe state."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rig.config import load_config
from rig.logs import open_log
from rig.procedure import Envelope, check, load
from rig.session.engine import RunEngine
from rig.session.jobs import jobs_for
from rig.session.status import RunStatus
from rig.supervisor import Supervisor
from sim_backend.backend import SimBackend
from sim_backend.faults import Fault

PROCEDURE = '[procedure]\nname = "f"\n[[segment]]\nkind = "ramp"\nforce_N = 20000\nduration_s = 0.5\n'
PROCEDURE += '[[segment]]\nkind = "hold"\nduration_s = 30\n'


def _run(tmp: Path, faults=(), inject: Fault | None = None) -> Path:
    proc = tmp / "f.toml"
    proc.write_text(PROCEDURE)
    config = load_config()
    target = load(proc, config)
    env = Envelope.from_config(config)
    jobs = jobs_for(target, check(target, config, env))
    sup = Supervisor(config, SimBackend(config, faults=faults))
    try:
        if inject is not None:
            sup.inject(inject)
        (tmp / "out").mkdir()
        engine = RunEngine(sup, config, out_dir=tmp / "out", backend_name="sim", envelope=env)
        result = engine.run_test(jobs[0])
    finally:
        sup.close()
    assert result.status is RunStatus.TRIPPED
    return tmp / "out" / "f.h5"


def test_a_fault_is_named_when_it_starts_and_the_log_shows_the_way_to_the_safe_state(tmp_path):
    config = load_config()
    log_path = _run(tmp_path, inject=Fault("sensor_dropout", start_s=1.5, channel="p1"))
    with open_log(log_path) as log:
        events = list(log.events)
        faults = [e for e in events if e.kind == "fault"]
        assert len(faults) == 1 and "sensor_dropout on p1" in faults[0].message
        assert faults[0].data["fault"] == "sensor_dropout" and faults[0].data["channel"] == "p1"
        trip = next(e for e in events if e.kind == "state" and e.data.get("to") == "tripped")
        assert faults[0].time_s <= trip.time_s <= faults[0].time_s + 0.01  # named first, in the cycle it began
        t = log.channels["time"].values
        supply = log.channels["supply_pressure"].values
        bypass = log.channels["bypass_open"].values
        tail = t >= trip.time_s
        # the log goes on for the configured tail after the trip, through the depressurisation
        assert t[-1] - trip.time_s >= config.supervisor.trip_tail_s - 0.01
        assert supply[tail][0] > config.supervisor.safe_supply_pressure_Pa
        assert supply[-1] < config.supervisor.safe_supply_pressure_Pa and bypass[-1] == 1.0
        assert np.all(np.isfinite(t))


def test_a_fault_given_with_the_backend_is_named_when_it_starts(tmp_path):
    log_path = _run(tmp_path, faults=[Fault("valve_jammed", start_s=1.0, value=0.6, duration_s=5.0)])
    with open_log(log_path) as log:
        faults = [e for e in log.events if e.kind == "fault"]
        assert len(faults) == 1
        assert faults[0].message.startswith("fault injected: valve_jammed, value 0.6 for 5 s")
