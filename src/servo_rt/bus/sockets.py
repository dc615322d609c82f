"""The socket behind a python-can bus, for C code that does its own I/O on it.

python-can's SocketcanBus carries ``struct can_frame`` records on ``bus.socket``; its
UdpMulticastBus carries msgpack datagrams (csrc/udpmc_cdef.h) on a UDP socket it joined to
the group. Neither exposes the socket as API, so this looks at python-can 4.x's attributes
and says why not when they are not there.
"""
from __future__ import annotations

import socket
from dataclasses import dataclass


@dataclass(frozen=True)
class UdpGroup:
    """The multicast group python-can's udp_multicast bus sends to."""

    family: int         # 4 or 6
    address: str        # e.g. "239.74.163.2"
    port: int

    def address_bytes(self) -> bytes:
        return socket.inet_pton(socket.AF_INET if self.family == 4 else socket.AF_INET6,
                                self.address)


@dataclass(frozen=True)
class BusSocket:
    fd: int | None
    udp: UdpGroup | None = None
    why_not: str = ""


def bus_socket(bus: object) -> BusSocket:
    """The fd (and the group, for udp_multicast) of a python-can bus, or why there is none."""
    kind = type(bus).__name__
    if kind == "UdpMulticastBus":
        mc = getattr(bus, "_multicast", None)
        sock = getattr(mc, "_socket", None)
        try:
            group = UdpGroup(int(mc.ip_version), str(mc.group), int(mc.port))  # type: ignore
            group.address_bytes()
            return BusSocket(sock.fileno(), group)   # type: ignore[union-attr]
        except (AttributeError, OSError, TypeError, ValueError) as exc:
            return BusSocket(None, None, f"this python-can's UdpMulticastBus does not show its "
                                         f"socket and group as 4.x does ({exc})")
    if kind != "SocketcanBus" or not hasattr(bus, "socket"):
        return BusSocket(None, None, f"the bus is {kind}, which has no socket for C")
    if not getattr(bus, "channel", ""):
        return BusSocket(None, None, "the SocketcanBus is not bound to one interface")
    if getattr(bus, "_filters", None) and not getattr(bus, "_is_filtered", False):
        return BusSocket(None, None, "the SocketcanBus filters in software")
    try:
        return BusSocket(bus.socket.fileno())   # type: ignore[attr-defined]
    except (OSError, ValueError) as exc:
        return BusSocket(None, None, f"no socket: {exc}")
