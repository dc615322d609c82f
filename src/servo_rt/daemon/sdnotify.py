"""A tiny sd_notify(3): READY=1, WATCHDOG=1, STATUS=..., STOPPING=1 over $NOTIFY_SOCKET.

No dependency: one AF_UNIX datagram socket, kept open. Without $NOTIFY_SOCKET (not started by
systemd) every call is a no-op returning False. Abstract socket names ("@...") are supported.

:class:`LoopWatchdog` pets systemd's watchdog only while the loop makes progress: call
:meth:`LoopWatchdog.check` from a supervising thread (not the loop thread) at least every
``interval_s``; it sends WATCHDOG=1 only if the loop's tick counter advanced and the loop is
healthy, so a stuck or dead loop gets the service restarted by systemd (WatchdogSec=).
"""
from __future__ import annotations

import os
import socket
from collections.abc import Callable, Mapping


class SdNotifier:
    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET", "")
        self._addr: str | bytes | None = None
        self._sock: socket.socket | None = None
        if addr.startswith("@"):
            self._addr = b"\0" + addr[1:].encode()
        elif addr.startswith("/"):
            self._addr = addr
        # other forms (vsock:...) are not supported: stay a no-op
        self.watchdog_usec = 0
        wd, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        if wd.isdigit() and (not pid or pid == str(os.getpid())):
            self.watchdog_usec = int(wd)

    @property
    def enabled(self) -> bool:
        return self._addr is not None

    def watchdog_interval_s(self) -> float | None:
        """Half of WatchdogSec= (how often to pet), or None if the watchdog is off."""
        return self.watchdog_usec / 2e6 if self.watchdog_usec else None

    def notify(self, *assignments: str) -> bool:
        """Send "KEY=value" lines in one datagram; False if not under systemd or it failed."""
        if self._addr is None:
            return False
        msg = "\n".join(assignments).encode()
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto(msg, self._addr)
            return True
        except OSError:
            return False

    def ready(self, status: str | None = None) -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def status(self, text: str) -> bool:
        return self.notify(f"STATUS={text.replace(chr(10), ' ')}")

    def stopping(self, status: str | None = None) -> bool:
        return self.notify("STOPPING=1", *([f"STATUS={status}"] if status else []))

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


class LoopWatchdog:
    """WATCHDOG=1 only while ``ticks()`` advances and ``healthy()`` holds."""

    def __init__(self, notifier: SdNotifier, ticks: Callable[[], int],
                 healthy: Callable[[], bool] = lambda: True) -> None:
        self.notifier = notifier
        self.ticks = ticks
        self.healthy = healthy
        self._last = -1
        self.pets = 0
        self.withheld = 0

    def check(self) -> bool:
        now = self.ticks()
        progressed = now != self._last
        self._last = now
        if progressed and self.healthy():
            if self.notifier.watchdog():
                self.pets += 1
                return True
            return False
        self.withheld += 1
        return False
