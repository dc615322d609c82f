"""The control server: a Unix-domain stream socket, line-delimited JSON, on its own thread.

* One thread runs a :mod:`selectors` loop over the listening socket, the clients and a wake-up
  pipe; it never runs on (or blocks) the loop thread.
* Every line is parsed and checked completely (servo_rt.daemon.protocol) before the
  :class:`~servo_rt.daemon.controller.Controller` sees it, so a bad request (malformed JSON,
  unknown command, wrong type, oversized line, NaN / T <= 0 / out-of-limit waypoints) gets an
  error reply naming the problem and never reaches the running motion.
* A client that disconnects mid-line loses that line, nothing else; a client that does not read
  its replies is disconnected once its output exceeds ``max_out_bytes``; telemetry to a slow
  subscriber is dropped (and counted), never queued without bound.
* The socket file gets ``mode`` (0660) right after bind; a stale socket file (nobody listening)
  is replaced, a live one or any other file is an error. There is no network listener.
* On Linux the peer's credentials (SO_PEERCRED) are checked on accept: the daemon's own user,
  root, and the users and groups of ``[control] allow_users`` / ``allow_groups`` may connect;
  anyone else gets one ``permission`` error line, is closed, and is logged (at most a line a
  second, with the count of the others).
* When all ``max_clients`` slots are taken, the client idle longest (at least
  ``IDLE_EVICT_S``, no subscription) is closed with a ``busy`` line to make room; otherwise the
  new one gets ``busy``.
* At most ``LINES_PER_ROUND`` lines of one client are handled before the others get their
  turn (a client pipelining thousands of requests does not starve the rest); meanwhile its
  socket is not read (the kernel's buffer holds it back).
"""
from __future__ import annotations

import contextlib
import errno
import grp
import logging
import os
import pwd
import selectors
import socket
import stat
import struct
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

from servo_rt.daemon import protocol as P
from servo_rt.daemon.controller import Controller
from servo_rt.daemon.state import CommandRefused
from servo_rt.daemon.telemetry import FIELDS
from servo_rt.errors import InputError

log = logging.getLogger("servo_rt.daemon.server")

_LISTEN = object()
_WAKE = object()
LINES_PER_ROUND = 32          # lines of one client handled before the next client's turn
BACKLOG = 128                 # listen() backlog; beyond it the kernel refuses at once (EAGAIN)
IDLE_EVICT_S = 0.2            # s: when full, a client idle this long makes room for a new one
STALL_EVICT_S = 1.0           # s: ... as does one whose replies have not moved for this long
REFUSAL_LOG_S = 1.0           # s, at most one log line per this for refused peers


@dataclass
class _Subscription:
    decimation: int
    fields: tuple[str, ...]
    cursor: int
    dropped: int = 0


@dataclass
class _Conn:
    sock: socket.socket
    n: int
    inbuf: bytearray = field(default_factory=bytearray)   # received, not yet handled
    outbuf: bytearray = field(default_factory=bytearray)
    discarding: bool = False        # inside an oversized line: drop until its newline
    held: bool = False              # lines left over from its round: not read meanwhile
    active: float = 0.0             # time.monotonic() of its last request
    drained: float = 0.0            # time.monotonic() its output last moved (or was empty)
    sub: _Subscription | None = None
    requests: int = 0


class ControlServer:
    """Serves ``controller`` on the Unix socket ``path``; :meth:`start` / :meth:`stop`."""

    def __init__(self, controller: Controller, path: str | os.PathLike[str], *,
                 mode: int = 0o660, group: str = "", max_line_bytes: int = 1 << 20,
                 max_clients: int = 16, max_out_bytes: int = 8 << 20,
                 telemetry_period_s: float = 0.02, allow_users: tuple[int, ...] = (),
                 allow_groups: tuple[int, ...] = ()) -> None:
        self.controller = controller
        self.path = str(path)
        self.mode = mode
        self.group = group
        self.max_line = int(max_line_bytes)
        self.max_clients = int(max_clients)
        self.max_out = int(max_out_bytes)
        self.telemetry_period_s = float(telemetry_period_s)
        self._sel: selectors.BaseSelector | None = None
        self._listener: socket.socket | None = None
        self._wake_r = self._wake_w = -1
        self._thread: threading.Thread | None = None
        self._stopping = False
        self._conns: dict[int, _Conn] = {}
        self._counter = 0
        self.errors_replied = 0     # error replies sent (for tests and status)
        self.error: BaseException | None = None
        self.allow_users = frozenset({0, os.geteuid(), *allow_users})
        self.allow_groups = frozenset(allow_groups)
        self._peer_ok: dict[tuple[int, int], bool] = {}
        self.refused = 0            # peers refused by their credentials
        self._refused_unlogged = 0
        self._refusal_logged = -REFUSAL_LOG_S
        self._backlog: set[int] = set()   # clients with lines left over from their round

    # ---- life cycle ------------------------------------------------------------------------
    def start(self) -> None:
        self._listener = self._bind()
        self._sel = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._sel.register(self._listener, selectors.EVENT_READ, _LISTEN)
        self._sel.register(self._wake_r, selectors.EVENT_READ, _WAKE)
        self._thread = threading.Thread(target=self._run, name="servo-rt-control", daemon=True)
        self._thread.start()
        log.info("control socket %s (mode 0o%o)", self.path, self.mode)

    def stop(self, timeout: float = 5.0) -> None:
        self._stopping = True
        if self._wake_w >= 0:
            with contextlib.suppress(OSError):
                os.write(self._wake_w, b"x")
        if self._thread is not None:
            self._thread.join(timeout)
        self._close_all()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def clients(self) -> int:
        return len(self._conns)

    def _bind(self) -> socket.socket:
        path = Path(self.path)
        if path.exists() or path.is_symlink():
            st = os.lstat(path)
            if not stat.S_ISSOCK(st.st_mode):
                raise InputError(f"control socket {self.path}: exists and is not a socket")
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                probe.connect(self.path)
            except (ConnectionRefusedError, FileNotFoundError):
                path.unlink(missing_ok=True)   # stale: nobody listens
            except OSError as exc:
                raise InputError(f"control socket {self.path}: {exc.strerror}") from None
            else:
                raise InputError(f"control socket {self.path}: another daemon is listening")
            finally:
                probe.close()
        if not path.parent.is_dir():
            raise InputError(f"control socket {self.path}: directory {path.parent} does not exist")
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            sock.bind(self.path)
            os.chmod(self.path, self.mode)
            if self.group:
                try:
                    gid = grp.getgrnam(self.group).gr_gid
                except KeyError:
                    raise InputError(f"control.group: no group {self.group!r}") from None
                os.chown(self.path, -1, gid)
            sock.listen(BACKLOG)
            sock.setblocking(False)
        except OSError as exc:
            sock.close()
            raise InputError(f"control socket {self.path}: {exc.strerror or exc}") from None
        except InputError:
            sock.close()
            raise
        return sock

    def _close_all(self) -> None:
        for conn in list(self._conns.values()):
            self._drop(conn, "server stopping")
        if self._sel is not None:
            with contextlib.suppress(Exception):
                self._sel.close()
            self._sel = None
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)
        for fd in (self._wake_r, self._wake_w):
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._wake_r = self._wake_w = -1

    # ---- the selector loop -----------------------------------------------------------------
    def _run(self) -> None:
        assert self._sel is not None
        try:
            while not self._stopping:
                subs = any(c.sub is not None for c in self._conns.values())
                wait = 0.0 if self._backlog else self.telemetry_period_s if subs else 1.0
                events = self._sel.select(wait)
                for key, mask in events:
                    if key.data is _LISTEN:
                        self._accept()
                    elif key.data is _WAKE:
                        with contextlib.suppress(OSError):
                            os.read(self._wake_r, 4096)
                    else:
                        conn: _Conn = key.data
                        if mask & selectors.EVENT_READ:
                            self._on_readable(conn)
                        if mask & selectors.EVENT_WRITE and conn.n in self._conns:
                            self._flush(conn)
                for n in list(self._backlog):
                    if n in self._conns:
                        self._handle_lines(self._conns[n])
                    else:
                        self._backlog.discard(n)
                if subs:
                    self._pump_telemetry()
        except BaseException as exc:
            self.error = exc
            log.exception("control server stopped by an exception")

    def _accept(self) -> None:
        assert self._listener is not None and self._sel is not None
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("accept failed: %s", exc)
                return
            sock.setblocking(False)
            if not self._peer_allowed(sock):
                continue
            if len(self._conns) >= self.max_clients:
                self._reap()
            if len(self._conns) >= self.max_clients:
                self._evict_idle()
            if len(self._conns) >= self.max_clients:
                with contextlib.suppress(OSError):
                    sock.send(P.error_reply(None, P.E_BUSY,
                                            f"too many clients (max {self.max_clients})"))
                sock.close()
                continue
            self._counter += 1
            now = time.monotonic()
            conn = _Conn(sock, self._counter, active=now, drained=now)
            self._conns[conn.n] = conn
            self._sel.register(sock, selectors.EVENT_READ, conn)

    def _peer_allowed(self, sock: socket.socket) -> bool:
        """SO_PEERCRED (Linux) against the allow-list; a refused peer gets one error line and
        is closed. Where the option does not exist the socket file's mode is the check."""
        opt = getattr(socket, "SO_PEERCRED", None)
        if opt is None:
            return True
        try:
            pid, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, opt,
                                                                struct.calcsize("3i")))
        except OSError as exc:
            log.warning("control socket: cannot read the peer's credentials (%s): refused", exc)
            sock.close()
            return False
        ok = self._peer_ok.get((uid, gid))
        if ok is None:
            ok = self._peer_ok[(uid, gid)] = self._allowed(uid, gid)
        if ok:
            return True
        name = _user_name(uid)
        self.refused += 1
        with contextlib.suppress(OSError):
            sock.send(P.error_reply(None, P.E_PERMISSION,
                                    f"user {name} (uid {uid}) may not use this control socket "
                                    "(allowed: the daemon's user, root, [control] allow_users "
                                    "and allow_groups)"))
        sock.close()
        now = time.monotonic()
        if now - self._refusal_logged >= REFUSAL_LOG_S:
            more = f" ({self._refused_unlogged} more refused since the last line)" \
                if self._refused_unlogged else ""
            log.warning("control socket: refused user %s (uid %d, gid %d, pid %d): not the "
                        "daemon's user, not root, not in [control] allow_users / allow_groups%s",
                        name, uid, gid, pid, more)
            self._refusal_logged = now
            self._refused_unlogged = 0
        else:
            self._refused_unlogged += 1
        return False

    def _allowed(self, uid: int, gid: int) -> bool:
        if uid in self.allow_users or gid in self.allow_groups:
            return True
        if not self.allow_groups:
            return False
        try:
            groups = os.getgrouplist(pwd.getpwuid(uid).pw_name, gid)
        except (KeyError, OSError):
            return False
        return any(g in self.allow_groups for g in groups)

    def _evict_idle(self) -> None:
        """All slots taken: a client that does not read its replies (none of them moved for
        STALL_EVICT_S), else the one idle longest (at least IDLE_EVICT_S, nothing pending)
        is closed with a 'busy' line, so that a flood of connections that stay open cannot
        lock every other client out. Subscribers are kept."""
        now = time.monotonic()
        conns = [c for c in self._conns.values() if c.sub is None]
        stalled = [c for c in conns if c.outbuf and now - c.drained >= STALL_EVICT_S]
        idle = [c for c in conns if not c.held and not c.inbuf and not c.outbuf
                and now - c.active >= IDLE_EVICT_S]
        if stalled:
            c = min(stalled, key=lambda x: x.drained)
            why = f"not reading its replies for {now - c.drained:.1f} s"
        elif idle:
            c = min(idle, key=lambda x: x.active)
            why = f"idle for {now - c.active:.1f} s"
        else:
            return
        with contextlib.suppress(OSError):
            c.sock.send(P.error_reply(None, P.E_BUSY, f"closed to make room for a new client "
                                      f"(max {self.max_clients}): {why}"))
        self._drop(c, f"evicted for a new client: {why}")

    def _reap(self) -> None:
        """Read what the clients have sent so far, so that those already gone are dropped
        (a burst of short-lived clients must not lock out the next one)."""
        for conn in list(self._conns.values()):
            for _ in range(4):
                if conn.n not in self._conns:
                    break
                try:
                    pending = conn.sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop(conn, "gone")
                    break
                if not pending:
                    self._drop(conn, "disconnected")
                    break
                self._on_readable(conn)

    def _drop(self, conn: _Conn, why: str) -> None:
        if self._conns.pop(conn.n, None) is None:
            return
        self._backlog.discard(conn.n)
        if conn.inbuf and not conn.discarding:
            log.info("client %d: %s with %d bytes of an unfinished line (dropped)", conn.n, why,
                     len(conn.inbuf))
        if self._sel is not None:
            with contextlib.suppress(Exception):
                self._sel.unregister(conn.sock)
        conn.sock.close()

    def _on_readable(self, conn: _Conn) -> None:
        if conn.held:
            return
        try:
            data = conn.sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._drop(conn, f"receive failed ({exc.strerror})")
            return
        if not data:
            self._drop(conn, "disconnected")
            return
        conn.inbuf += data
        self._handle_lines(conn)

    def _handle_lines(self, conn: _Conn) -> None:
        """Up to LINES_PER_ROUND complete lines of ``conn``; lines left over put it in the
        backlog (its socket is not read until they are handled)."""
        buf = conn.inbuf
        handled = 0
        while conn.n in self._conns:
            nl = buf.find(b"\n")
            if conn.discarding:
                if nl < 0:
                    buf.clear()
                    break
                del buf[:nl + 1]
                conn.discarding = False      # the oversized line ends here; already answered
                continue
            if nl < 0:
                if len(buf) > self.max_line:
                    buf.clear()
                    conn.discarding = True
                    self._reply_error(conn, None, P.E_TOO_LONG,
                                      f"request line longer than {self.max_line} bytes "
                                      "(ignored up to its newline)")
                break
            if handled >= LINES_PER_ROUND:
                break
            line = bytes(buf[:nl])
            del buf[:nl + 1]
            handled += 1
            if nl > self.max_line:
                self._reply_error(conn, None, P.E_TOO_LONG,
                                  f"request line longer than {self.max_line} bytes")
                continue
            self._handle_line(conn, line)
        if conn.n not in self._conns:
            return
        held = not conn.discarding and buf.find(b"\n") >= 0
        if held != conn.held:
            conn.held = held
            if held:
                self._backlog.add(conn.n)
            else:
                self._backlog.discard(conn.n)
            self._set_events(conn)

    # ---- requests --------------------------------------------------------------------------
    def _handle_line(self, conn: _Conn, line: bytes) -> None:
        line = line.rstrip(b"\r")
        if not line.strip():
            return
        conn.requests += 1
        conn.active = time.monotonic()
        req_id: Any = None
        try:
            doc = P.decode_line(line)
            if isinstance(doc, dict):
                rid = doc.get("id")
                if rid is None or (isinstance(rid, (str, int)) and not isinstance(rid, bool)):
                    req_id = rid
            limits = self.controller.limits()
            only = next(iter(limits)) if len(limits) == 1 else None  # several: None = all
            req = P.parse_request(doc, limits, default_axis=only)
            result = self._dispatch(conn, req)
        except P.ProtocolError as exc:
            self._reply_error(conn, req_id, exc.code, exc.message)
            return
        except CommandRefused as exc:
            self._reply_error(conn, req_id, exc.code, str(exc))
            return
        except Exception as exc:
            log.exception("request %r failed", line[:200])
            self._reply_error(conn, req_id, P.E_INTERNAL, f"{type(exc).__name__}: {exc}")
            return
        self._send(conn, P.ok_reply(req.id, result))

    def _dispatch(self, conn: _Conn, req: P.Request) -> dict[str, Any]:
        c = self.controller
        cmd = req.cmd
        if cmd == "ping":
            return {"protocol": P.PROTOCOL_VERSION, "axes": list(c.limits())}
        if cmd == "status":
            st = dict(c.status())
            st["clients"] = len(self._conns)
            return st
        if cmd == "subscribe":
            ring = c.telemetry()
            if ring is None:
                raise CommandRefused("subscribe: this daemon records no telemetry", code="state")
            fields = req.fields if req.fields is not None else FIELDS
            bad = [f for f in fields if f not in FIELDS]
            if bad:
                raise P.ProtocolError(P.E_REQUEST, f"fields: unknown field {bad[0]!r} "
                                                   f"(fields: {', '.join(FIELDS)})")
            conn.sub = _Subscription(req.decimation, tuple(fields), ring.head)
            return {"decimation": req.decimation, "fields": list(fields)}
        if cmd == "unsubscribe":
            was = conn.sub is not None
            conn.sub = None
            return {"subscribed": was}
        if cmd in ("move", "append"):
            return getattr(c, cmd)(req.axis, req.waypoints, options=req.options,
                                   joints=req.joints)
        method = {"enable": c.enable, "disable": c.disable, "stop": c.stop,
                  "quick-stop": c.quick_stop, "fault-reset": c.fault_reset}[cmd]
        return method(req.axis)

    def _reply_error(self, conn: _Conn, req_id: Any, code: str, message: str) -> None:
        self.errors_replied += 1
        self._send(conn, P.error_reply(req_id, code, message))

    # ---- output ----------------------------------------------------------------------------
    def _send(self, conn: _Conn, data: bytes, droppable: bool = False) -> bool:
        if conn.n not in self._conns:
            return False
        if droppable and len(conn.outbuf) + len(data) > self.max_out // 2:
            return False
        if not conn.outbuf:
            conn.drained = time.monotonic()
        conn.outbuf += data
        if len(conn.outbuf) > self.max_out:
            self._drop(conn, f"not reading its replies ({len(conn.outbuf)} bytes pending)")
            return False
        self._flush(conn)
        return True

    def _flush(self, conn: _Conn) -> None:
        assert self._sel is not None
        while conn.outbuf:
            try:
                n = conn.sock.send(conn.outbuf)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno not in (errno.EPIPE, errno.ECONNRESET):
                    log.info("client %d: send failed: %s", conn.n, exc)
                self._drop(conn, "gone while we wrote")
                return
            del conn.outbuf[:n]
            if n:
                conn.drained = time.monotonic()
        self._set_events(conn)

    def _set_events(self, conn: _Conn) -> None:
        """Read unless its lines are held back; write while output is pending. (A held
        client with nothing to write stays registered for writing: the selector wants a
        non-empty mask, and its backlog is handled every round anyway.)"""
        assert self._sel is not None
        want = (0 if conn.held else selectors.EVENT_READ) | \
            (selectors.EVENT_WRITE if conn.outbuf or conn.held else 0)
        with contextlib.suppress(KeyError, ValueError):
            if self._sel.get_key(conn.sock).events != want:
                self._sel.modify(conn.sock, want, conn)

    def _pump_telemetry(self) -> None:
        ring = self.controller.telemetry()
        if ring is None:
            return
        for conn in list(self._conns.values()):
            sub = conn.sub
            if sub is None:
                continue
            cursor, samples, dropped = ring.read(sub.cursor, 1000, sub.decimation, sub.fields)
            sub.cursor = cursor
            sub.dropped += dropped
            if samples or dropped:
                if self._send(conn, P.telemetry_event(samples, sub.dropped), droppable=True):
                    sub.dropped = 0
                else:
                    sub.dropped += len(samples)


def _user_name(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def main(argv: list[str] | None = None) -> int:
    """``python -m servo_rt.daemon.server --fake PATH``: serve a FakeController (to try ctl)."""
    import argparse
    import time

    from servo_rt.daemon.controller import FakeController

    ap = argparse.ArgumentParser(prog="python -m servo_rt.daemon.server")
    ap.add_argument("path", help="socket path")
    ap.add_argument("--fake", action="store_true", required=True,
                    help="serve a fake controller (no drive)")
    args = ap.parse_args(argv)
    fake = FakeController()
    with ControlServer(fake, args.path):
        print(f"fake controller on {args.path}; Ctrl-C ends", flush=True)
        try:
            while True:
                time.sleep(0.05)
                fake.advance(100)
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
