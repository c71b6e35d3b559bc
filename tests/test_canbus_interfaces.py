"""Bus configuration: virtual, loopback-only remote, clear errors for bad configs."""

from __future__ import annotations

import json
import re
import shutil

import can
import pytest

from hilo.canbus.interfaces import (
    CanConfig,
    CanConfigError,
    RemoteCanServer,
    open_bus,
    socketcan_link_problem,
)


@pytest.mark.parametrize(
    "cfg, field",
    [
        (CanConfig(interface="udp_multicast"), "can.interface"),
        (CanConfig(interface="remote", host="0.0.0.0"), "can.host"),
        (CanConfig(interface="remote", host="192.168.1.5"), "can.host"),
        (CanConfig(interface="remote", host="localhost"), "can.host"),
        (CanConfig(interface="remote", port=70000), "can.port"),
        (CanConfig(channel=""), "can.channel"),
        (CanConfig(bitrate=0), "can.bitrate"),
    ],
)
def test_bad_config_is_a_clear_error(cfg, field):
    with pytest.raises(CanConfigError, match=field):
        open_bus(cfg)


def test_socketcan_missing_device_is_a_clear_error():
    with pytest.raises(CanConfigError, match="no CAN interface 'hilo_no_such_can9'|cannot open CAN bus"):
        open_bus(CanConfig(interface="socketcan", channel="hilo_no_such_can9"))


@pytest.mark.skipif(shutil.which("ip") is None, reason="needs iproute2's ip")
def test_socketcan_on_an_interface_that_is_not_can_is_refused_before_opening():
    with pytest.raises(CanConfigError, match="lo is not a CAN interface"):
        open_bus(CanConfig(interface="socketcan", channel="lo"))


def _can_link(flags=("NOARP", "UP", "LOWER_UP", "ECHO"), kind="can", bitrate=500000, state="ERROR-ACTIVE"):
    # the shape of `ip -details -json link show can0` (iproute2's iplink_can.c: info_data.bittiming)
    data = {"ctrlmode": [], "state": state, "restart_ms": 0}
    if bitrate is not None:
        data["bittiming"] = {"bitrate": bitrate, "sample_point": "0.875", "tq": 125, "sjw": 1}
    link = {"ifname": "can0", "flags": list(flags), "link_type": "can", "linkinfo": {"info_kind": kind}}
    link["linkinfo"]["info_data"] = data
    return json.dumps([link])


@pytest.mark.parametrize(
    "link, problem",
    [
        (_can_link(), None),
        (_can_link(state="ERROR-PASSIVE"), None),  # ODrives not answering yet: drive waits for them
        (_can_link(kind="vcan", bitrate=None, state=None), None),  # virtual CAN has no bitrate
        (_can_link(flags=("NOARP", "ECHO")), "can0 is down: bring it up with `ip link set can0 up type can"),
        (_can_link(bitrate=250000), "can0 runs at 250000 bit/s, the configuration .* says 500000"),
        (_can_link(state="BUS-OFF"), "can0 is BUS-OFF"),
        ("not json", "cannot read the state of can0"),
        ("[]", "cannot read the state of can0"),
    ],
)
def test_socketcan_link_state_and_bitrate_are_checked(link, problem):
    got = socketcan_link_problem(link, "can0", 500000)
    if problem is None:
        assert got is None
    else:
        assert got is not None and re.search(problem, got), got


def test_virtual_bus_between_two_endpoints():
    a = open_bus(CanConfig(channel="t_ifaces_virtual"))
    b = open_bus(CanConfig(channel="t_ifaces_virtual"))
    try:
        a.send(can.Message(arbitration_id=0x2D, data=b"\x01" * 8, is_extended_id=False))
        m = b.recv(1.0)
        assert m is not None and m.arbitration_id == 0x2D
        assert a.recv(0.05) is None  # no echo of its own frames
    finally:
        a.shutdown()
        b.shutdown()


def test_remote_bus_on_loopback_ephemeral_port():
    with RemoteCanServer(port=0, channel="t_ifaces_remote") as srv:
        assert srv.port > 0
        a = open_bus(srv.client_config())
        b = open_bus(srv.client_config())
        try:
            a.send(can.Message(arbitration_id=0x21, data=bytes(8), is_extended_id=False))
            m = b.recv(2.0)
            assert m is not None and m.arbitration_id == 0x21
            assert a.recv(0.1) is None
        finally:
            a.shutdown()
            b.shutdown()
