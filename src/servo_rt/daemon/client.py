"""A small client of the control socket for scripts (``servo-rt ctl`` uses it).

::

    from servo_rt.daemon.client import ControlClient
    with ControlClient("/run/servo-rt/control.sock") as c:
        c.enable()
        c.move([{"q": 1.0, "T": 0.5}, {"q": 0.0, "T": 0.5}])
        print(c.status()["state"])
        c.subscribe(decimation=20)
        for event in c.events(timeout=1.0):
            ...

Every method returns the reply's ``result`` or raises :class:`ControlError` with the
daemon's error code and message. Telemetry events that arrive while a reply is awaited are
kept for :meth:`events`.
"""
from __future__ import annotations

import collections
import json
import os
import socket
import time
from collections.abc import Iterator, Sequence
from typing import Any, Self

from servo_rt.daemon import protocol as P
from servo_rt.errors import ServoRtError

DEFAULT_SOCKET_ENV = "SERVO_RT_SOCKET"


class ControlError(ServoRtError):
    """An error reply (``code`` as in docs/control-protocol.md) or a broken connection."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class ControlClient:
    def __init__(self, path: str | os.PathLike[str], timeout: float = 5.0) -> None:
        self.path = str(path)
        self.timeout = timeout
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._sock.settimeout(timeout)
        try:
            self._sock.connect(self.path)
        except OSError as exc:
            self._sock.close()
            raise ControlError("connect", f"cannot connect to {self.path}: "
                                          f"{exc.strerror or exc}") from None
        self._buf = bytearray()
        self._events: collections.deque[dict[str, Any]] = collections.deque()
        self._next_id = 1

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- raw --------------------------------------------------------------------------------
    def send_line(self, line: bytes) -> None:
        """Send one raw line (a newline is added if missing)."""
        if not line.endswith(b"\n"):
            line += b"\n"
        try:
            self._sock.sendall(line)
        except OSError as exc:
            raise ControlError("connection", f"send failed: {exc.strerror or exc}") from None

    def read_message(self, timeout: float | None = None) -> dict[str, Any] | None:
        """The next line from the daemon as a dict; None on timeout."""
        deadline = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            nl = self._buf.find(b"\n")
            if nl >= 0:
                line = bytes(self._buf[:nl])
                del self._buf[:nl + 1]
                return json.loads(line)
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self._sock.settimeout(left)
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                return None
            except OSError as exc:
                raise ControlError("connection", f"receive failed: {exc.strerror or exc}") from None
            if not data:
                raise ControlError("connection", "the daemon closed the connection")
            self._buf += data

    def request(self, cmd: str, **fields: Any) -> dict[str, Any]:
        """Send one request and wait for its reply; returns ``result``."""
        req_id = self._next_id
        self._next_id += 1
        self.send_line(P.request_line(cmd, req_id, **fields))
        deadline = time.monotonic() + self.timeout
        while True:
            msg = self.read_message(max(0.0, deadline - time.monotonic()))
            if msg is None:
                raise ControlError("timeout", f"no reply to {cmd} within {self.timeout:g} s")
            if "event" in msg:
                self._events.append(msg)
                continue
            if msg.get("id") != req_id:
                continue  # a reply to a line sent raw earlier
            if msg.get("ok"):
                return msg.get("result") or {}
            err = msg.get("error") or {}
            raise ControlError(str(err.get("code", "error")), str(err.get("message", "")))

    # ---- commands ---------------------------------------------------------------------------
    def ping(self) -> dict[str, Any]:
        return self.request("ping")

    def enable(self, axis: str | None = None) -> dict[str, Any]:
        return self.request("enable", axis=axis)

    def disable(self, axis: str | None = None) -> dict[str, Any]:
        return self.request("disable", axis=axis)

    def move(self, waypoints: Sequence[Any], axis: str | None = None) -> dict[str, Any]:
        return self.request("move", axis=axis, waypoints=list(waypoints))

    def append(self, waypoints: Sequence[Any], axis: str | None = None) -> dict[str, Any]:
        return self.request("append", axis=axis, waypoints=list(waypoints))

    def stop(self, axis: str | None = None) -> dict[str, Any]:
        return self.request("stop", axis=axis)

    def quick_stop(self, axis: str | None = None) -> dict[str, Any]:
        return self.request("quick-stop", axis=axis)

    def fault_reset(self, axis: str | None = None) -> dict[str, Any]:
        return self.request("fault-reset", axis=axis)

    def status(self) -> dict[str, Any]:
        return self.request("status")

    def subscribe(self, decimation: int = 1, fields: Sequence[str] | None = None) -> dict[str, Any]:
        return self.request("subscribe", decimation=decimation,
                            fields=list(fields) if fields is not None else None)

    def unsubscribe(self) -> dict[str, Any]:
        return self.request("unsubscribe")

    def events(self, timeout: float = 1.0) -> Iterator[dict[str, Any]]:
        """Telemetry events until none arrives for ``timeout`` s."""
        while True:
            if self._events:
                yield self._events.popleft()
                continue
            msg = self.read_message(timeout)
            if msg is None:
                return
            if "event" in msg:
                yield msg
