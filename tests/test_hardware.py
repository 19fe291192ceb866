"""Checks on the real rig's I/O node, for commissioning: skipped unless RIG_HARDWARE=1.

Read-only: nothing here arms the rig. One test commands the shutoff solenoid while disarmed, with the
servovalve at null, to see the node's disabled outputs refuse it. Set, besides RIG_HARDWARE=1:

  RIG_HARDWARE_BACKEND   can (default) or serial
  RIG_HARDWARE_CONFIG    the rig's configuration overlay (default: the paper's demonstrator)
  RIG_CAN_INTERFACE      python-can interface, e.g. socketcan (default: [can] interface)
  RIG_CAN_CHANNEL        its channel, e.g. can0 (default: [can] channel)
  RIG_SERIAL_URL         serial port or pyserial URL (default: [serial] url)

e.g. ``RIG_HARDWARE=1 RIG_CAN_CHANNEL=can0 RIG_HARDWARE_CONFIG=lab.toml pytest -m hardware`` (docs/hardware.md).
The node must run in the mode the configuration says ([can] / [serial] lockstep; real time on a rig).
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterator

import pytest

from rig.backend import STATUS_OUTPUTS_DISABLED, Backend, Command, Sample, make_backend
from rig.config import RigConfig, load_config

pytestmark = [
    pytest.mark.hardware,
    pytest.mark.skipif(os.environ.get("RIG_HARDWARE") != "1", reason="needs the rig's I/O node: set RIG_HARDWARE=1"),
]

READS = 500  # half a second of samples at 1 kHz


@pytest.fixture(scope="module")
def hw_config() -> RigConfig:
    overlay = os.environ.get("RIG_HARDWARE_CONFIG")
    return load_config(overlay) if overlay else load_config()


def _options() -> tuple[str, dict[str, str]]:
    name = os.environ.get("RIG_HARDWARE_BACKEND", "can")
    env = {"can": {"interface": "RIG_CAN_INTERFACE", "channel": "RIG_CAN_CHANNEL"}, "serial": {"url": "RIG_SERIAL_URL"}}
    if name not in env:
        raise pytest.UsageError(f"RIG_HARDWARE_BACKEND = {name!r}: expected can or serial")
    return name, {key: os.environ[var] for key, var in env[name].items() if os.environ.get(var)}


@pytest.fixture
def node(hw_config: RigConfig) -> Iterator[Backend]:
    """The backend, open: the node's heartbeat came, in the configured mode. Closed (disarmed) after."""
    name, options = _options()
    backend = make_backend(name, hw_config, **options)
    backend.open()
    try:
        yield backend
    finally:
        backend.close()


def _samples(backend: Backend, n: int, command: Command | None = None) -> list[Sample]:
    out = []
    for k in range(n):
        out.append(backend.read())
        backend.write(command or Command(seq=k, valve_command=0.0, solenoid_energise=False, position_setpoint_m=0.0))
    return out


def test_the_link_opens_and_is_healthy(node: Backend) -> None:
    _samples(node, 50)
    h = node.health()
    assert h.ok, h.message
    assert h.frames_rx > 0 and h.frames_tx >= 50
    assert not node.has_truth  # real measurements only


def test_samples_arrive_and_their_sequence_moves_forward(node: Backend) -> None:
    seqs = [s.seq for s in _samples(node, READS)]
    assert all(b >= a for a, b in zip(seqs, seqs[1:], strict=False)), "sequence went backwards"
    assert seqs[-1] > seqs[0], "no fresh sample in half a second"


def test_measurements_are_finite_and_inside_the_transducers_ranges(node: Backend, hw_config: RigConfig) -> None:
    s = hw_config.sensors
    for sample in _samples(node, READS):
        assert all(math.isfinite(v) for v in (sample.p1_Pa, sample.p2_Pa, sample.velocity_m_s, sample.position_m))
        for p in (sample.p1_Pa, sample.p2_Pa, sample.supply_pressure_Pa):
            assert s.pressure_min_Pa <= p <= s.pressure_max_Pa, sample
        assert abs(sample.velocity_m_s) <= s.velocity_max_m_s, sample
        assert abs(sample.position_m) <= s.position_max_m, sample


def test_a_disarmed_node_keeps_the_solenoid_off_whatever_is_commanded(node: Backend) -> None:
    """The node's outputs are disabled until armed: it must not energise the shutoff valve."""
    asked = Command(seq=0, valve_command=0.0, solenoid_energise=True, position_setpoint_m=0.0)
    samples = _samples(node, READS, asked)
    assert all(s.status & STATUS_OUTPUTS_DISABLED for s in samples[10:])
    assert not any(s.solenoid_energised for s in samples)


def test_a_socketcan_interface_runs_at_the_configured_bit_rate(hw_config: RigConfig) -> None:
    from drivers.can_backend import bitrate_verdict, socketcan_bitrate
    from drivers.settings import can_settings

    name, options = _options()
    c = can_settings(hw_config)
    interface, channel = options.get("interface", c.interface), options.get("channel", c.channel)
    if name != "can" or interface != "socketcan":
        pytest.skip(f"not a SocketCAN interface ({name}, {interface})")
    note = bitrate_verdict(interface, channel, c.bitrate_bit_s, socketcan_bitrate(channel))  # raises if not
    assert "as configured" in note or "virtual SocketCAN" in note, note
