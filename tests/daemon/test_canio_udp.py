"""The C exchange (csrc/canio.c) on python-can's udp_multicast wire format, and the wait and
the exchange in one call (srt_can_cycle).

The udp transport is exercised on UNICAST loopback UDP (127.0.0.1, two sockets of this test):
the C side reads and writes the same datagrams it would on python-can's multicast socket, but
nothing is multicast and nothing can leave the machine. The reference for the bytes is
python-can itself (``pack_message``/``unpack_message`` of its udp_multicast interface), not
our codec."""
from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Iterator

import can
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from servo_rt.bus.sockets import UdpGroup
from servo_rt.canopen.master import default_plan
from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis
from servo_rt.core.control import PidParams
from servo_rt.daemon.exchange import LoopLimits, PdoExchange

from .peer import PeerEnds

NODE = 3
SCALING = Scaling(counts_per_rev=65536, gear_ratio=80.0, rated_torque=0.318)
PERIOD = 0.001
SW_OE = 0x0237


class UdpPair(PeerEnds):
    """The C side's socket and the test's 'drive', both on 127.0.0.1 (unicast)."""

    def __init__(self) -> None:
        self.c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.c.bind(("127.0.0.1", 0))
        self.peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.peer.bind(("127.0.0.1", 0))
        self.peer.settimeout(5.0)
        self.group = UdpGroup(4, "127.0.0.1", self.peer.getsockname()[1])

    def put(self, can_id: int, data: bytes = b"", **kw: object) -> None:
        msg = can.Message(arbitration_id=can_id, data=data, is_extended_id=False, **kw)
        self.peer.sendto(pack_message(msg), self.c.getsockname())

    def sent(self) -> list[can.Message]:
        return self._read_all(lambda b: unpack_message(b, check=True), 4096)


@pytest.fixture
def udp() -> Iterator[UdpPair]:
    p = UdpPair()
    yield p
    p.close()


def exchange(fd: int, group: UdpGroup | None, **lim: float) -> PdoExchange:
    return PdoExchange(fd, NODE, default_plan(), SCALING, side="motor",
                        limits=LoopLimits(period_s=PERIOD, **lim),  # type: ignore[arg-type]
                        sync_overflow=240, udp=group)


def axis() -> Axis:
    return Axis(PidParams(kp=2.0, ki=0.0, kd=0.0, out_limit=1e9, dt=PERIOD))


def wait_readable(sock: socket.socket) -> None:
    assert select.select([sock], [], [], 5.0)[0], "nothing arrived within 5 s"


def test_frames_out_are_python_cans_datagrams(udp: UdpPair) -> None:
    ex = exchange(udp.c.fileno(), udp.group)
    r = ex.cycle(None, 0.0, False, False, 0x0006)
    assert r.sent == 2
    wait_readable(udp.peer)
    msgs = udp.sent()
    while len(msgs) < 2:
        wait_readable(udp.peer)
        msgs += udp.sent()
    rpdo, sync = msgs
    assert (rpdo.arbitration_id, bytes(rpdo.data)) == (0x200 + NODE, struct.pack("<Hh", 6, 0))
    assert not rpdo.is_extended_id and not rpdo.is_fd and rpdo.dlc == 4
    assert (sync.arbitration_id, bytes(sync.data)) == (0x080, b"\x01")   # counter 1


def test_tpdos_in_drive_the_tick_and_own_frames_are_dropped(udp: UdpPair) -> None:
    ex = exchange(udp.c.fileno(), udp.group, wait_s=0.5)
    ax = axis()
    counts = 65536 * 3 // 4                                   # 3/4 rev = 1.5 pi rad, motor side
    udp.put(0x200 + NODE, b"\x0f\x00\x00\x00")                # our own RPDO1, looped back
    udp.put(0x080, b"\x05")                                   # our own SYNC, looped back
    udp.put(0x700 + NODE, b"\x05")                            # heartbeat: for Python
    udp.put(0x180 + NODE, struct.pack("<Hi", SW_OE, counts))  # TPDO1
    r = ex.cycle(ax, 0.0, True, False, 0x0006)                # waits for TPDO1 (<= 0.5 s)
    assert r.fresh and r.ticked and r.engaged_now
    assert r.position == pytest.approx(SCALING.counts_to_motor_rad(counts), rel=1e-15)
    st = ex.stats
    assert st.own == 2 and st.tpdos == 1
    assert [(m.arbitration_id, bytes(m.data)) for m in ex.other_frames()] == [(0x700 + NODE,
                                                                              b"\x05")]
    out = udp.sent()
    assert out and out[0].arbitration_id == 0x200 + NODE
    cw, _tq = struct.unpack("<Hh", bytes(out[0].data))
    assert cw == 0x000F                                       # ticking: enable operation


def test_non_classic_and_malformed_datagrams_are_dropped(udp: UdpPair) -> None:
    ex = exchange(udp.c.fileno(), udp.group)
    udp.peer.sendto(b"\x81\xa3foo\xc1", udp.c.getsockname())             # not python-can's
    udp.put(0x180 + NODE, bytes(range(12)), is_fd=True)                   # FD: not ours
    udp.put(0x123, b"\x01", is_remote_frame=False, is_error_frame=True)   # error frame
    msg = can.Message(arbitration_id=0x180 + NODE, is_extended_id=True, data=b"\0" * 6)
    udp.peer.sendto(pack_message(msg), udp.c.getsockname())               # 29-bit id
    time.sleep(0.05)                                          # loopback: all queued by now
    r = ex.cycle(None, 0.0, False, False, 0x0006)
    assert not r.fresh and r.received == 0
    st = ex.stats
    assert st.dropped == 2 and st.other_frames == 2 and st.tpdos == 0
    assert ex.io.n_other == 0


def test_a_udp_group_needs_its_address(udp: UdpPair) -> None:
    from servo_rt.errors import CoreError

    with pytest.raises(CoreError):
        exchange(udp.c.fileno(), UdpGroup(4, "127.0.0.1", 0))
    assert UdpGroup(6, "ff02::1", 1).address_bytes() == socket.inet_pton(socket.AF_INET6,
                                                                           "ff02::1")


# --------------------------------------------------------------------------- wait + exchange
