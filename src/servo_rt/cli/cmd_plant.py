"""``servo-rt plant``: the simulated CiA 402 harmonic-drive on a CAN bus."""
from __future__ import annotations

import argparse
import logging

from servo_rt.bus import BusConfig, open_bus
from servo_rt.errors import InputError


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser(
        "plant",
        help="run the simulated CiA 402 drive (CANopen slave) on a CAN bus",
        description="Simulated harmonic-drive servo: a CiA 402 slave (EDS shipped in "
        "servo_rt/data/servo_rt_drive.eds) whose physics steps one communication cycle "
        "period (0x1006) per SYNC.",
    )
    p.add_argument("--interface", help="python-can interface (socketcan, udp_multicast, "
                   "virtual, ...); default: python-can config, else socketcan")
    p.add_argument("--channel", help="python-can channel (vcan0, 239.74.163.2, ...)")
    p.add_argument("--bitrate", type=int, help="bit/s (hardware interfaces)")
    p.add_argument("--node-id", type=int, default=1, help="CANopen node-ID 1..127 (default 1)")
    p.add_argument("--config", help="plant.toml with [drive] and [plant] tables")
    p.add_argument("--log", help="write the drive's true state, one CSV row per SYNC")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO at priority N (1..99) for the C cycle thread (--cycle c), or the "
                   "whole process (--cycle python) (a real drive "
                   "is hard real-time; a warning if not permitted)")
    p.add_argument("--cycle", choices=("auto", "c", "python"), default="auto",
                   help="where the cyclic path (SYNC -> TPDOs, RPDOs, plant step) runs: a C "
                   "thread that answers SYNC within microseconds (c; needs SocketCAN or "
                   "udp_multicast), this Python process (python), or C where possible (auto, "
                   "the default)")
    p.add_argument("-v", "--verbose", action="store_true")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from servo_rt.drive.config import DriveConfig
    from servo_rt.drive.process import serve

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    if not 1 <= args.node_id <= 127:
        raise InputError(f"--node-id: {args.node_id} outside 1..127")
    cfg = DriveConfig.load(args.config) if args.config else DriveConfig()
    bus = open_bus(BusConfig(args.interface, args.channel, args.bitrate))
    return serve(bus, args.node_id, cfg, args.log, cycle=args.cycle,
                 rt_priority=args.rt_priority)
