"""The control server against a fake controller: robustness and the running move undisturbed."""
from __future__ import annotations

import json
import os
import socket
import stat
import time

import pytest

from servo_rt.daemon.client import ControlClient, ControlError
from servo_rt.daemon.controller import FakeController
from servo_rt.daemon.server import ControlServer
from servo_rt.daemon.state import FaultReason
from servo_rt.errors import InputError


@pytest.fixture
def served(sockdir):
    fake = FakeController()
    srv = ControlServer(fake, sockdir / "ctl.sock", max_line_bytes=4096, max_clients=4,
                        telemetry_period_s=0.005)
    srv.start()
    yield fake, srv
    srv.stop()


def raw(path, data: bytes, n_lines: int = 1, timeout: float = 5.0) -> list[dict]:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    s.connect(str(path))
    if data:
        s.sendall(data)
    buf = b""
    while buf.count(b"\n") < n_lines:
        chunk = s.recv(65536)
        if not chunk:
            break
        buf += chunk
    s.close()
    return [json.loads(x) for x in buf.splitlines()]


def wait_for(cond, timeout: float = 10.0) -> None:
    """Synchronise with the server thread (not a timing assertion)."""
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "server did not get there"
        time.sleep(0.002)


def moving(fake: FakeController, path) -> list:
    with ControlClient(path) as c:
        c.enable()
        c.move([{"q": 1.0, "T": 0.5}, {"q": 2.0, "T": 0.5}])
    assert fake.sm.state.value == "MOVING"
    return list(fake.queue)


def test_socket_mode_and_cleanup(sockdir):
    path = sockdir / "m.sock"
    with ControlServer(FakeController(), path):
        assert stat.S_IMODE(os.stat(path).st_mode) == 0o660
        assert stat.S_ISSOCK(os.stat(path).st_mode)
    assert not path.exists()


def test_stale_socket_is_replaced_live_one_refused(sockdir):
    path = sockdir / "s.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(path))
    stale.close()                      # the file stays, nobody listens
    with ControlServer(FakeController(), path), \
            pytest.raises(InputError, match="another daemon is listening"):
        ControlServer(FakeController(), path).start()
    (sockdir / "f").write_text("x")
    with pytest.raises(InputError, match="exists and is not a socket"):
        ControlServer(FakeController(), sockdir / "f").start()


def test_commands_round_trip(served):
    fake, srv = served
    with ControlClient(srv.path) as c:
        assert c.ping() == {"protocol": 1, "axes": ["joint1"]}
        with pytest.raises(ControlError) as ei:
            c.move([{"q": 1, "T": 1}])
        assert ei.value.code == "state" and "enable first" in ei.value.message
        assert c.enable()["state"] == "ENABLED"
        assert c.move([[1.0, None, None, None, 0.5]])["queue_depth"] == 1
        assert c.append([{"q": 0.5, "T": 0.1}])["queue_depth"] == 2
        st = c.status()
        assert st["state"] == "MOVING" and st["clients"] == 1
        assert c.quick_stop()["state"] == "STOPPING"
        fake.inject_fault(FaultReason.HEARTBEAT_LOST, "no heartbeat for 0.1 s")
        st = c.status()
        assert st["state"] == "FAULT" and st["fault"]["reason"] == "heartbeat-lost"
        assert c.fault_reset()["state"] == "IDLE"
    assert [name for name, _ in fake.calls] == ["move", "enable", "move", "append",
                                                 "quick-stop", "fault-reset"]


BAD_LINES = [
    (b'{"cmd": "move", "waypoints": [\n', "bad-json", "malformed JSON"),
    (b"\xff\xfe\n", "bad-json", "not UTF-8"),
    (b'{"id": 5, "cmd": "dance"}\n', "unknown-command", "unknown command 'dance'"),
    (b'{"id": 6, "cmd": "append", "waypoints": "lots"}\n', "bad-request",
     "waypoints: expected a list"),
    (b'{"id": 7, "cmd": "append", "waypoints": [{"q": NaN, "T": 1}]}\n', "bad-waypoint",
     "waypoints[0].q: must be finite"),
    (b'{"id": 8, "cmd": "append", "waypoints": [{"q": 1, "T": 0}]}\n', "bad-waypoint",
     "waypoints[0].T: duration must be > 0 s"),
    (b'{"id": 9, "cmd": "append", "waypoints": [{"q": 99, "T": 1}]}\n', "bad-waypoint",
     "beyond the position limits"),
    (b'{"id": 10, "cmd": "subscribe", "decimation": "often"}\n', "bad-request",
     "decimation: expected an integer"),
    (b'"just a string"\n', "bad-request", "a request is a JSON object"),
    (b'{"id": 11, "cmd": "move", "waypoints": [{"q": 1, "T": 1}]}\n', "state",
     "a move is running"),
]


@pytest.mark.parametrize("line, code, text", BAD_LINES)
def test_bad_input_gets_an_error_and_the_move_goes_on(served, line, code, text):
    fake, srv = served
    queue = moving(fake, srv.path)
    calls = len(fake.calls)
    (reply,) = raw(srv.path, line)
    assert reply["ok"] is False
    assert reply["error"]["code"] == code and text in reply["error"]["message"], reply
    assert fake.sm.state.value == "MOVING" and fake.queue == queue      # undisturbed
    assert len(fake.calls) == calls + (1 if code == "state" else 0)      # never reached it...
    with ControlClient(srv.path) as c:                                   # ...and still serving
        assert c.status()["state"] == "MOVING"


def test_reply_id_echoed_even_for_errors(served):
    _, srv = served
    (r,) = raw(srv.path, b'{"id": "abc", "cmd": "dance"}\n')
    assert r["id"] == "abc"


def test_oversized_line_then_more_requests_on_the_same_connection(served):
    fake, srv = served
    queue = moving(fake, srv.path)
    big = b'{"cmd": "append", "waypoints": [' + b'{"q": 1, "T": 1},' * 1000 + b"]}\n"
    replies = raw(srv.path, big[:3000] + big[3000:] + b'{"id": 2, "cmd": "ping"}\n', 2)
    assert replies[0]["error"]["code"] == "line-too-long"
    assert "longer than 4096 bytes" in replies[0]["error"]["message"]
    assert replies[1] == {"id": 2, "ok": True, "result": {"protocol": 1, "axes": ["joint1"]}}
    assert fake.queue == queue


def test_oversized_line_in_many_small_pieces(served):
    _fake, srv = served
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(5)
    s.connect(srv.path)
    for _ in range(10):
        s.sendall(b"x" * 1000)          # no newline yet: 10 kB > 4096
    s.sendall(b'\n{"id": 3, "cmd": "ping"}\n')
    f = s.makefile("rb")
    first, second = json.loads(f.readline()), json.loads(f.readline())
    s.close()
    assert first["error"]["code"] == "line-too-long" and second["id"] == 3 and second["ok"]


def test_client_disconnecting_mid_message(served):
    fake, srv = served
    queue = moving(fake, srv.path)
    for _ in range(3):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(srv.path)
        s.sendall(b'{"cmd": "append", "waypoints": [{"q": 0.1, "T": 0.1}')  # no newline
        s.close()
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.connect(srv.path)
    s.sendall(b'{"cmd": "status"}\n')
    s.shutdown(socket.SHUT_RDWR)        # gone before the reply can be written
    s.close()
    wait_for(lambda: srv.clients == 0)
    with ControlClient(srv.path) as c:
        st = c.status()
    assert st["state"] == "MOVING" and fake.queue == queue
    assert srv.error is None


def test_too_many_clients(served):
    _, srv = served
    held = [ControlClient(srv.path) for _ in range(4)]
    try:
        for c in held:
            c.subscribe(decimation=1000)      # subscribers are never evicted as idle
        (r,) = raw(srv.path, b"")
        assert r["error"]["code"] == "busy" and "too many clients" in r["error"]["message"]
    finally:
        for c in held:
            c.close()


def test_controller_exception_is_an_internal_error(served):
    fake, srv = served

    def broken(axis):
        raise RuntimeError("wire fell off")

    fake.enable = broken  # type: ignore[method-assign]
    with ControlClient(srv.path) as c:
        with pytest.raises(ControlError) as ei:
            c.enable()
        assert ei.value.code == "internal" and "wire fell off" in ei.value.message
        assert c.ping()["protocol"] == 1


def test_subscribe_decimation_and_fields(served):
    fake, srv = served
    with ControlClient(srv.path) as c:
        assert c.subscribe(decimation=10, fields=["k", "q"]) == {"decimation": 10,
                                                                "fields": ["k", "q"]}
        fake.advance(100)
        got: list[dict] = []
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            for ev in c.events(timeout=0.5):
                got.extend(ev["samples"])
                if len(got) >= 10:
                    break
        assert [s["k"] for s in got] == list(range(0, 100, 10))
        assert set(got[0]) == {"k", "q"}
        with pytest.raises(ControlError, match="unknown field 'speed'"):
            c.subscribe(fields=["speed"])
        assert c.unsubscribe() == {"subscribed": True}
