"""``servo-rt inject``: the bus fault injector between the daemon's bus and the drive's.

    unshare --net ... servo-rt inject --schedule faults.toml \\
        --daemon-side 239.74.163.2:43213 --drive-side 239.74.163.2:43214 --summary out.json

The daemon runs with ``[bus] options = {port = 43213}``, the drive with ``servo-rt plant
--port 43214``; the injector forwards every frame both ways and applies the schedule
(servo_rt.bus.schedule). It prints ``servo-rt inject: ready`` once it listens, runs until
SIGTERM/SIGINT, then writes the JSON summary of what it did (to --summary, else stdout).
SIGUSR1 arms a schedule with ``arm = "signal"``. udp_multicast only, inside a private network
namespace (loopback only).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys

from servo_rt.errors import InputError
from servo_rt.inputs import int_range, output_file


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "inject", help="bus fault injector: a bridge between two udp_multicast buses",
        description="Forward CAN frames between the daemon's udp_multicast bus and the "
        "drive's, dropping, delaying, duplicating, reordering, corrupting and injecting "
        "frames on the schedule of a TOML file (docs/faults.md).")
    p.add_argument("--schedule", required=True, help="the schedule (TOML)")
    p.add_argument("--daemon-side", required=True, metavar="GROUP:PORT",
                   help="the daemon's bus, e.g. 239.74.163.2:43213")
    p.add_argument("--drive-side", required=True, metavar="GROUP:PORT",
                   help="the drive's bus, e.g. 239.74.163.2:43214")
    p.add_argument("--summary", help="write the JSON summary here at exit (default: stdout)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="run as SCHED_FIFO priority N (1..99; 0: do not ask): a bridge that a "
                        "busy machine delays is a fault nobody scheduled")
    p.set_defaults(func=run)


def endpoint_arg(where: str, text: str):  # type: ignore[no-untyped-def]
    import ipaddress

    from servo_rt.bus.inject import Endpoint

    group, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise InputError(f"{where}: {text!r}: expected GROUP:PORT, e.g. 239.74.163.2:43213")
    try:
        addr = ipaddress.IPv4Address(group)
    except ValueError:
        raise InputError(f"{where}: {group!r} is not an IPv4 address") from None
    if not addr.is_multicast:
        raise InputError(f"{where}: {group} is not a multicast group (224.0.0.0/4)")
    return Endpoint(group, int_range(where, int(port), 1, 65535))


def run(args: argparse.Namespace) -> int:
    from servo_rt.bus import netns_is_private
    from servo_rt.bus.inject import Injector
    from servo_rt.bus.schedule import Schedule

    schedule = Schedule.load(args.schedule)
    daemon_side = endpoint_arg("--daemon-side", args.daemon_side)
    drive_side = endpoint_arg("--drive-side", args.drive_side)
    if daemon_side.port == drive_side.port:
        raise InputError("--drive-side: the two sides need two UDP ports (a socket receives "
                         "every group joined on its port)")
    if args.summary:
        output_file("--summary", args.summary, (".json",))
    int_range("--rt-priority", args.rt_priority, 0, 99)
    if not netns_is_private():
        raise InputError("servo-rt inject: udp_multicast outside a private network namespace "
                         "would send multicast onto the network; run it inside `unshare "
                         "--net` (loopback only)")
    inj = Injector(schedule, daemon_side, drive_side)
    try:
        inj.open()
    except OSError as exc:
        raise InputError(f"servo-rt inject: cannot open the buses: {exc}") from None
    if args.rt_priority:
        import os

        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        except OSError as exc:
            print(f"servo-rt inject: SCHED_FIFO refused ({exc.strerror}): runs as "
                  f"SCHED_OTHER", file=sys.stderr)
    signal.signal(signal.SIGTERM, inj.stop)
    signal.signal(signal.SIGINT, inj.stop)
    signal.signal(signal.SIGUSR1, inj.arm)
    print("servo-rt inject: ready", flush=True)
    try:
        inj.run()
    finally:
        inj.close()
    text = json.dumps(inj.summary(), indent=1)
    if args.summary:
        with open(args.summary, "w") as fh:
            fh.write(text + "\n")
    else:
        sys.stdout.write(text + "\n")
    return 0
