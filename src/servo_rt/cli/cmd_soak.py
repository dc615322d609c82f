"""``servo-rt soak``: the daemon against the simulated drive for a given time, with random
moves, random good and bad requests and random injected faults (servo_rt.soak)."""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def run(args: argparse.Namespace) -> int:
    from servo_rt.bus import netns_is_private
    from servo_rt.bus.netns import netns_available, netns_command
    from servo_rt.soak.stage import check_arguments

    check_arguments(args)            # InputError -> one line, exit 2 (servo_rt.cli.main)
    argv = [sys.executable, "-m", "servo_rt.soak.stage", "--out", str(Path(args.out)),
            "--duration", repr(args.duration), "--period", repr(args.period),
            "--seed", str(args.seed), "--fault-every", repr(args.fault_every),
            "--faults", args.faults, "--segment", repr(args.segment),
            "--progress", repr(args.progress)] + (["--keep"] if args.keep else [])
    if netns_is_private():
        return subprocess.run(argv, check=False).returncode
    why = netns_available()
    if why is not None:
        print(f"servo-rt soak: error: the soak runs the drive and the daemon on udp_multicast "
              f"inside a private network namespace: {why}", file=sys.stderr)
        return 3
    try:
        return subprocess.run(netns_command(argv), check=False).returncode
    except KeyboardInterrupt:
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    from servo_rt.soak.stage import add_arguments

    p = sub.add_parser("soak", help="long run: random moves, requests and faults, checked",
                       description="Run the simulated drive (servo-rt plant) and the daemon "
                       "(servo-rt run) on udp_multicast in a private network namespace (needs "
                       "root) for --duration s with random moves, random good and bad "
                       "requests and random injected faults (plant process stopped, EMCY, "
                       "NMT reset node, a bad RPDO); after each fault check that it was "
                       "detected, that the torque was zero and that the next move works. "
                       "Progress lines while it runs, a summary and OUT/soak.json at the "
                       "end. Exit status 0 if every check passed, 1 if one failed, 2 on bad "
                       "arguments, 3 if no namespace can be made.")
    add_arguments(p)
    p.set_defaults(func=run)
