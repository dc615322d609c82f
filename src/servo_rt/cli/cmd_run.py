"""``servo-rt run --config axis.toml``: the servo daemon (docs/configuration.md)."""
from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING

from servo_rt.errors import InputError
from servo_rt.inputs import input_file, output_file, positive

if TYPE_CHECKING:
    from servo_rt.daemon.config import DaemonConfig

#: the recorder's formats (servo_rt.daemon.recorder)
RECORD_SUFFIXES = (".npz", ".csv")

log = logging.getLogger("servo_rt.daemon")


def check(args: argparse.Namespace) -> DaemonConfig:
    """Everything ``servo-rt run`` is given, checked before the bus is opened: the options,
    the configuration file and the recording's path; the configuration to run."""
    from dataclasses import replace

    from servo_rt.daemon.config import example_config_path, load_config

    positive("--boot-timeout", args.boot_timeout)
    if args.record is not None:
        output_file("--record", args.record, RECORD_SUFFIXES)
    if args.socket is not None and not args.socket:
        raise InputError("--socket: must be a path")
    if args.socket is not None and len(args.socket.encode()) > 107:
        raise InputError(f"--socket {args.socket}: path longer than a Unix socket allows "
                         "(107 bytes)")
    path = args.config or str(example_config_path())
    cfg = load_config(input_file("--config" if args.config else "", path))
    if args.record is None and cfg.telemetry.file:
        output_file(f"{cfg.source}: telemetry.file", cfg.telemetry.file, RECORD_SUFFIXES)
    if args.socket:
        cfg = replace(cfg, control=replace(cfg.control, socket=args.socket))
    return cfg


def run(args: argparse.Namespace) -> int:
    cfg = check(args)
    logging.basicConfig(level=getattr(logging, args.log_level.upper()), stream=sys.stdout,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from servo_rt.daemon.runtime import run_daemon
    from servo_rt.daemon.sdnotify import SdNotifier

    run_daemon(cfg, record=args.record, boot_timeout=args.boot_timeout, notifier=SdNotifier())
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the servo daemon (0.5 ms loop, CAN drive, control socket)",
                       description="Run the servo daemon: boots the CiA 402 drive, runs the "
                       "real-time loop and serves the control socket until SIGTERM/SIGINT "
                       "(then a controlled stop, the drive disabled, exit status 0).")
    p.add_argument("--config", help="axis.toml (default: the example for the simulated drive, "
                   "servo_rt/data/axis-sim.toml)")
    p.add_argument("--socket", help="override [control].socket")
    p.add_argument("--record", help="telemetry file (.npz or .csv), overrides [telemetry].file")
    p.add_argument("--boot-timeout", type=float, default=6.0,
                   help="s to wait for the drive's boot-up (default 6)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.set_defaults(func=run)
