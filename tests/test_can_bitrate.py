"""What becomes of [can] bitrate_bit_s: passed to python-can, read back from SocketCAN, or said to be moot."""

from __future__ import annotations

import json
import shutil

import can
import pytest

from drivers.can_backend import CanBackend, bitrate_verdict, parse_ip_link, socketcan_bitrate
from rig.config import CAN_INTERFACES, load_config
from rig.config.links import BITRATE_RULES, bitrate_applied
from rig.errors import TransportError
from sim_backend.server import VirtualRigServer

CFG = load_config().replace(can={"open_timeout_s": 5.0, "sync_timeout_s": 2.0})

# The shape iproute2 prints for `ip -details -json link show can0` (iplink_can.c: linkinfo.info_data.bittiming).
IP_CAN = [
    {
        "ifname": "can0",
        "linkinfo": {
            "info_kind": "can",
            "info_data": {
                "state": "ERROR-ACTIVE",
                "restart_ms": 0,
                "bittiming": {"bitrate": 500000, "sample_point": "0.875", "tq": 125, "sjw": 1},
            },
        },
    }
]
IP_VCAN = [{"ifname": "vcan0", "linkinfo": {"info_kind": "vcan"}}]
IP_LO = [{"ifname": "lo", "link_type": "loopback"}]


def test_ip_link_answers_are_read() -> None:
    assert parse_ip_link(json.dumps(IP_CAN)) == ("can", 500000)
    assert parse_ip_link(json.dumps(IP_VCAN)) == ("vcan", None)
    assert parse_ip_link(json.dumps(IP_LO)) == ("", None)


def test_a_socketcan_interface_at_another_rate_is_refused_with_the_fix() -> None:
    with pytest.raises(TransportError) as err:
        bitrate_verdict("socketcan", "can0", 1_000_000, ("can", 500_000, ""))
    msg = str(err.value)
    assert "runs at 500000 bit/s, configured 1000000 bit/s" in msg
    assert "sudo ip link set can0 type can bitrate 1000000" in msg and "--can-bitrate 500000" in msg
    assert bitrate_verdict("socketcan", "can0", 500_000, ("can", 500_000, "")) == (
        "can0 runs at 500000 bit/s (set with ip link), as configured"
    )
    assert "virtual SocketCAN interface (vcan)" in bitrate_verdict("socketcan", "vcan0", 500_000, ("vcan", None, ""))
    assert "not checked on can0: boom" in bitrate_verdict("socketcan", "can0", 500_000, ("", None, "boom"))


def test_every_interface_has_a_rule() -> None:
    assert "udp_multicast" not in CAN_INTERFACES
    for interface in CAN_INTERFACES:
        note = bitrate_verdict(interface, "x", 250_000, None)
        if bitrate_applied(interface):
            assert note == f"250000 bit/s passed to python-can's {interface} interface"
        else:
            assert interface in BITRATE_RULES and BITRATE_RULES[interface] in note
    assert set(CAN_INTERFACES) <= set(can.VALID_INTERFACES)


@pytest.mark.skipif(shutil.which("ip") is None, reason="iproute2's ip is not installed")
def test_the_real_ip_is_asked() -> None:
    assert socketcan_bitrate("lo") == ("", None, "")
    kind, rate, problem = socketcan_bitrate("rig-no-such-if0")
    assert (kind, rate) == ("", None) and "rig-no-such-if0" in problem


def test_slcan_gets_the_configured_rate_over_a_pseudo_terminal() -> None:
    server = VirtualRigServer(CFG, lockstep=True, serial=False)
    server.start()
    try:
        assert server.slcan_path is not None and server.slcan is not None
        b = CanBackend(CFG, interface="slcan", channel=server.slcan_path, bitrate_bit_s=500_000, lockstep=True)
        b.open()
        try:
            assert server.slcan.bitrate_bit_s == 500_000  # python-can sent S6 to the adapter
            assert b.bitrate_note == "500000 bit/s passed to python-can's slcan interface"
        finally:
            b.close()
    finally:
        server.stop()


def test_the_virtual_bus_says_the_rate_is_not_applied() -> None:
    quiet = CFG.replace(can={"open_timeout_s": 0.05})
    b = CanBackend(quiet, interface="virtual", channel="rig-test-bitrate-nobody")
    with pytest.raises(TransportError, match="no heartbeat"):
        b.open()
    assert b.bitrate_note == "1000000 bit/s not applied: python-can's in-process virtual bus has no bit timing"
