"""A CANopen master that is not ours -- the python `canopen` library with our shipped EDS --
talks to the simulated drive over python-can's in-process `virtual` bus."""
from __future__ import annotations

from importlib.resources import files

import canopen
import pytest

from servo_rt.drive.od import eds_text


@pytest.fixture
def network(virtual_drive):  # type: ignore[no-untyped-def]
    net = canopen.Network()
    net.connect(interface="virtual", channel=virtual_drive.channel)
    yield net
    net.disconnect()


def test_shipped_eds_is_the_drive_dictionary() -> None:
    shipped = (files("servo_rt.data") / "servo_rt_drive.eds").read_text()
    assert shipped == eds_text(), "regenerate: python -c 'from servo_rt.drive.od import eds_text'"


def test_canopen_library_reads_identity_sets_mode_starts_and_sees_heartbeat(
        network, virtual_drive) -> None:  # type: ignore[no-untyped-def]
    node = network.add_node(1, str(files("servo_rt.data") / "servo_rt_drive.eds"))
    assert node.sdo[0x1018][1].raw == 0x00000000            # vendor-ID
    assert node.sdo[0x1018][2].raw == 0x00000402            # product code
    assert node.sdo[0x1018][3].raw == 0x00010000
    assert node.sdo["Manufacturer device name"].raw == "servo-rt simulated harmonic drive"
    assert node.sdo["Statusword"].raw & 0x4F == 0x40        # switch on disabled
    node.sdo["Modes of operation"].raw = 8
    assert node.sdo["Modes of operation display"].raw == 8
    with pytest.raises(canopen.SdoAbortedError) as err:
        node.sdo["Modes of operation"].raw = 3
    assert err.value.code == 0x06090030
    with pytest.raises(canopen.SdoAbortedError) as err:
        node.sdo.upload(0x2FFF, 0)
    assert err.value.code == 0x06020000
    node.sdo["Producer heartbeat time"].raw = 20
    node.nmt.state = "OPERATIONAL"
    node.nmt.wait_for_heartbeat(timeout=5)
    assert node.nmt.state == "OPERATIONAL"
    # its TPDO mapping is readable through the EDS and agrees with the drive
    node.tpdo.read()
    assert [v.index for v in node.tpdo[1].map] == [0x6041, 0x6064]
    assert [v.index for v in node.tpdo[3].map] == [0x2100, 0x2100]


def test_canopen_library_enables_the_drive_by_sdo(network, virtual_drive) -> None:  # type: ignore[no-untyped-def]
    node = network.add_node(1, str(files("servo_rt.data") / "servo_rt_drive.eds"))
    for cw, sw in ((0x06, 0x21), (0x07, 0x23), (0x0F, 0x27)):
        node.sdo["Controlword"].raw = cw
        assert node.sdo["Statusword"].raw & 0x6F == sw
