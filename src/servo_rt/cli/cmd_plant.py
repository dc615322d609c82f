"""``servo-rt plant``: the simulated CiA 402 harmonic-drive on a CAN bus."""
from __future__ import annotations

import argparse
import dataclasses
import logging

import can

from servo_rt.bus import BusConfig, open_bus
from servo_rt.errors import InputError
from servo_rt.inputs import did_you_mean, input_file, int_range, output_file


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
    p.add_argument("--port", type=int, help="UDP port of udp_multicast (default python-can's "
                   "43113); buses on one machine need a port each: a udp_multicast socket "
                   "receives every group joined on its port")
    p.add_argument("--node-id", type=int, help="CANopen node-ID 1..127 of a one-node file "
                   "(default 1; a [[nodes]] file gives each node its own)")
    p.add_argument("--config", help="plant.toml with [drive] and [plant] tables, or [[nodes]] "
                   "tables for several nodes (a robot, e.g. servo_rt/data/robot6-plant.toml; "
                   "docs/plant.md) (default: servo_rt/data/plant-sim.toml, the drive of "
                   "servo-rt run's example axis-sim.toml)")
    p.add_argument("--eds", metavar="FILE",
                   help="impersonate another device: expose the object dictionary of this "
                   "EDS/DCF (what it has is answered, what it lacks aborts 0x06020000; PDOs, "
                   "mappable objects and the supported modes 0x6502 as it says; docs/plant.md)")
    p.add_argument("--bus", type=int, metavar="N",
                   help="serve the [[nodes]] with bus = N (one process per bus; needed when "
                   "the file's nodes are on several buses)")
    p.add_argument("--log", help="write the drive's true state, one CSV row per SYNC (several "
                   "nodes: one file per node, FILE.csv -> FILE.<name>.csv)")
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
    from servo_rt.drive.config import PlantFile, example_plant_config_path
    from servo_rt.drive.process import make_node_plants, serve_nodes

    # everything is checked before the bus is opened
    if args.node_id is not None:
        int_range("--node-id", args.node_id, 1, 127)
    if args.bus is not None:
        int_range("--bus", args.bus, 0, 255)
    int_range("--rt-priority", args.rt_priority, 0, 99)
    if args.bitrate is not None:
        int_range("--bitrate", args.bitrate, 1000, 1_000_000)
    if args.log:
        output_file("--log", args.log, (".csv",))
    path = args.config or str(example_plant_config_path())
    pf = PlantFile.load(input_file("--config" if args.config else "", path), args.node_id)
    nodes = make_node_plants(pf, pf.on_bus(args.bus))
    if args.eds:
        from servo_rt.drive.od import check_eds

        eds = input_file("--eds", args.eds)
        for n in nodes:
            check_eds(str(eds), n.node_id)
            n.cfg = dataclasses.replace(n.cfg, eds=str(eds))
    if args.interface is not None and args.interface not in can.VALID_INTERFACES:
        raise InputError(f"--interface: {args.interface!r} is not a python-can interface"
                         f"{did_you_mean(args.interface, can.VALID_INTERFACES)}")
    options = {}
    if args.port is not None:
        int_range("--port", args.port, 1, 65535)
        if args.interface != "udp_multicast":
            raise InputError("--port: only for --interface udp_multicast")
        options["port"] = args.port
    bus_cfg = BusConfig(args.interface, args.channel, args.bitrate, options)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING)
    bus = open_bus(bus_cfg)
    return serve_nodes(bus, nodes, args.log, cycle=args.cycle, rt_priority=args.rt_priority)
