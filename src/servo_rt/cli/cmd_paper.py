"""``servo-rt paper fig5|fig6|fig9 --out DIR``: the paper's results, JSON + PNG."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from servo_rt.inputs import PLOT_HINT, output_dir


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "paper", help="reproduce the paper's figures (JSON metrics + PNG)",
        description="fig5: PVT vs septic on the nine points; fig6: Spong flexible joint with "
                    "gravity, PVT+PID vs septic+FF+PID; fig9: harmonic-drive arm, trapezoid "
                    "+ PID vs septic + FF + PID and the beyond-the-paper rows.")
    p.add_argument("figure", choices=("fig5", "fig6", "fig9"))
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument("--delay", type=int, choices=(0, 1), default=0,
                   help="fig9: actuation delay in control periods")
    p.add_argument("--mode", choices=("all", "csp"), default="all",
                   help="fig9: all rows (default), or csp: the rows with the position and "
                   "velocity loops in the simulated drive (mode CSP, feed-forward through "
                   "0x60B2 / 0x60B1) beside the CST row (PID in servo-rt) of the same "
                   "trajectory and feed-forward")
    p.add_argument("--no-plots", action="store_true", help="JSON only")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from servo_rt.plotting import pyplot_or_none

    output_dir("--out", args.out)   # made (one level) when the JSON is written
    plots = not args.no_plots and pyplot_or_none() is not None
    if args.figure == "fig5":
        from servo_rt.paper import fig5

        data = fig5.run(args.out, plots=plots)
        for name in ("pvt", "septic"):
            d = data[name]
            print(f"{name:8s} max|a| {d['max_abs_a']:.4f}  jump a {d['max_jump_a']:.3g}  "
                  f"jump j {d['max_jump_j']:.3g}  max|snap| {d['max_abs_s']:.3g}")
    elif args.figure == "fig6":
        from servo_rt.paper import fig6

        data = fig6.run(args.out, plots=plots)
        print(f"{'method':26s} {'track rms':>10s} {'track max':>10s} {'resid rms':>10s} "
              f"{'|tau|max':>9s}")
        for name, d in data.items():
            if name in ("units", "setup"):
                continue
            print(f"{name:26s} {d['tracking_rms']:10.3g} {d['tracking_max']:10.3g} "
                  f"{d['residual_error_rms']:10.3g} {d['max_abs_torque']:9.3f}")
    else:
        from servo_rt.paper import fig9

        data = fig9.run(args.out, delay=args.delay, plots=plots)
        if args.mode == "csp":
            print_csp(data)
        else:
            print_fig9(data)
    print(f"wrote {args.out}/{args.figure}.json" + (f" and {args.figure}.png" if plots else ""))
    if not plots and not args.no_plots:
        print(f"servo-rt paper: no {args.figure}.png: matplotlib is not installed ({PLOT_HINT})",
              file=sys.stderr)
    return 0


def print_csp(data: dict[str, Any]) -> None:
    """The CSP rows (loops in the drive) beside their CST counterparts (PID in servo-rt)."""
    from servo_rt.paper.fig9 import CSP_VERSUS

    g = data["setup"]["drive_loops"]
    print(f"drive loops: kp {g['kp']:.4g} N*m/rad, kd {g['kd']:.4g} N*m*s/rad, "
          f"Tn {g['tn']:.4g} s (motor side)")
    print(f"{'CSP (drive loops)':20s} {'resid rms':>10s} {'track rms':>10s} {'|tau|max':>9s}"
          f"   {'CST (servo-rt PID)':24s} {'resid rms':>10s} {'track rms':>10s} {'|tau|max':>9s}")
    for name, cst in CSP_VERSUS.items():
        a, b = data[name], data[cst]
        print(f"{name:20s} {a['residual_accel_rms']:10.4g} {a['tracking_rms']:10.4g} "
              f"{a['max_abs_torque']:9.3f}   {cst:24s} {b['residual_accel_rms']:10.4g} "
              f"{b['tracking_rms']:10.4g} {b['max_abs_torque']:9.3f}")


def print_fig9(data: dict[str, Any]) -> None:
    print(f"{'method':26s} {'resid rms':>10s} {'resid pk':>9s} {'ratio':>7s} "
          f"{'track rms':>10s} {'track max':>10s} {'|tau|max':>9s} {'+time':>7s} "
          f"{'FF step':>9s}")
    for name, d in data.items():
        if name in ("units", "setup"):
            continue
        step = d.get("ff_step_max")
        ratio = d["residual_ratio"]
        print(f"{name:26s} {d['residual_accel_rms']:10.4g} {d['residual_accel_peak']:9.4g} "
              f"{ratio if math.isfinite(ratio) else float('inf'):7.1f} "
              f"{d['tracking_rms']:10.4g} {d['tracking_max']:10.4g} "
              f"{d['max_abs_torque']:9.3f} {d['added_move_time']:7.4f} "
              f"{'-' if step is None else format(step, '.2e'):>9s}")
