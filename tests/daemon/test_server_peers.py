"""The control socket against other users (a real second uid: a forked child that drops to
``nobody``), floods of connections and pipelined requests (fake controller)."""
from __future__ import annotations

import json
import logging
import os
import pwd
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from servo_rt.daemon import protocol as P
from servo_rt.daemon.config import load_config
from servo_rt.daemon.controller import FakeController
from servo_rt.daemon.server import LINES_PER_ROUND, ControlServer
from servo_rt.errors import InputError

try:
    NOBODY = pwd.getpwnam("nobody")
except KeyError:
    NOBODY = None
ROOT = os.geteuid() == 0
needs_second_uid = pytest.mark.skipif(
    not ROOT or NOBODY is None,
    reason="needs root (to fork a child that drops to another uid) and a user 'nobody'")


@pytest.fixture
def opendir() -> Iterator[Path]:
    """A socket folder another user can traverse (0711), as /run/servo-rt would be."""
    import shutil

    d = Path(tempfile.mkdtemp(prefix="srt-", dir="/tmp"))
    os.chmod(d, 0o711)
    yield d
    shutil.rmtree(d, ignore_errors=True)


def as_other_user(path: Path, data: bytes, n_conn: int = 1) -> list[dict[str, Any]]:
    """In a forked child running as nobody: ``n_conn`` connections to ``path``, each sends
    ``data`` and reads one line. Per connection: the reply, or {"errno": name} if the
    connect failed, or {"closed": True} if the server closed it without a line."""
    assert NOBODY is not None
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:                                      # the child: never returns
        try:
            os.close(r)
            os.setgroups([])
            os.setgid(NOBODY.pw_gid)
            os.setuid(NOBODY.pw_uid)
            out = []
            for _ in range(n_conn):
                s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
                s.settimeout(10.0)
                try:
                    s.connect(str(path))
                except OSError as exc:
                    out.append({"errno": os.strerror(exc.errno or 0), "code": exc.errno})
                    continue
                try:
                    s.sendall(data)
                except OSError:
                    pass
                buf = b""
                while b"\n" not in buf:
                    chunk = s.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
                s.close()
                out.append(json.loads(buf.split(b"\n")[0]) if b"\n" in buf else {"closed": True})
            os.write(w, json.dumps(out).encode())
        finally:
            os._exit(0)
    os.close(w)
    chunks = []
    while True:
        b = os.read(r, 65536)
        if not b:
            break
        chunks.append(b)
    os.close(r)
    os.waitpid(pid, 0)
    return list(json.loads(b"".join(chunks)))


def serve(path: Path, **kw: Any) -> ControlServer:
    srv = ControlServer(FakeController(), path, **kw)
    srv.start()
    return srv


PING = b'{"id": 1, "cmd": "ping"}\n'


@needs_second_uid
def test_file_mode_keeps_another_user_out(opendir: Path) -> None:
    srv = serve(opendir / "ctl.sock")            # 0660, root's group
    try:
        (res,) = as_other_user(opendir / "ctl.sock", PING)
    finally:
        srv.stop()
    assert res.get("code") == 13, res            # EACCES: the file's mode refused it


@needs_second_uid
def test_peer_credentials_refuse_a_user_not_allowed(opendir: Path,
                                                     caplog: pytest.LogCaptureFixture) -> None:
    """The socket's group lets nobody through the file mode; SO_PEERCRED still refuses."""
    import grp

    group = grp.getgrgid(NOBODY.pw_gid).gr_name   # type: ignore[union-attr]
    srv = serve(opendir / "ctl.sock", group=group)
    caplog.set_level(logging.WARNING, logger="servo_rt.daemon.server")
    try:
        (res,) = as_other_user(opendir / "ctl.sock", PING)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:   # root still served
            s.connect(str(opendir / "ctl.sock"))
            s.sendall(PING)
            mine = json.loads(s.makefile("rb").readline())
    finally:
        srv.stop()
    assert res["ok"] is False and res["error"]["code"] == P.E_PERMISSION, res
    msg = res["error"]["message"]
    assert "nobody" in msg and f"uid {NOBODY.pw_uid}" in msg and "allow_users" in msg  # type: ignore[union-attr]
    assert srv.refused == 1
    lines = [r.getMessage() for r in caplog.records if "refused user" in r.getMessage()]
    assert len(lines) == 1 and "nobody" in lines[0], lines
    assert mine["ok"] and mine["id"] == 1


@needs_second_uid
@pytest.mark.parametrize("how", ["user", "group"])
def test_allow_list_lets_that_user_in(opendir: Path, how: str) -> None:
    import grp

    assert NOBODY is not None
    group = grp.getgrgid(NOBODY.pw_gid).gr_name
    allow = {"allow_users": (NOBODY.pw_uid,)} if how == "user" else \
        {"allow_groups": (NOBODY.pw_gid,)}
    srv = serve(opendir / "ctl.sock", group=group, **allow)  # type: ignore[arg-type]
    try:
        (res,) = as_other_user(opendir / "ctl.sock", PING)
    finally:
        srv.stop()
    assert res["ok"] is True and res["id"] == 1, res
    assert srv.refused == 0


@needs_second_uid
def test_a_flood_of_refused_peers_logs_little_and_locks_nobody_out(
        opendir: Path, caplog: pytest.LogCaptureFixture) -> None:
    import grp

    group = grp.getgrgid(NOBODY.pw_gid).gr_name   # type: ignore[union-attr]
    srv = serve(opendir / "ctl.sock", group=group, max_clients=4)
    caplog.set_level(logging.WARNING, logger="servo_rt.daemon.server")
    try:
        res = as_other_user(opendir / "ctl.sock", PING, n_conn=200)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.connect(str(opendir / "ctl.sock"))
            s.sendall(PING)
            mine = json.loads(s.makefile("rb").readline())
    finally:
        srv.stop()
    assert all(r.get("error", {}).get("code") == P.E_PERMISSION for r in res), res[:3]
    assert srv.refused == 200 and srv.clients == 0
    lines = [r for r in caplog.records if "refused user" in r.getMessage()]
    assert 1 <= len(lines) < 200          # rate-limited: one a second, with the count
    assert mine["ok"]


def test_pipelined_requests_take_turns(tmp_path: Path) -> None:
    """2000 pings pipelined on one connection: every one answered, in order; a second client
    meanwhile is served (its turn comes after at most LINES_PER_ROUND of the first's)."""
    d = Path(tempfile.mkdtemp(prefix="srt-", dir="/tmp"))
    srv = serve(d / "ctl.sock")
    n = 2000
    try:
        a = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        a.settimeout(10)
        a.connect(str(d / "ctl.sock"))
        a.sendall(b"".join(b'{"id": %d, "cmd": "ping"}\n' % i for i in range(n)))
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as b:
            b.settimeout(10)
            b.connect(str(d / "ctl.sock"))
            b.sendall(b'{"id": "b", "cmd": "ping"}\n')
            other = json.loads(b.makefile("rb").readline())
        f = a.makefile("rb")
        ids = [json.loads(f.readline())["id"] for _ in range(n)]
        a.close()
    finally:
        srv.stop()
        import shutil

        shutil.rmtree(d, ignore_errors=True)
    assert other["ok"] and other["id"] == "b"
    assert ids == list(range(n))
    assert LINES_PER_ROUND < n


def test_slow_clients_hold_bounded_memory_others_served() -> None:
    """Ten clients pipeline status requests and never read their replies: each stalls
    itself (its receive queue full, then its sends block), the server holds at most
    max_out_bytes for it, and another client is answered meanwhile; when they close, they
    are dropped."""
    import shutil
    import time

    d = Path(tempfile.mkdtemp(prefix="srt-", dir="/tmp"))
    srv = serve(d / "ctl.sock", max_out_bytes=64 << 10, max_clients=16)
    slow = []
    try:
        for _ in range(10):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.connect(str(d / "ctl.sock"))
            c.setblocking(False)
            slow.append(c)
        sent = 0
        for _ in range(200):
            for c in slow:
                try:
                    sent += c.send(b'{"cmd": "status"}\n' * 50)
                except (BlockingIOError, OSError):
                    pass
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as b:
            b.settimeout(10)
            b.connect(str(d / "ctl.sock"))
            b.sendall(PING)
            other = json.loads(b.makefile("rb").readline())
        pending = [len(c.outbuf) for c in list(srv._conns.values())]
        for c in slow:
            c.close()
        end = time.monotonic() + 10
        while srv.clients > 0 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        srv.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert other["ok"]
    assert sent > 0 and max(pending) <= 64 << 10
    assert srv.clients == 0


# ------------------------------------------------------------------------------ configuration
def _cfg(tmp_path: Path, control: str) -> Path:
    from servo_rt.demo.session import data_file

    text = data_file("axis-sim.toml").read_text().replace(
        "max_clients = 16", "max_clients = 16\n" + control)
    p = tmp_path / "axis.toml"
    p.write_text(text)
    return p


@pytest.mark.skipif(NOBODY is None, reason="needs a user 'nobody'")
def test_config_allow_lists_by_name_and_id(tmp_path: Path) -> None:
    import grp

    assert NOBODY is not None
    gname = grp.getgrgid(NOBODY.pw_gid).gr_name
    cfg = load_config(_cfg(tmp_path, f'allow_users = ["nobody", 4242]\n'
                                     f'allow_groups = ["{gname}", 17]'))
    assert cfg.control.allow_users == (NOBODY.pw_uid, 4242)
    assert cfg.control.allow_groups == (NOBODY.pw_gid, 17)
    assert load_config(_cfg(tmp_path, "")).control.allow_users == ()


@pytest.mark.parametrize("line, where, text", [
    ('allow_users = ["no-such-user-x"]', "control.allow_users[0]", "no user 'no-such-user-x'"),
    ('allow_groups = [1, "no-such-group-x"]', "control.allow_groups[1]", "no group"),
    ('allow_users = "nobody"', "control.allow_users", "expected a list"),
    ("allow_users = [-1]", "control.allow_users[0]", "id >= 0"),
    ("allow_users = [true]", "control.allow_users[0]", "expected a user name"),
    ('allow_user = ["nobody"]', "control.allow_user", "allow_users"),
])
def test_config_allow_list_errors_name_the_key(tmp_path: Path, line: str, where: str,
                                               text: str) -> None:
    with pytest.raises(InputError) as e:
        load_config(_cfg(tmp_path, line))
    msg = str(e.value)
    assert where in msg and text in msg and "\n" not in msg, msg


def test_when_full_the_longest_idle_client_makes_room() -> None:
    """Every slot held by clients that asked once and then sat idle: a new client evicts the
    one idle longest (which gets a 'busy' line), not the other way round."""
    import shutil
    import time

    from servo_rt.daemon.server import IDLE_EVICT_S

    d = Path(tempfile.mkdtemp(prefix="srt-", dir="/tmp"))
    srv = serve(d / "ctl.sock", max_clients=3)
    held = []
    try:
        for i in range(3):
            c = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            c.settimeout(10)
            c.connect(str(d / "ctl.sock"))
            c.sendall(b'{"id": %d, "cmd": "ping"}\n' % i)
            f = c.makefile("rb")
            assert json.loads(f.readline())["ok"]
            held.append((c, f))
            time.sleep(0.01)
        time.sleep(IDLE_EVICT_S * 1.5)
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as b:
            b.settimeout(10)
            b.connect(str(d / "ctl.sock"))
            b.sendall(PING)
            new = json.loads(b.makefile("rb").readline())
        first = json.loads(held[0][1].readline())
        assert held[0][1].readline() == b""       # closed after its line
        held[1][0].sendall(b'{"id": 11, "cmd": "ping"}\n')
        second = json.loads(held[1][1].readline())
    finally:
        for c, _ in held:
            c.close()
        srv.stop()
        shutil.rmtree(d, ignore_errors=True)
    assert new["ok"] and new["id"] == 1
    assert first["error"]["code"] == P.E_BUSY and "idle" in first["error"]["message"]
    assert second["ok"] and second["id"] == 11
