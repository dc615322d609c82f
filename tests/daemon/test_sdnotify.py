from __future__ import annotations

import os
import socket

from servo_rt.daemon.sdnotify import LoopWatchdog, SdNotifier


def _listener(path: str | bytes) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    s.settimeout(5)
    return s


def test_ready_watchdog_status_to_a_path(sockdir):
    path = str(sockdir / "notify")
    rx = _listener(path)
    n = SdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000",
                    "WATCHDOG_PID": str(os.getpid())})
    assert n.enabled and n.watchdog_interval_s() == 0.5
    assert n.ready("loop running at 2 kHz")
    assert rx.recv(4096) == b"READY=1\nSTATUS=loop running at 2 kHz"
    assert n.watchdog() and rx.recv(4096) == b"WATCHDOG=1"
    assert n.status("two\nlines") and rx.recv(4096) == b"STATUS=two lines"
    assert n.stopping() and rx.recv(4096) == b"STOPPING=1"
    n.close()
    rx.close()


def test_abstract_socket():
    name = f"servo-rt-test-{os.getpid()}"
    rx = _listener(b"\0" + name.encode())
    n = SdNotifier({"NOTIFY_SOCKET": "@" + name})
    assert n.ready() and rx.recv(4096) == b"READY=1"
    rx.close()


def test_not_under_systemd_is_a_no_op():
    n = SdNotifier({})
    assert not n.enabled and not n.ready() and n.watchdog_interval_s() is None
    assert not SdNotifier({"NOTIFY_SOCKET": "vsock:2:1234"}).ready()
    assert SdNotifier({"WATCHDOG_USEC": "5", "WATCHDOG_PID": "1"}).watchdog_interval_s() is None


def test_gone_socket_returns_false(sockdir):
    assert not SdNotifier({"NOTIFY_SOCKET": str(sockdir / "nobody")}).ready()


def test_watchdog_pets_only_while_the_loop_progresses(sockdir):
    path = str(sockdir / "wd")
    rx = _listener(path)
    ticks = [0]
    healthy = [True]
    wd = LoopWatchdog(SdNotifier({"NOTIFY_SOCKET": path}), lambda: ticks[0], lambda: healthy[0])
    assert wd.check()            # first look
    assert not wd.check()        # no tick since: stuck
    ticks[0] = 10
    assert wd.check()
    ticks[0] = 20
    healthy[0] = False
    assert not wd.check()        # ticking but faulted
    assert wd.pets == 2 and wd.withheld == 2
    assert rx.recv(100) == b"WATCHDOG=1" and rx.recv(100) == b"WATCHDOG=1"
    rx.close()
