"""``servo-rt tune``: measure the axis, identify its two-mass model and friction, design
the PID and feed-forward (docs/tune.md).  Offline on the simulator: ``--sim plant.toml``."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from servo_rt.errors import InputError

if TYPE_CHECKING:
    from servo_rt.tune.procedure import TuneResult


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "tune", help="identify the axis and design its PID and feed-forward",
        description="Excite the axis (multisine torque on a slow constant-velocity move, "
                    "inside a position window and velocity/torque budgets; a static "
                    "friction test), fit the two-mass model to the measured FRF and the "
                    "friction curve, design the PID (margins with the 0.5 ms delay), the "
                    "fourth-order and the friction feed-forward. Offline: --sim with a "
                    "plant TOML file ([plant], optional [tune] budgets, docs/tune.md). "
                    "Everything motor side.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", type=Path, metavar="PLANT.toml",
                     help="run on the offline simulator with this plant file (hd_arm)")
    src.add_argument("--config", type=Path, metavar="AXIS.toml",
                     help="over CAN: start the daemon of this configuration in this process "
                          "and tune one of its axes (the drives booted as `servo-rt run` "
                          "does; no other daemon may run on the bus)")
    p.add_argument("--axis", help="with --config: the axis to tune (default: the only one)")
    p.add_argument("--tune", type=Path, metavar="TUNE.toml",
                   help="with --config: a TOML file whose [tune] table sets the budgets and "
                        "the excitation (docs/tune.md; default: the defaults)")
    p.add_argument("--boot-timeout", type=float, default=6.0,
                   help="with --config: s to wait for the drive's boot-up (default 6)")
    p.add_argument("--out", type=Path, default=Path("out/tune"),
                   help="folder for tune.json, tune.toml, tune.png (default out/tune)")
    p.add_argument("--write", type=Path, metavar="CONFIG",
                   help="update this configuration file (daemon axis.toml or a plant/sim "
                        "file) with the tuned values after showing the diff")
    p.add_argument("--seed", type=int, default=0, help="seed of the measurement noise")
    p.add_argument("--no-plot", action="store_true", help="no PNG (numbers only)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from servo_rt.plant import HdArmParams
    from servo_rt.plant.config import load_toml, plant_from_table
    from servo_rt.tune.config import TuneConfig
    from servo_rt.tune.design import DesignError
    from servo_rt.tune.excite import TuneStopped
    from servo_rt.tune.identify import IdentificationError
    from servo_rt.tune.procedure import run_offline

    if args.seed < 0:
        raise InputError(f"--seed: must be >= 0, got {args.seed}")
    if args.config is not None:
        return run_over_can(args)
    for opt in ("axis", "tune"):
        if getattr(args, opt) is not None:
            raise InputError(f"--{opt}: only with --config (over CAN)")
    doc = load_toml(args.sim)
    params, substeps = plant_from_table(doc, str(args.sim))
    if not isinstance(params, HdArmParams):
        raise InputError(f"{args.sim} [plant] model: tune --sim needs model = \"hd_arm\" "
                         f"(got {params.kind!r})")
    tune_table = doc.get("tune", {})
    if not isinstance(tune_table, dict):
        raise InputError(f"{args.sim} [tune]: must be a table")
    cfg = TuneConfig.from_table(tune_table, str(args.sim))
    drive = doc.get("drive", {})
    quantum = 0.318e-3
    if isinstance(drive, dict) and "rated_torque_mNm" in drive:
        quantum = float(drive["rated_torque_mNm"]) * 1e-6   # per mille of the rated torque
    if args.write is not None and not args.write.exists():
        raise InputError(f"--write {args.write}: no such file")

    try:
        res = run_offline(params, cfg, seed=args.seed, substeps=substeps, tau_quantum=quantum,
                          progress=say)
    except (TuneStopped, IdentificationError, DesignError) as exc:
        print(f"servo-rt tune: {exc}", file=sys.stderr)
        return 1
    return report(args, res)


def say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def run_over_can(args: argparse.Namespace) -> int:
    """``--config``: the procedure through the daemon's servo thread (servo_rt.tune.can)."""
    from servo_rt.inputs import input_file, positive
    from servo_rt.plant.config import load_toml
    from servo_rt.tune.can import CanTuneError, run_can
    from servo_rt.tune.config import TuneConfig
    from servo_rt.tune.design import DesignError
    from servo_rt.tune.excite import TuneStopped
    from servo_rt.tune.identify import IdentificationError

    positive("--boot-timeout", args.boot_timeout)
    config = str(input_file("--config", str(args.config)))
    table: dict[str, Any] = {}
    if args.tune is not None:
        got = load_toml(input_file("--tune", str(args.tune))).get("tune", {})
        if not isinstance(got, dict):
            raise InputError(f"{args.tune} [tune]: must be a table")
        table = got
    cfg = TuneConfig.from_table(table, str(args.tune or "[tune]"))
    if args.write is not None and not args.write.exists():
        raise InputError(f"--write {args.write}: no such file")
    try:
        res = run_can(config, args.axis, cfg, boot_timeout=args.boot_timeout, progress=say)
    except (TuneStopped, CanTuneError, IdentificationError, DesignError) as exc:
        print(f"servo-rt tune: {exc}", file=sys.stderr)
        return 1
    return report(args, res)


def report(args: argparse.Namespace, res: TuneResult) -> int:
    from servo_rt.tune.report import diff, print_summary, toml_block, updated_config, write_outputs

    print(print_summary(res))
    paths = write_outputs(res, args.out, plots=not args.no_plot)
    print("\n# paste into the axis configuration (motor side):")
    print(toml_block(res, daemon=True))
    print("wrote " + ", ".join(str(p) for p in paths))
    if args.write is not None:
        old, new = updated_config(args.write, res)
        d = diff(args.write, old, new)
        print(d if d else f"{args.write}: already up to date")
        args.write.write_text(new)
        print(f"updated {args.write}")
    return 0
