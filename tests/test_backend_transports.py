"""One backend test suite over every transport, as python-can's back-to-back tests do.

Transports: the in-process simulator; CAN on python-can's virtual bus to the in-process virtual
rig; CAN through an SLCAN adapter emulation on a pseudo-terminal to ``rig sim serve`` in another
process; the serial protocol on a pseudo-terminal. All run in lockstep, so they are as
repeatable as the in-process simulator, and the suite compares them with it.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from drivers.can_backend import CanBackend
from drivers.can_codec import Frame, RigCodec
from drivers.serial_backend import SerialBackend
from rig.backend import STATUS_OUTPUTS_DISABLED, STATUS_SENSOR_FAULT, STATUS_WATCHDOG, Backend, Command
from rig.config import load_config
from rig.errors import BackendError, TransportError
from sim_backend.backend import SimBackend
from sim_backend.faults import Fault
from sim_backend.virtual_backends import virtual_rig_backend, virtual_serial_backend

ROOT = Path(__file__).resolve().parents[1]
BASE = load_config()


def _with_timeouts(sync_timeout_s: float):
    # Generous: the suite must not depend on how loaded the machine is (a late answer to a SYNC
    # would shift the comparison with the in-process run).
    return BASE.replace(
        can={"sync_timeout_s": sync_timeout_s, "open_timeout_s": 5.0},
        serial={"sync_timeout_s": sync_timeout_s, "open_timeout_s": 5.0},
    )


CFG = _with_timeouts(2.0)
SHORT = _with_timeouts(0.05)
TRANSPORTS = ("sim", "can-virtual", "can-slcan", "serial-pty")


class _Server:
    """``rig sim serve`` in a subprocess; its ports as printed."""

    def __init__(self) -> None:
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rig.cli", "sim", "serve", "--lockstep"],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.ports: dict[str, str] = {}
        for _ in range(3):
            line = self.proc.stdout.readline()
            key, _, rest = line.partition(":")
            if key in ("can", "serial"):
                self.ports[key] = rest.split()[0]
        if "can" not in self.ports:
            self.stop()
            raise RuntimeError(f"rig sim serve did not start: {self.proc.stderr.read()}")

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


@pytest.fixture(params=TRANSPORTS)
def make(request):
    """make(faults=(), seed=None) -> an unopened backend over this transport."""
    servers: list[_Server] = []
    transport = request.param

    def factory(faults: tuple[Fault, ...] = (), seed: int | None = None, cfg=CFG) -> Backend:
        if transport == "sim":
            return SimBackend(cfg, seed=seed, faults=faults)
        if transport == "can-virtual":
            return virtual_rig_backend(cfg, seed=seed, faults=faults)
        if transport == "serial-pty":
            return virtual_serial_backend(cfg, seed=seed, faults=faults)
        if faults or seed is not None:
            pytest.skip("faults and seeds cannot be given to a rig in another process")
        server = _Server()
        servers.append(server)
        return CanBackend(cfg, interface="slcan", channel=server.ports["can"], lockstep=True)

    factory.transport = transport
    yield factory
    for s in servers:
        s.stop()


def _cycle(b: Backend, k: int, valve: float = 0.0, solenoid: bool = True, x_m: float = 0.0):
    s = b.read()
    b.write(Command(seq=k, valve_command=valve, solenoid_energise=solenoid, position_setpoint_m=x_m))
    return s


# -- the suite ----------------------------------------------------------------------------------


def test_read_before_open_is_refused_and_close_is_idempotent(make):
    b = make()
    with pytest.raises(BackendError):
        b.read()
    b.open()
    b.close()
    b.close()
    assert not b.health().ok


def test_samples_advance_one_seq_per_period_and_start_disarmed(make):
    with make() as b:
        seqs = []
        for k in range(20):
            s = _cycle(b, k, solenoid=False)
            seqs.append(s.seq)
            assert s.status & STATUS_OUTPUTS_DISABLED and not s.solenoid_energised
            assert math.isfinite(s.p1_Pa) and math.isfinite(s.position_m)
        assert np.all(np.diff(seqs) == 1)
        h = b.health()
        assert h.ok and h.dropped == 0 and h.frames_rx >= 20 and h.frames_tx >= 20


def test_arming_energises_the_solenoid_and_disarming_drops_it(make):
    with make() as b:
        b.read()
        b.arm()
        b.write(Command(0, 0.0, True, 0.0))
        for k in range(1, 80):
            s = _cycle(b, k)
        assert s.solenoid_energised and not s.status & STATUS_OUTPUTS_DISABLED
        assert s.supply_pressure_Pa > 0.5 * CFG.hydraulics.supply_pressure_Pa
        b.disarm()
        for k in range(80, 85):
            s = _cycle(b, k)  # commands still ask for the solenoid: disarmed wins
        assert not s.solenoid_energised and s.status & STATUS_OUTPUTS_DISABLED


def test_a_lockstep_run_matches_the_in_process_simulator(make):
    def run(b: Backend) -> np.ndarray:
        rows = []
        with b:
            b.read()
            b.arm()
            b.write(Command(0, 0.0, True, 0.0))
            for k in range(1, 300):
                s = _cycle(b, k, 0.2 * math.sin(0.02 * k), True, 0.005 * math.sin(0.01 * k))
                rows.append((s.seq, s.p1_Pa, s.p2_Pa, s.velocity_m_s, s.position_m, s.supply_pressure_Pa))
        return np.array(rows)

    ref = run(SimBackend(CFG))
    got = run(make())
    assert np.array_equal(got[:, 0], ref[:, 0])
    err = np.abs(got - ref).max(axis=0)
    assert err[1] < 50e3 and err[2] < 50e3 and err[5] < 2e3  # Pa: a few converter steps
    assert err[3] < 5e-3 and err[4] < 2e-5  # m/s, m


def test_a_dropped_out_sensor_reads_nan_with_the_fault_flag(make):
    with make(faults=(Fault("sensor_dropout", start_s=0.005, channel="p2"),)) as b:
        for k in range(15):
            s = _cycle(b, k, solenoid=False)
        assert math.isnan(s.p2_Pa) and math.isfinite(s.p1_Pa)
        assert s.status & STATUS_SENSOR_FAULT


def test_missing_samples_repeat_the_previous_seq_then_resume(make):
    with make(faults=(Fault("comm_loss", start_s=0.010, duration_s=0.004),), cfg=SHORT) as b:
        seqs = [_cycle(b, k, solenoid=False).seq for k in range(30)]
        assert b.health().ok
    d = np.diff(seqs)
    assert (d >= 0).all() and (d == 0).sum() >= 3  # the same sample again while none arrives
    assert seqs[-1] > seqs[15]


def test_the_node_drops_the_shutoff_valve_when_commands_stop(make):
    if make.transport == "sim":
        pytest.skip("the in-process simulator has no link whose commands could stop")
    with make() as b:
        b.read()
        b.arm()
        b.write(Command(0, 0.0, True, 0.0))
        for k in range(1, 30):
            s = _cycle(b, k)
        assert s.solenoid_energised and not s.status & STATUS_WATCHDOG
        periods = math.ceil(CFG.can.watchdog_ms * 1e-3 * CFG.control.rate_Hz)
        for _ in range(periods + 2):  # SYNC without commands: time passes, nothing commanded
            s = b.read()
        assert s.status & STATUS_WATCHDOG and not s.solenoid_energised
        for k in range(30, 35):
            s = _cycle(b, k)
        assert s.solenoid_energised and not s.status & STATUS_WATCHDOG


# -- the paper's test over CAN -----------------------------------------------------------------


def _sine_run(b: Backend) -> float:
    from rig.analysis.cycles import oscillation_amplitude
    from rig.control.law import AdaptiveForceLaw

    # Figure 12's case with compensation: armed 1.5 s, settled 1.5 s, +/-12.5 mm at 2 Hz tapered in over a
    # cycle, then one cycle of settling and three analysed
    f_Hz, start_s = 2.0, 3.0
    analysis_start_s = start_s + 2.0 / f_Hz
    t = np.arange(int(round((analysis_start_s + 3.0 / f_Hz) * CFG.control.rate_Hz))) / CFG.control.rate_Hz
    td = t - start_s
    taper = 0.5 - 0.5 * np.cos(np.pi * np.clip(td * f_Hz, 0.0, 1.0))
    pos = np.where(td > 0, 0.0125 * taper * np.sin(2 * np.pi * f_Hz * td), 0.0)
    force = np.zeros_like(t)
    law = AdaptiveForceLaw.from_config(CFG)
    dp = np.empty(len(force))
    with b:
        b.read()
        b.arm()
        for k in range(len(force)):
            s = b.read()
            out = law.step_array(float(force[k]), s.p1_Pa, s.p2_Pa, s.velocity_m_s, True)
            dp[k] = s.p1_Pa - s.p2_Pa
            b.write(Command(k, float(out[0]), True, float(pos[k])))
    return oscillation_amplitude(t, dp, f_Hz, settle_s=analysis_start_s)


def test_paper_0N_12mm5_2Hz_over_can_matches_the_in_process_simulator():
    ref = _sine_run(SimBackend(CFG))
    over_can = _sine_run(virtual_rig_backend(CFG))
    assert ref > 0.1e6
    assert abs(over_can - ref) <= 0.05 * ref


# -- faults of the links -------------------------------------------------------------------------


def test_error_frame_trips_the_can_backend():
    with virtual_rig_backend(CFG) as b:
        _cycle(b, 0, solenoid=False)
        with can.Bus(interface="virtual", channel=b.channel) as other:
            other.send(can.Message(arbitration_id=0x040, is_error_frame=True, dlc=8, data=bytes(8)))
            with pytest.raises(TransportError, match="bus-off"):
                b.read()
        h = b.health()
        assert not h.ok and "bus-off" in h.message and h.errors == 1


def test_bad_checksum_and_repeated_counter_are_dropped_and_counted():
    with virtual_rig_backend(CFG) as b:
        codec = RigCodec()
        s0 = _cycle(b, 0, solenoid=False)
        with can.Bus(interface="virtual", channel=b.channel) as other:
            hb = codec.encode_heartbeat("io", 4, True, 0)
            bad = Frame(hb.arbitration_id, hb.data[:-1] + bytes([hb.data[-1] ^ 0xFF]))
            for f in (bad, hb, hb):  # bad checksum; then one good; then the same counter again
                other.send(can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False))
            s1 = _cycle(b, 1, solenoid=False)
        assert s1.seq == s0.seq + 1
        assert b.health().dropped >= 2 and b.health().ok


def test_ports_that_do_not_exist_raise_transport_errors_naming_them():
    with pytest.raises(TransportError, match="/dev/rig-no-such-port"):
        CanBackend(CFG, interface="slcan", channel="/dev/rig-no-such-port").open()
    with pytest.raises(TransportError, match="/dev/rig-no-such-tty"):
        SerialBackend(CFG, url="/dev/rig-no-such-tty").open()
    quiet = CFG.replace(can={"open_timeout_s": 0.05})
    with pytest.raises(TransportError, match="no heartbeat"):
        CanBackend(quiet, interface="virtual", channel="rig-test-nobody-here").open()
    with pytest.raises(BackendError, match="udp_multicast"):
        CanBackend(CFG, interface="udp_multicast")


def test_lockstep_and_real_time_must_agree():
    b = virtual_rig_backend(CFG)
    b.lockstep = False  # the node runs lockstep; this end claims real time
    with pytest.raises(BackendError, match="lockstep"):
        b.open()
    assert not b.health().ok


def test_serial_garbage_is_skipped_and_counted():
    with virtual_serial_backend(CFG) as b:
        s0 = _cycle(b, 0, solenoid=False)
        b._node_thread.port.write(b"\x00\xa5\x5a\x40garbage\xa5\xff")
        s1 = _cycle(b, 1, solenoid=False)
        s2 = _cycle(b, 2, solenoid=False)
        assert (s1.seq, s2.seq) == (s0.seq + 1, s0.seq + 2)
        h = b.health()
        assert h.resyncs >= 1 and h.ok


def test_a_port_that_disappears_raises_a_transport_error():
    b = virtual_serial_backend(CFG)
    b.open()
    _cycle(b, 0, solenoid=False)
    b._port.close()  # as when a USB adapter is pulled
    with pytest.raises(TransportError, match="serial port"):
        b.read()
    assert not b.health().ok
    b.close()


def test_real_time_virtual_rig_delivers_fresh_samples():
    with virtual_rig_backend(CFG, lockstep=False) as b:
        assert b.paced
        seqs = [_cycle(b, k, solenoid=False).seq for k in range(100)]
    assert seqs[-1] > seqs[0] and all(b2 >= a for a, b2 in zip(seqs, seqs[1:], strict=False))
