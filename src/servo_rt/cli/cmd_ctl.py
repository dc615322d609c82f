"""``servo-rt ctl``: command-line client of the daemon's control socket.

    servo-rt ctl enable
    servo-rt ctl move 1.57:0.5 0:0.5                 # q:T pairs (rad, s), v a j unknown
    servo-rt ctl move 1.57,0,0,0,0.5                 # q,v,a,j,T; empty or "null" = unknown
    servo-rt ctl move --profile trapezoid --accel 20000 --no-ff 162:0.82   # Fig. 9 baseline
    servo-rt ctl append --file more.json             # a JSON list of waypoints
    servo-rt ctl move --joints j1,j2,j3 1,-1,0.5:0.8 0,0,0:0.8   # joint space: all together
    servo-rt ctl status [--json]
    servo-rt ctl subscribe --decimation 20 --count 10
    servo-rt ctl raw '{"cmd": "ping"}'

Positions are rad on the axis' configured side ([[axes]] side = "motor" or "link"), T in s.
The socket is --socket, else [control] socket of --config, else $SERVO_RT_SOCKET, else
/run/servo-rt/control.sock. Exit status: 0 ok, 1 error reply or no daemon, 2 bad arguments.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import input_file, positive, read_text

_NULLS = ("", "null", "none", "-", "?")


def parse_waypoint_arg(text: str, where: str) -> dict[str, Any]:
    """``q:T`` or ``q,v,a,j,T`` (empty / null = unknown) -> a waypoint object."""

    def num(s: str, name: str, required: bool) -> float | None:
        s = s.strip()
        if s.lower() in _NULLS:
            if required:
                raise InputError(f"{where}: {name} is required")
            return None
        try:
            v = float(s)
        except ValueError:
            raise InputError(f"{where}: {name}: not a number: {s!r}") from None
        if not math.isfinite(v):
            raise InputError(f"{where}: {name}: must be finite, got {s!r}")
        return v

    if ":" in text and "," not in text:
        q, _, T = text.partition(":")
        return {"q": num(q, "q", True), "T": num(T, "T", True)}
    parts = text.split(",")
    if len(parts) != 5:
        raise InputError(f"{where}: expected q:T or q,v,a,j,T, got {text!r}")
    names = ("q", "v", "a", "j", "T")
    return {n: num(p, n, n in ("q", "T")) for n, p in zip(names, parts)}


def parse_joint_waypoint_arg(text: str, n: int, where: str) -> dict[str, Any]:
    """``q1,q2,...:T`` (one position per joint, rad; one duration, s) -> a joint-space
    waypoint ``{"q": [..], "T": ..}``."""
    qs, sep, T = text.rpartition(":")
    if not sep:
        raise InputError(f"{where}: expected q1,q2,...:T (one position per joint), got {text!r}")
    parts = qs.split(",")
    if len(parts) != n:
        raise InputError(f"{where}: {len(parts)} positions for {n} joints")
    q = [parse_waypoint_arg(f"{x}:1", where)["q"] for x in parts]
    return {"q": q, "T": parse_waypoint_arg(f"0:{T}", where)["T"]}


def _waypoints(args: argparse.Namespace) -> list[Any]:
    wps: list[Any] = []
    if args.file:
        try:
            data = json.loads(read_text(args.file, "--file"))
        except json.JSONDecodeError as exc:
            raise InputError(f"--file {args.file}: line {exc.lineno}: {exc.msg}") from None
        if isinstance(data, dict) and "waypoints" in data:
            data = data["waypoints"]
        if not isinstance(data, list):
            raise InputError(f"--file {args.file}: expected a JSON list of waypoints")
        wps.extend(data)
    joints = _joints(args)
    for i, text in enumerate(args.waypoint or []):
        where = f"waypoint {i + 1} ({text!r})"
        wps.append(parse_joint_waypoint_arg(text, len(joints), where) if joints else
                   parse_waypoint_arg(text, where))
    if not wps:
        raise InputError("no waypoints: give q:T pairs, q,v,a,j,T tuples or --file")
    return wps


def socket_path(args: argparse.Namespace) -> str:
    if args.socket:
        sock = str(args.socket)
        if len(sock.encode()) > 107:
            raise InputError(f"--socket {sock}: path longer than a Unix socket allows "
                             "(107 bytes)")
        return sock
    if args.config:
        from servo_rt.daemon.config import load_config

        return load_config(input_file("--config", args.config)).control.socket
    from servo_rt.daemon.client import DEFAULT_SOCKET_ENV
    from servo_rt.daemon.config import DEFAULT_SOCKET

    return os.environ.get(DEFAULT_SOCKET_ENV) or DEFAULT_SOCKET


def _print_status(st: dict[str, Any]) -> None:
    fault = st.get("fault")
    line = f"state {st.get('state')}"
    if fault:
        line += f" ({fault.get('reason')}: {fault.get('detail')})"
    print(line)
    for name, ax in (st.get("axes") or {}).items():
        print(f"  {name}: position {ax.get('position')} rad, following error "
              f"{ax.get('following_error')} rad, queue {ax.get('queue_depth')}")
    loop = st.get("loop")
    if loop:
        print("  loop: " + ", ".join(f"{k} {v}" for k, v in loop.items()))


def _move_options(args: argparse.Namespace) -> dict[str, Any]:
    """The move options given on the command line (docs/control-protocol.md, Move options);
    the daemon checks them (e.g. accel without the trapezoid profile)."""
    opts: dict[str, Any] = {}
    if args.feedforward is not None:
        opts["feedforward"] = args.feedforward
    if args.more:
        opts["more"] = True
    for key in ("profile", "accel", "ramp"):
        if getattr(args, key, None) is not None:
            opts[key] = getattr(args, key)
    if getattr(args, "time_scale", False):
        opts["time_scale"] = True
    return opts


def _joints(args: argparse.Namespace) -> list[str]:
    spec = getattr(args, "joints", None)
    if not spec:
        return []
    names = [n.strip() for n in spec.split(",")]
    if not all(names):
        raise InputError(f"--joints: empty name in {spec!r}")
    if getattr(args, "axis", None):
        raise InputError("--joints and --axis: give one (--joints: a joint-space move)")
    return names


def check(args: argparse.Namespace) -> list[Any] | None:
    """The options of ``servo-rt ctl``, checked before the socket is opened; the waypoints of
    move/append."""
    positive("--timeout", args.timeout)
    cmd = args.ctl
    if cmd == "subscribe":
        if args.decimation < 1:
            raise InputError(f"--decimation: must be >= 1 (every n-th tick), got "
                             f"{args.decimation}")
        if args.count < 0:
            raise InputError(f"--count: must be >= 0 (0: no limit), got {args.count}")
        positive("--idle", args.idle)
        if args.fields is not None and not all(f.strip() for f in args.fields.split(",")):
            raise InputError(f"--fields: empty field name in {args.fields!r}")
    if cmd == "raw" and not args.line.strip():
        raise InputError("line: empty request (a JSON object, e.g. '{\"cmd\": \"ping\"}')")
    if cmd == "move" and args.accel is not None:
        positive("--accel", args.accel, "rad/s^2")
    if cmd == "move" and args.ramp is not None:
        positive("--ramp", args.ramp, "s")
    return _waypoints(args) if cmd in ("move", "append") else None


def run(args: argparse.Namespace) -> int:
    from servo_rt.daemon.client import ControlClient, ControlError

    waypoints = check(args)
    path = socket_path(args)
    try:
        with ControlClient(path, timeout=args.timeout) as c:
            cmd = args.ctl
            if cmd == "raw":
                c.send_line(args.line.encode())
                msg = c.read_message()
                if msg is None:
                    print("servo-rt ctl: no reply", file=sys.stderr)
                    return 1
                print(json.dumps(msg))
                return 0 if msg.get("ok", True) else 1
            if cmd == "subscribe":
                c.subscribe(args.decimation, args.fields.split(",") if args.fields else None)
                n = 0
                for ev in c.events(timeout=args.idle):
                    for s in ev.get("samples", []):
                        print(json.dumps(s), flush=True)
                        n += 1
                        if args.count and n >= args.count:
                            return 0
                    if ev.get("dropped"):
                        print(f"servo-rt ctl: {ev['dropped']} samples dropped", file=sys.stderr)
                return 0
            if cmd in ("move", "append"):
                joints = _joints(args)
                where = {"joints": joints} if joints else {"axis": args.axis}
                result = c.request(cmd, waypoints=waypoints, **where, **_move_options(args))
            elif cmd == "status":
                result = c.status()
                if not args.json:
                    _print_status(result)
                    return 0
            elif cmd == "ping":
                result = c.ping()
            else:
                result = c.request(cmd, axis=args.axis)
            print(json.dumps(result))
            return 0
    except ControlError as exc:
        print(f"servo-rt ctl {args.ctl}: {exc}", file=sys.stderr)
        return 1


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ctl", help="send commands to a running daemon (control socket)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--socket", type=Path, help="control socket path")
    p.add_argument("--config", type=Path, help="take the socket path from this axis.toml")
    p.add_argument("--timeout", type=float, default=5.0, help="s to wait for a reply")
    csub = p.add_subparsers(dest="ctl", metavar="COMMAND", required=True)
    for name, text in (("enable", "enable the drive (hold position)"),
                       ("disable", "disable the drive"),
                       ("stop", "smooth stop of the running move"),
                       ("quick-stop", "quick stop, then disable"),
                       ("fault-reset", "leave FAULT (to IDLE)")):
        c = csub.add_parser(name, help=text)
        c.add_argument("--axis", help="axis name (default: the first)")
    for name, text in (("move", "start a move through waypoints"),
                       ("append", "append waypoints to the running move")):
        c = csub.add_parser(name, help=text)
        c.add_argument("waypoint", nargs="*", help="q:T or q,v,a,j,T (rad, rad/s, rad/s^2, "
                                                   "rad/s^3, s); empty = unknown")
        c.add_argument("--file", help="JSON list of waypoints ({q, v, a, j, T} or lists)")
        c.add_argument("--axis", help="axis name (default: the only one)")
        c.add_argument("--joints", metavar="J1,J2,...",
                       help="a joint-space move of these joints: each waypoint is "
                            "q1,q2,...:T (rad per joint, axis side; one duration in s), all "
                            "joints start and arrive together")
        c.add_argument("--no-ff", dest="feedforward", action="store_false", default=None,
                       help="PID only for these waypoints (fourth-order feed-forward off)")
        c.add_argument("--more", action="store_true",
                       help="more waypoints follow with append (a singular last one is held)")
        if name == "move":
            c.add_argument("--profile", choices=("septic", "trapezoid"),
                           help="septic (default): the jerk-continuous planner; trapezoid: "
                                "one target q:T from rest, for comparison")
            c.add_argument("--accel", type=float, metavar="RAD_S2",
                           help="rad/s^2, the trapezoid's acceleration (default: the axis' "
                                "acceleration limit)")
            c.add_argument("--ramp", type=float, metavar="S",
                           help="s, the trapezoid's acceleration time, the same for every "
                                "joint of a joint-space move (instead of --accel)")
            c.add_argument("--time-scale", action="store_true",
                           help="stretch the move's durations so that no joint exceeds its "
                                "velocity, acceleration or jerk limit (the reply says by how "
                                "much)")
    c = csub.add_parser("status", help="state, positions, queue, loop statistics")
    c.add_argument("--json", action="store_true", help="print the raw JSON result")
    csub.add_parser("ping", help="check that the daemon answers")
    c = csub.add_parser("subscribe", help="print telemetry samples as JSON lines")
    c.add_argument("--decimation", type=int, default=1, help="every n-th tick (default 1)")
    c.add_argument("--fields", help="comma-separated fields (default: all)")
    c.add_argument("--count", type=int, default=0, help="stop after this many samples")
    c.add_argument("--idle", type=float, default=2.0, help="stop after this many s without data")
    c = csub.add_parser("raw", help="send one raw JSON line, print the reply")
    c.add_argument("line", help="the request line")
    p.set_defaults(func=run)
