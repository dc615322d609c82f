"""``servo-rt netns``: run commands in a private network namespace (loopback only), the one
the demo makes for udp_multicast; for running the simulated drive and the daemon by hand on a
machine without kernel CAN. Needs root. The control socket is a Unix socket: ``servo-rt ctl``
reaches the daemon from outside the namespace."""
from __future__ import annotations

import argparse
import os
import shlex
import subprocess
import sys

from servo_rt.errors import InputError
from servo_rt.inputs import non_negative

EXAMPLE = ("servo-rt netns --bg 'servo-rt plant --interface udp_multicast --channel "
           "239.74.163.2' -- servo-rt run")


def script(background: list[str], delay: float) -> str:
    """sh: start the background commands, wait ``delay`` s, run "$@" in the foreground; when
    it ends (or on SIGTERM/SIGINT), stop the background commands; its exit status."""
    lines = ["pids=''"]
    lines += [f"( {cmd} ) & pids=\"$pids $!\"" for cmd in background]
    lines += [
        "stop() { [ -n \"$pids\" ] && kill $pids 2>/dev/null; wait; }",
        "trap 'stop; exit 130' INT TERM",
        f"sleep {delay:g}" if background and delay > 0 else ":",
        "\"$@\" & main=$!",
        "wait $main; rc=$?",
        "stop",
        "exit $rc",
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from servo_rt.bus.netns import netns_available, netns_command

    command = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command:
        raise InputError(f"COMMAND: give the command to run after --, e.g. {EXAMPLE}")
    non_negative("--bg-delay", args.bg_delay)
    for cmd in args.bg:
        if not cmd.strip():
            raise InputError("--bg: empty command")
        try:
            shlex.split(cmd)
        except ValueError as exc:
            raise InputError(f"--bg {cmd!r}: {exc}") from None
    why = netns_available()
    if why is not None:
        print(f"servo-rt netns: {why}", file=sys.stderr)
        return 2
    argv = ["sh", "-c", script(args.bg, args.bg_delay), "sh", *command]
    # `servo-rt` inside is this installation's, also when its bin folder is not on PATH
    env = {**os.environ, "PATH": os.pathsep.join([os.path.dirname(sys.executable),
                                                  os.environ.get("PATH", "")])}
    try:
        return subprocess.run(netns_command(argv), check=False, env=env).returncode
    except KeyboardInterrupt:
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("netns", help="run commands in a private network namespace "
                       "(udp_multicast without kernel CAN)",
                       description="Run COMMAND (and --bg commands beside it) in a fresh "
                       "private network namespace that has only loopback, with multicast on "
                       "it: python-can's udp_multicast works there and no frame can leave "
                       "the machine. The namespace ends with COMMAND (the --bg commands are "
                       "stopped). Needs root.",
                       epilog=f"Example: {EXAMPLE}  (then, from any shell: servo-rt ctl "
                       "--socket /tmp/servo-rt-sim.sock enable)")
    p.add_argument("--bg", action="append", default=[], metavar="CMD",
                   help="shell command to start in the background first (repeatable), e.g. "
                   "the simulated drive")
    p.add_argument("--bg-delay", type=float, default=1.0, metavar="S",
                   help="s to wait after starting the --bg commands (default 1)")
    p.add_argument("command", nargs=argparse.REMAINDER, help="-- COMMAND [ARG...]")
    p.set_defaults(func=run)
