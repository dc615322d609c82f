#!/usr/bin/env python3
"""Run processes inside one private network namespace (loopback only, multicast routed to lo).

A python-can ``udp_multicast`` bus must never be opened in the machine's root network namespace
(docs/CONTRIBUTING-helpers.md). This module makes a throw-away namespace whose only interface is
``lo`` (up, multicast on, ``224.0.0.0/4`` routed to it), starts processes in it, and tears it all
down again: nothing sent in it can leave the machine.

Library use (stdlib only; pytest fixtures, e2e tests)::

    import sys; sys.path.insert(0, "<repo>/hil")
    from netns import NetNamespace, UDP_MULTICAST_CHANNEL

    with NetNamespace() as ns:
        plant = ns.popen(["servo-rt", "plant", "--interface", "udp_multicast",
                          "--channel", UDP_MULTICAST_CHANNEL], stdout=subprocess.PIPE)
        result = ns.run(["servo-rt", "ctl", "status"], timeout=30, capture_output=True)
        with ns.inside():                 # this thread's *new* sockets are in the namespace
            bus = can.Bus(interface="udp_multicast", channel=UDP_MULTICAST_CHANNEL)
    # here every process started with popen/run is gone, and so is the namespace

CLI::

    python hil/netns.py [--bg 'CMD ...']... [--timeout S] -- COMMAND [ARG...]

starts each ``--bg`` command (a shell string) in the background, runs COMMAND in the foreground,
then stops the background commands (SIGTERM, then SIGKILL after --grace seconds) and exits with
COMMAND's status (124 on --timeout). With no COMMAND it runs an interactive ``$SHELL``.

Needs root (``unshare --net``, ``nsenter``, ``ip`` from util-linux and iproute2). Cleanup is
guaranteed in three layers: ``close()``/``__exit__`` stops every tracked process group; an
``atexit`` hook does the same if the interpreter exits with the namespace still open; and a small
holder process, which owns the namespace, kills every process left in it as soon as its parent
dies (even by SIGKILL), so the namespace cannot outlive the test run.

Use the IPv4 group (``UDP_MULTICAST_CHANNEL`` = python-can's ``DEFAULT_GROUP_IPv4``). python-can's
default channel is its IPv6 group, which does not loop back over ``lo`` in such a namespace
(the join finds no route), so frames sent on it are never received.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import ctypes
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

__all__ = [
    "UDP_MULTICAST_CHANNEL",
    "NetNamespace",
    "NetnsError",
    "netns_available",
    "terminate",
]

#: python-can's UdpMulticastBus.DEFAULT_GROUP_IPv4; use it as the channel inside a namespace.
UDP_MULTICAST_CHANNEL = "239.74.163.2"

CLONE_NEWNET = 0x40000000

# Commands run by the holder, inside the new namespace, before it reports ready.
_SETUP_COMMANDS: tuple[tuple[str, ...], ...] = (
    ("ip", "link", "set", "lo", "up"),
    ("ip", "link", "set", "lo", "multicast", "on"),
    ("ip", "route", "add", "224.0.0.0/4", "dev", "lo"),
)

# The holder owns the namespace. It is started as `unshare --net python -c HOLDER`, so it is the
# first process inside. It sets up lo, prints "ready <ns inode>", then blocks reading stdin (a
# pipe from its parent). At EOF (parent closed it, or parent died) or on SIGTERM it kills every
# other process in the namespace (SIGTERM, then SIGKILL after GRACE s) and exits.
_HOLDER = r"""
import os, signal, subprocess, sys, time
grace = float(sys.argv[1]); cmds = [c.split("\x1f") for c in sys.argv[2:]]
signal.signal(signal.SIGINT, signal.SIG_IGN)
def on_term(*_):
    raise EOFError
signal.signal(signal.SIGTERM, on_term)
for c in cmds:
    r = subprocess.run(c, capture_output=True, text=True)
    if r.returncode:
        sys.stdout.write("error %s: %s\n" % (" ".join(c), (r.stderr or r.stdout).strip()))
        sys.stdout.flush(); sys.exit(1)
me = os.getpid(); ino = os.stat("/proc/self/ns/net").st_ino
sys.stdout.write("ready %d\n" % ino); sys.stdout.flush()
def others():
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit() and int(d) != me:
            try:
                if os.stat("/proc/%s/ns/net" % d).st_ino == ino: out.append(int(d))
            except OSError: pass
    return out
try:
    while os.read(0, 4096): pass
except (EOFError, OSError): pass
signal.signal(signal.SIGTERM, signal.SIG_IGN)
left = others()
for p in left:
    try: os.kill(p, signal.SIGTERM)
    except OSError: pass
end = time.monotonic() + grace
while left and time.monotonic() < end:
    time.sleep(0.05); left = others()
for p in left:
    try: os.kill(p, signal.SIGKILL)
    except OSError: pass
"""


class NetnsError(RuntimeError):
    """The namespace could not be created or used (not root, tool missing, set-up failed)."""


def netns_available() -> tuple[bool, str]:
    """(True, "") if a namespace can be made here, else (False, reason) -- for pytest skips."""
    if os.geteuid() != 0:
        return False, "needs root to create a network namespace (unshare --net)"
    missing = [t for t in ("unshare", "nsenter", "ip") if shutil.which(t) is None]
    if missing:
        return False, "missing tools: " + ", ".join(missing) + " (util-linux, iproute2)"
    return True, ""


def terminate(proc: subprocess.Popen[Any], grace: float = 3.0) -> int | None:
    """Stop ``proc`` and its process group: SIGTERM, wait ``grace`` s, then SIGKILL.

    Returns its exit status (negative signal number if killed). Safe to call twice.
    """
    if proc.poll() is None:
        _signal_group(proc, signal.SIGTERM)
        try:
            proc.wait(grace)
        except subprocess.TimeoutExpired:
            _signal_group(proc, signal.SIGKILL)
            proc.wait()
    else:
        # The leader is gone; its group may still hold children.
        _signal_group(proc, signal.SIGKILL)
    return proc.returncode


def _signal_group(proc: subprocess.Popen[Any], sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)  # popen() makes every process a group leader
    except (ProcessLookupError, PermissionError):
        with contextlib.suppress(ProcessLookupError):
            if proc.returncode is None:
                proc.send_signal(sig)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(None, use_errno=True)


def _setns(fd: int) -> None:
    if _libc().setns(fd, CLONE_NEWNET) != 0:
        err = ctypes.get_errno()
        raise NetnsError(f"setns(CLONE_NEWNET) failed: {os.strerror(err)}")


_OPEN: weakref.WeakSet[NetNamespace] = weakref.WeakSet()
_ATEXIT_LOCK = threading.Lock()
_ATEXIT_REGISTERED: list[bool] = []


def _close_all_at_exit() -> None:
    for ns in list(_OPEN):
        with contextlib.suppress(Exception):
            ns.close()


class NetNamespace:
    """A private network namespace with only ``lo`` (up, multicast, 224.0.0.0/4 -> lo).

    ``grace``: seconds between SIGTERM and SIGKILL when stopping processes.
    ``env``: extra environment for every process started in the namespace.
    """

    def __init__(self, *, grace: float = 3.0, env: Mapping[str, str] | None = None) -> None:
        self.grace = grace
        self.env = dict(env or {})
        self._holder: subprocess.Popen[bytes] | None = None
        self._ns_fd: int | None = None
        self._procs: list[subprocess.Popen[Any]] = []
        self._lock = threading.Lock()
        self.inode: int | None = None

    # -- life cycle ---------------------------------------------------------------------------
    def __enter__(self) -> NetNamespace:  # noqa: PYI034 (hil/ runs on python3 >= 3.9)
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Create the namespace (idempotent). Raises NetnsError with the reason on failure."""
        if self._holder is not None:
            return
        ok, why = netns_available()
        if not ok:
            raise NetnsError(f"cannot create a private network namespace: {why}")
        args = [
            "unshare", "--net", "--", sys.executable, "-I", "-c", _HOLDER, str(self.grace),
            *("\x1f".join(c) for c in _SETUP_COMMANDS),
        ]
        holder = subprocess.Popen(
            args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            start_new_session=True,
        )
        assert holder.stdout is not None
        line = holder.stdout.readline().decode(errors="replace").strip()
        if not line.startswith("ready "):
            holder.kill()
            _, err = holder.communicate()
            msg = line or err.decode(errors="replace").strip() or f"exit {holder.returncode}"
            raise NetnsError(f"network namespace set-up failed: {msg}")
        self.inode = int(line.split()[1])
        self._holder = holder
        try:
            self._ns_fd = os.open(f"/proc/{holder.pid}/ns/net", os.O_RDONLY | os.O_CLOEXEC)
            if os.fstat(self._ns_fd).st_ino != self.inode:
                raise NetnsError("network namespace holder vanished during set-up")
        except BaseException:
            self.close()
            raise
        with _ATEXIT_LOCK:
            if not _ATEXIT_REGISTERED:
                atexit.register(_close_all_at_exit)
                _ATEXIT_REGISTERED.append(True)
        _OPEN.add(self)

    def close(self) -> None:
        """Stop every process started here, then the namespace. Idempotent, never raises."""
        with self._lock:
            procs, self._procs = self._procs, []
        for p in reversed(procs):
            with contextlib.suppress(Exception):
                terminate(p, self.grace)
        holder, self._holder = self._holder, None
        if holder is not None:
            with contextlib.suppress(Exception):
                assert holder.stdin is not None
                holder.stdin.close()  # EOF: holder sweeps any straggler in the namespace
            try:
                holder.wait(self.grace + 5)
            except subprocess.TimeoutExpired:
                holder.kill()
                holder.wait()
            for f in (holder.stdout, holder.stderr):
                if f is not None:
                    f.close()
        if self._ns_fd is not None:
            os.close(self._ns_fd)
            self._ns_fd = None
        _OPEN.discard(self)

    @property
    def active(self) -> bool:
        return self._holder is not None and self._holder.poll() is None

    @property
    def path(self) -> str:
        """``/proc/<holder>/ns/net``: for ``nsenter --net=PATH`` from other tools/shells."""
        return f"/proc/{self._require().pid}/ns/net"

    def _require(self) -> subprocess.Popen[bytes]:
        if self._holder is None or self._holder.poll() is not None:
            raise NetnsError("the network namespace is not open (use `with NetNamespace() as ns`)")
        return self._holder

    # -- running things -----------------------------------------------------------------------
    def wrap(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed with ``nsenter --net=PATH --`` (the PATH of the holder)."""
        return ["nsenter", f"--net={self.path}", "--", *argv]

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` in the namespace (own process group), tracked for cleanup.

        Takes subprocess.Popen's keyword arguments; ``env`` is merged over os.environ and the
        namespace's ``env``. Stop it early with ``ns.stop(proc)``.
        """
        self._require()
        assert self._ns_fd is not None
        if isinstance(argv, (str, bytes)):
            raise TypeError("argv must be a list of strings (use ['sh', '-c', CMD] for a shell)")
        env = {**os.environ, **self.env, **(kwargs.pop("env", None) or {})}
        kwargs.setdefault("start_new_session", True)
        pass_fds = tuple(kwargs.pop("pass_fds", ())) + (self._ns_fd,)
        # nsenter opens /proc/self/fd/N, the fd we hold: no race with PID reuse of the holder.
        cmd = ["nsenter", f"--net=/proc/self/fd/{self._ns_fd}", "--", *argv]
        proc = subprocess.Popen(cmd, env=env, pass_fds=pass_fds, **kwargs)
        with self._lock:
            self._procs.append(proc)
        self._wait_entered(proc)
        return proc

    def _wait_entered(self, proc: subprocess.Popen[Any], bound: float = 60.0) -> None:
        """Return once ``proc`` is inside the namespace (nsenter has run setns) or has exited.

        Until then it is in the caller's namespace, where the holder's sweep cannot see it: an
        owner killed in that window would leave it running outside any namespace."""
        deadline = time.monotonic() + bound
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                if os.stat(f"/proc/{proc.pid}/ns/net").st_ino == self.inode:
                    return
            except OSError:
                return      # gone (reaped by someone else)
            time.sleep(0.001)

    def run(
        self, argv: Sequence[str], *, timeout: float | None = None, check: bool = False,
        input: str | bytes | None = None, **kwargs: Any,
    ) -> subprocess.CompletedProcess[Any]:
        """Like subprocess.run, in the namespace. On timeout the process group is killed and
        subprocess.TimeoutExpired is raised."""
        if input is not None:
            kwargs["stdin"] = subprocess.PIPE
        if kwargs.pop("capture_output", False):
            kwargs["stdout"] = kwargs["stderr"] = subprocess.PIPE
        proc = self.popen(argv, **kwargs)
        try:
            out, err = proc.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired:
            terminate(proc, self.grace)
            raise
        finally:
            self.forget(proc)
        result = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
        if check:
            result.check_returncode()
        return result

    def stop(self, proc: subprocess.Popen[Any], grace: float | None = None) -> int | None:
        """Terminate one process started by popen() (SIGTERM, then SIGKILL); its exit status."""
        rc = terminate(proc, self.grace if grace is None else grace)
        self.forget(proc)
        return rc

    def forget(self, proc: subprocess.Popen[Any]) -> None:
        with self._lock:
            if proc in self._procs:
                self._procs.remove(proc)

    @contextlib.contextmanager
    def inside(self) -> Iterator[None]:
        """Move the *calling thread* into the namespace for the ``with`` block.

        Sockets created in the block (e.g. ``can.Bus(interface="udp_multicast", ...)``) belong
        to the namespace for their whole life, also after the block ends. Threads started in the
        block inherit the namespace.
        """
        self._require()
        assert self._ns_fd is not None
        own = os.open("/proc/thread-self/ns/net", os.O_RDONLY | os.O_CLOEXEC)
        try:
            _setns(self._ns_fd)
            try:
                yield
            finally:
                _setns(own)
        finally:
            os.close(own)


# -- CLI --------------------------------------------------------------------------------------
def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="netns.py",
        description="Run commands in one private network namespace (lo only, multicast on lo).",
        epilog="Example: netns.py --bg 'servo-rt plant --interface udp_multicast "
        f"--channel {UDP_MULTICAST_CHANNEL}' -- pytest tests/e2e",
    )
    ap.add_argument("--bg", action="append", default=[], metavar="CMD",
                    help="shell command to start in the background first (repeatable)")
    ap.add_argument("--bg-delay", type=float, default=0.0, metavar="S",
                    help="seconds to wait after starting the background commands")
    ap.add_argument("--timeout", type=float, default=None, metavar="S",
                    help="kill COMMAND after S seconds (exit status 124)")
    ap.add_argument("--grace", type=float, default=3.0, metavar="S",
                    help="seconds between SIGTERM and SIGKILL when stopping (default 3)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG...]")
    args = ap.parse_args(argv)
    command = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        command = [os.environ.get("SHELL", "/bin/sh")]

    def on_signal(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, on_signal)
    try:
        with NetNamespace(grace=args.grace) as ns:
            bg = [ns.popen(["sh", "-c", c]) for c in args.bg]
            if args.bg_delay:
                time.sleep(args.bg_delay)
            for c, p in zip(args.bg, bg):
                if p.poll() is not None:
                    print(f"netns.py: background command exited early ({p.returncode}): {c}",
                          file=sys.stderr)
            try:
                interactive = sys.stdin.isatty() and len(command) == 1 and not args.bg
                kw: dict[str, Any] = {"start_new_session": not interactive}
                return ns.run(command, timeout=args.timeout, **kw).returncode
            except subprocess.TimeoutExpired:
                print(f"netns.py: timed out after {args.timeout} s: {' '.join(command)}",
                      file=sys.stderr)
                return 124
            except FileNotFoundError as e:
                print(f"netns.py: {e}", file=sys.stderr)
                return 127
    except NetnsError as e:
        print(f"netns.py: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
