"""The two ends of a stand-in bus for the C exchange tests: the C side's socket ``c`` and the
test's ``peer`` (test_canio.py: a SOCK_SEQPACKET socketpair of can_frame records;
test_canio_udp.py: two unicast loopback UDP sockets of python-can datagrams)."""
from __future__ import annotations

import socket
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


class PeerEnds:
    """``c`` (handed to C) and ``peer`` (the test's end); :meth:`sent` reads what C sent."""

    c: socket.socket
    peer: socket.socket

    def _read_all(self, decode: Callable[[bytes], T], bufsize: int) -> list[T]:
        """Every datagram/record pending on ``peer``, decoded, without waiting."""
        out = []
        self.peer.setblocking(False)
        try:
            while True:
                out.append(decode(self.peer.recv(bufsize)))
        except BlockingIOError:
            pass
        finally:
            self.peer.settimeout(5.0)
        return out

    def close(self) -> None:
        self.c.close()
        self.peer.close()
