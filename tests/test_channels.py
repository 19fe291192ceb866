"""The sensor channel list is written once (rig.channels.SENSOR_CHANNELS); the Sample's fields, the
simulated node and the fault table follow it."""

from __future__ import annotations

from rig.backend import SAMPLE_FIELDS, SAMPLE_INDEX
from rig.channels import CONTROL_INDEX, SENSOR_CHANNELS
from sim_backend import faults, sensors


def test_sensor_channels_are_recorded_channels_and_consecutive_sample_fields_in_order():
    assert set(SENSOR_CHANNELS) <= set(CONTROL_INDEX)
    first = SAMPLE_INDEX["p1_Pa"]
    fields = SAMPLE_FIELDS[first : first + len(SENSOR_CHANNELS)]
    assert [_without_unit(f) for f in fields] == list(SENSOR_CHANNELS)


def _without_unit(field: str) -> str:
    """A Sample field's channel name: p1_Pa -> p1, velocity_m_s -> velocity."""
    unit = next(u for u in ("_m_s", "_Pa", "_m") if field.endswith(u))
    return field[: -len(unit)]


def test_the_simulator_uses_the_one_list():
    assert sensors.N_MEASURED == len(SENSOR_CHANNELS)
    assert faults.SENSOR_CHANNELS is SENSOR_CHANNELS
    table = faults.fault_table([faults.Fault("sensor_stuck", 0.0, channel="velocity")])
    assert table[0, faults.F_CHANNEL] == SENSOR_CHANNELS.index("velocity")
