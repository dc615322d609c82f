"""``servo-rt drive inspect``: a CiA 402 device from its EDS/DCF or, live, by SDO."""
from __future__ import annotations

import argparse

from servo_rt.errors import InputError
from servo_rt.inputs import input_file, int_range


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = subparsers.add_parser("drive", help="inspect a CiA 402 drive (EDS/DCF or live node)",
                              description="Tools for the drive of an axis.")
    sub = p.add_subparsers(dest="drive_command", metavar="COMMAND")
    q = sub.add_parser(
        "inspect", help="what a drive is and supports, and an [[axes]] block to start from",
        description="Device type (0x1000), identity (0x1018), name, supported modes (0x6502), "
        "which objects servo-rt needs it has, whether servo-rt's PDO layout fits each mode, and "
        "a configuration (servo-rt run --config) to start from. From the EDS alone, or with "
        "--interface/--channel/--node-id from the live node by SDO (typed by the EDS).")
    q.add_argument("--eds", help="EDS or DCF file (default: the simulated drive's)")
    q.add_argument("--interface", help="python-can interface of a live node (socketcan, ...)")
    q.add_argument("--channel", help="python-can channel (can0, vcan0, ...)")
    q.add_argument("--bitrate", type=int, help="bit/s (also written to the [bus] block)")
    q.add_argument("--node-id", type=int, default=None, help="node-ID 1..127 (default 1)")
    q.add_argument("--toml", action="store_true",
                   help="print only the configuration (to redirect into a file)")
    q.add_argument("--timeout", type=float, default=2.0,
                   help="s for the node to answer at all (default 2)")
    q.set_defaults(func=run)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from servo_rt.canopen.description import load
    from servo_rt.cia402.inspect import inspect, text, toml_block

    node_id = 1 if args.node_id is None else args.node_id
    int_range("--node-id", node_id, 1, 127)
    eds = str(Path(input_file("--eds", args.eds)).resolve()) if args.eds else ""
    live = args.interface is not None or args.channel is not None
    if args.node_id is not None and not live:
        raise InputError("--node-id: give --interface/--channel too (a live node), or leave "
                         "it out (the EDS alone)")
    desc = load(eds, node_id)
    if not live:
        report = inspect(desc, node_id)
    else:
        report = _live(desc, node_id, args)
    if not args.toml:
        print(text(report))
        print()
        print("# --- a configuration to start from (servo-rt run --config FILE) ---")
    print(toml_block(report, args.interface, args.channel, args.bitrate))
    return 0


def _live(desc, node_id: int, args: argparse.Namespace):  # type: ignore[no-untyped-def]
    import can

    from servo_rt.bus import BusConfig, open_bus
    from servo_rt.canopen.master import Master, MasterError
    from servo_rt.cia402 import objects as o
    from servo_rt.cia402.inspect import inspect, live_reader

    bus = open_bus(BusConfig(args.interface, args.channel, args.bitrate, {}, False))
    try:
        with Master(bus, node_id, eds=desc.path) as m:
            m.node.sdo.RESPONSE_TIMEOUT = max(0.1, args.timeout / 3)
            try:
                m.read(o.DEVICE_TYPE)               # answers at all?
                return inspect(desc, node_id, live_reader(m))
            except MasterError as exc:
                raise InputError(f"{args.interface}:{args.channel}: {exc}") from None
    except can.CanError as exc:
        raise InputError(f"{args.interface}:{args.channel}: {exc}") from None
    finally:
        bus.shutdown()
