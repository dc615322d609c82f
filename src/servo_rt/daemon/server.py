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
"""
from __future__ import annotations

import contextlib
import errno
import grp
import logging
import os
import selectors
import socket
import stat
import threading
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
    inbuf: bytearray = field(default_factory=bytearray)
    outbuf: bytearray = field(default_factory=bytearray)
    discarding: bool = False        # inside an oversized line: drop until its newline
    sub: _Subscription | None = None
    requests: int = 0


class ControlServer:
    """Serves ``controller`` on the Unix socket ``path``; :meth:`start` / :meth:`stop`."""

    def __init__(self, controller: Controller, path: str | os.PathLike[str], *,
                 mode: int = 0o660, group: str = "", max_line_bytes: int = 1 << 20,
                 max_clients: int = 16, max_out_bytes: int = 8 << 20,
                 telemetry_period_s: float = 0.02) -> None:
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
            sock.listen(16)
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
                events = self._sel.select(self.telemetry_period_s if subs else 1.0)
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
            if len(self._conns) >= self.max_clients:
                self._reap()
            if len(self._conns) >= self.max_clients:
                with contextlib.suppress(OSError):
                    sock.send(P.error_reply(None, P.E_BUSY,
                                            f"too many clients (max {self.max_clients})"))
                sock.close()
                continue
            self._counter += 1
            conn = _Conn(sock, self._counter)
            self._conns[conn.n] = conn
            self._sel.register(sock, selectors.EVENT_READ, conn)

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
        if conn.inbuf and not conn.discarding:
            log.info("client %d: %s with %d bytes of an unfinished line (dropped)", conn.n, why,
                     len(conn.inbuf))
        if self._sel is not None:
            with contextlib.suppress(Exception):
                self._sel.unregister(conn.sock)
        conn.sock.close()

    def _on_readable(self, conn: _Conn) -> None:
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
        start = 0
        while conn.n in self._conns:
            nl = data.find(b"\n", start)
            if nl < 0:
                break
            chunk = data[start:nl]
            start = nl + 1
            if conn.discarding:
                conn.discarding = False      # the oversized line ends here; already answered
                continue
            if len(conn.inbuf) + len(chunk) > self.max_line:
                conn.inbuf.clear()
                self._reply_error(conn, None, P.E_TOO_LONG,
                                  f"request line longer than {self.max_line} bytes")
                continue
            conn.inbuf += chunk
            line = bytes(conn.inbuf)
            conn.inbuf.clear()
            self._handle_line(conn, line)
        rest = data[start:]
        if rest and conn.n in self._conns:
            if conn.discarding:
                return
            if len(conn.inbuf) + len(rest) > self.max_line:
                conn.inbuf.clear()
                conn.discarding = True
                self._reply_error(conn, None, P.E_TOO_LONG,
                                  f"request line longer than {self.max_line} bytes "
                                  "(ignored up to its newline)")
            else:
                conn.inbuf += rest

    # ---- requests --------------------------------------------------------------------------
    def _handle_line(self, conn: _Conn, line: bytes) -> None:
        line = line.rstrip(b"\r")
        if not line.strip():
            return
        conn.requests += 1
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
        want = selectors.EVENT_READ | (selectors.EVENT_WRITE if conn.outbuf else 0)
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
