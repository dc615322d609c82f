"""How the C servo thread reaches a python-can bus.

On python-can's SocketcanBus (bound to one interface) and UdpMulticastBus the servo thread
reads and writes the bus's own socket (:func:`servo_rt.bus.sockets.bus_socket`). Any other
interface (``virtual``, vendor USB adapters without a file descriptor) is bridged by
:class:`PythonTransport`: a socketpair whose one end the servo thread uses like a CAN_RAW
socket (``struct can_frame`` records), and two Python threads that move frames between the
other end and ``bus.recv()`` / ``bus.send()``. The transport only carries bytes: every
decision of the cycle stays in C. Its timing is Python's (the GIL), which is why a real
machine uses SocketCAN.
"""
from __future__ import annotations

import logging
import socket
import struct
import threading
from dataclasses import dataclass

import can

from servo_rt.bus.sockets import UdpGroup, bus_socket
from servo_rt.daemon.exchange import wanted
from servo_rt.errors import InputError

log = logging.getLogger("servo_rt.daemon")

REC = struct.Struct("<IB3x8s")          # struct can_frame
CAN_EFF_FLAG = 0x8000_0000
CAN_RTR_FLAG = 0x4000_0000
CAN_ERR_FLAG = 0x2000_0000


class PythonTransport:
    """Bridges a python-can bus without a file descriptor to a socketpair (see the module)."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self._c, self._py = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._py.settimeout(0.1)
        self._stop = threading.Event()
        self.frames_in = 0
        self.frames_out = 0
        self._threads = [threading.Thread(target=self._rx, name="servo-rt-transport-rx",
                                          daemon=True),
                         threading.Thread(target=self._tx, name="servo-rt-transport-tx",
                                          daemon=True)]

    @property
    def fd(self) -> int:
        """The end the servo thread reads and writes."""
        return self._c.fileno()

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def _rx(self) -> None:
        bus, out = self.bus, self._py
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError, ValueError) as exc:
                log.warning("transport: receive from the bus failed: %s", exc)
                continue
            if msg is None or msg.is_fd or msg.dlc > 8:
                continue
            cid = msg.arbitration_id | (CAN_EFF_FLAG if msg.is_extended_id else 0) | \
                (CAN_RTR_FLAG if msg.is_remote_frame else 0) | \
                (CAN_ERR_FLAG if msg.is_error_frame else 0)
            try:
                out.send(REC.pack(cid, msg.dlc, bytes(msg.data).ljust(8, b"\0")))
                self.frames_in += 1
            except (BlockingIOError, TimeoutError):
                pass            # the servo thread is behind: a frame lost, as on a full bus
            except OSError:
                return

    def _tx(self) -> None:
        bus, inp = self.bus, self._py
        while not self._stop.is_set():
            try:
                rec = inp.recv(64)
            except TimeoutError:
                continue
            except OSError:
                return
            if len(rec) != REC.size:
                continue
            cid, n, data = REC.unpack(rec)
            try:
                bus.send(can.Message(arbitration_id=cid & 0x7FF, is_extended_id=False,
                                     data=data[:n]))
                self.frames_out += 1
            except (can.CanError, OSError, ValueError) as exc:
                log.warning("transport: send to the bus failed: %s", exc)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            if t.is_alive():
                t.join(1.0)
        self._c.close()
        self._py.close()


@dataclass
class BusEndpoint:
    """What the servo thread gets for one bus: an fd, the udp_multicast group when the fd
    carries python-can's datagrams, and the transport that bridges it (else None)."""

    fd: int
    udp: UdpGroup | None
    transport: PythonTransport | None
    how: str                       # for the log and `status`

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


def bus_endpoint(bus: can.BusABC, configured: str, source: str,
                 fast: bool | None = None) -> BusEndpoint:
    """The servo thread's way onto ``bus`` (``[loop] exchange``: "auto", "c", "python"; see
    :func:`servo_rt.daemon.exchange.wanted`). InputError when "c" is required but the bus has
    no socket the C cycle can use."""
    want = wanted(fast, configured)
    if want is not False:
        sock = bus_socket(bus)
        fd, udp, why = sock.fd, sock.udp, sock.why_not
        if fd is not None:
            how = "udp_multicast socket" if udp else "SocketCAN socket"
            return BusEndpoint(fd, udp, None, f"C on the {how} (fd {fd})")
        if want:
            raise InputError(f"{source}: loop.exchange: the servo thread was required to use "
                             f"the bus's own socket ('c', or SERVO_RT_CAN_FAST=1) but {why}")
        log.info("servo thread via the Python transport: %s", why)
    t = PythonTransport(bus)
    return BusEndpoint(t.fd, None, t, f"C through the Python transport "
                                      f"({type(bus).__name__})")


__all__ = ["BusEndpoint", "PythonTransport", "bus_endpoint"]
