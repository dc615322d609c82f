"""``servo-rt sim``: one closed-loop simulation (plant + trajectory + FF/PID)."""
from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.errors import InputError
from servo_rt.inputs import check_memory, input_file, output_file, positive, unknown_key


def register(subparsers: argparse._SubParsersAction) -> None:
    from servo_rt.sim.scenario import METHODS

    p = subparsers.add_parser(
        "sim", help="simulate the closed loop offline",
        description="Closed-loop simulation: C axis tick (segments -> FF -> PID) against a "
                    "C plant at the control period. Plant parameters and PID gains from a "
                    "TOML file ([plant] model/substeps/[plant.params], [pid], optional "
                    "[feedforward] J1/J2/b1/b2/k and [friction] enabled/tau_c/v_eps/b, as "
                    "`servo-rt tune` writes them); defaults in docs/plant.md.")
    p.add_argument("--config", type=Path, help="TOML file with [plant] (and optional [pid])")
    p.add_argument("--plant", choices=("two_mass", "spong", "hd_arm"), default=None,
                   help="plant model when no --config is given (default hd_arm)")
    p.add_argument("--method", choices=METHODS, default="septic",
                   help="trajectory: rest-to-rest septic/nonic/trapezoid/zv/zvd over "
                        "--distance in --time, or the paper's nine points")
    p.add_argument("--distance", type=float, default=None,
                   help="rad in reference units (motor side for hd_arm; default 162 for "
                        "hd_arm, 0.7854 otherwise)")
    p.add_argument("--time", type=float, default=None,
                   help="move time, s (default 0.82 for hd_arm, 4 otherwise)")
    p.add_argument("--ff", action=argparse.BooleanOptionalAction, default=True,
                   help="fourth-order feed-forward from the model (default on)")
    p.add_argument("--ref-mode", choices=("load", "motor"), default="load",
                   help="PID reference: load (raw) or motor-side consistent")
    p.add_argument("--delay", type=int, choices=(0, 1), default=0,
                   help="actuation delay in control periods (1: synchronous CANopen drive)")
    p.add_argument("--duration", type=float, default=None, help="s (default move + 1.18 s)")
    p.add_argument("--out", type=Path, help="write the samples (.npz or .csv)")
    p.set_defaults(func=run)


#: bytes per control period of a simulation (servo_rt.sim.closedloop: 18 float64 fields and
#: an int32 status), and of the 12-column table that --out x.csv stacks on top
SIM_PERIOD_BYTES = 18 * 8 + 4
CSV_PERIOD_BYTES = 12 * 8
SIM_TABLES = ("plant", "pid", "drive", "friction", "feedforward", "tune")


def run(args: argparse.Namespace) -> int:
    from servo_rt.core import FeedForward, FrictionFF
    from servo_rt.plant import PARAM_CLASSES, HdArmParams
    from servo_rt.plant.config import load_toml, plant_from_table
    from servo_rt.sim.scenario import (
        default_pid,
        feedforward_from_table,
        friction_from_table,
        pid_from_table,
        run_scenario,
    )

    friction: FrictionFF | None = None
    feedforward: FeedForward | None = None

    # the arguments first, then the file, then the size: nothing runs before all are good
    if args.distance is not None and not (math.isfinite(args.distance) and args.distance != 0):
        raise InputError(f"--distance: must be a non-zero finite number of rad, got "
                         f"{args.distance!r}")
    if args.time is not None:
        positive("--time", args.time)
    if args.duration is not None:
        positive("--duration", args.duration)
    if args.out is not None:
        output_file("--out", args.out, (".npz", ".csv"))
    if args.config is not None:
        if args.plant is not None:
            raise InputError("--plant and --config: give one (the model is [plant] model)")
        doc = load_toml(input_file("--config", args.config))
        for key in doc:
            # [drive]: the simulated drive's CAN objects (servo-rt plant), not used here
            if key not in SIM_TABLES:
                raise unknown_key(str(args.config), key, SIM_TABLES)
        params, substeps = plant_from_table(doc, str(args.config))
        pid = default_pid(params)
        if "pid" in doc:
            pid = pid_from_table(doc["pid"], str(args.config), pid)
        if "friction" in doc:
            friction = friction_from_table(doc["friction"], str(args.config))
        if "feedforward" in doc:
            feedforward = feedforward_from_table(doc["feedforward"], str(args.config), params)
    else:
        params = PARAM_CLASSES[args.plant or "hd_arm"]()
        substeps = 4
        pid = default_pid(params)
    hd = isinstance(params, HdArmParams)
    distance = args.distance if args.distance is not None else (162.0 if hd else 0.7854)
    move_time = args.time if args.time is not None else (0.82 if hd else 4.0)
    dt = 0.0005                 # the control period of servo_rt.sim.closedloop.simulate
    span = args.duration if args.duration is not None else (
        move_time + 1.18 if not args.method.startswith("nine-") else None)
    if span is not None:
        per = SIM_PERIOD_BYTES + (CSV_PERIOD_BYTES if args.out and args.out.suffix == ".csv"
                                  else 0)
        check_memory("--duration" if args.duration is not None else "--time",
                     span / dt, per, "control periods",
                     hint=f"{span:g} s at {dt:g} s per period")
    table, res = run_scenario(params, substeps=substeps, method=args.method, distance=distance,
                              move_time=move_time, ff=args.ff, ref_mode=args.ref_mode,
                              delay=args.delay, duration=args.duration, pid=pid,
                              friction=friction, feedforward=feedforward)
    end = table.t_end
    after = res.t >= end
    err = res.tracking_error
    print(f"plant {params.kind}, method {args.method}, FF {'on' if args.ff else 'off'}, "
          f"reference {args.ref_mode}, delay {args.delay}, {res.t.size} periods")
    print(f"  move time            {end:.4f} s")
    print(f"  tracking error       rms {np.sqrt(np.mean(err**2)):.4g}  max "
          f"{np.max(np.abs(err)):.4g} rad (reference units)")
    sig, unit = (res.tip_acc, "m/s^2 tip") if hd else (res.link_acc, "rad/s^2 link")
    if after.any():
        print(f"  residual vibration   rms {np.sqrt(np.mean(sig[after]**2)):.4g}  peak "
              f"{np.max(np.abs(sig[after])):.4g} {unit}")
    print(f"  max |torque|         {np.max(np.abs(res.tau)):.4g} N*m")
    if args.out is not None:
        cols: dict[str, Any] = {"t": res.t, "ref_q": res.ref[:, 0], "ref_v": res.ref[:, 1],
                "ref_a": res.ref[:, 2], "meas": res.meas, "q_cmp": res.q_cmp, "tau": res.tau,
                "tau_ff": res.tau_ff, "motor_q": res.motor_q, "link_q": res.link_q,
                "link_acc": res.link_acc, "tip_acc": res.tip_acc}
        if args.out.suffix == ".npz":
            np.savez(args.out, **cols)
        else:
            np.savetxt(args.out, np.column_stack(list(cols.values())), delimiter=",",
                       header=",".join(cols), comments="")
        print(f"  wrote {args.out}")
    return 0
