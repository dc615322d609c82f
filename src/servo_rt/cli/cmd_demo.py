"""``servo-rt demo``: the paper's moves, end to end, with their numbers and plots."""
from __future__ import annotations

import argparse
import math
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from servo_rt.core import sample
from servo_rt.planner import SegmentTable, plan_pvt, plan_septic
from servo_rt.planner.csvio import read_waypoints


def nine_points_path() -> Path:
    return Path(str(resources.files("servo_rt") / "data" / "paper-nine-points.csv"))


def planner_section(out: Path, dt: float) -> list[str]:
    wps = read_waypoints(nine_points_path())[""]
    lines = ["Planner: the paper's nine points (Section 4.1), sampled by the C core at "
             f"{dt * 1e3:g} ms", ""]
    lines.append(f"  {'method':<8} {'peak v':>10} {'peak a':>10} {'peak jerk':>10} "
                 f"{'max |snap|':>11} {'max jerk step':>14}")
    lines.append(f"  {'':<8} {'rad/s':>10} {'rad/s^2':>10} {'rad/s^3':>10} {'rad/s^4':>11} "
                 f"{'at knot':>14}")
    curves = []
    for name, planner in (("septic", plan_septic), ("pvt", plan_pvt)):
        table: SegmentTable = planner(wps)
        t = table.sample_times(dt)
        st = sample(table, t)
        left = sample(table, table.t0[1:] - 1e-12)[:, 3]
        right = sample(table, table.t0[1:])[:, 3]
        jump = float(np.abs(right - left).max())
        lines.append(f"  {name:<8} {st[:, 1].max():>10.4f} {st[:, 2].max():>10.4f} "
                     f"{st[:, 3].max():>10.4f} {np.abs(st[:, 4]).max():>11.3f} {jump:>14.2e}")
        curves.append((name, ["t", "q", "v", "a", "j", "s"], np.column_stack([t, st])))
    lines.append(f"  expected peaks: v = pi/8 = {math.pi / 8:.4f}, a = pi/8, "
                 f"jerk = pi/4 = {math.pi / 4:.4f}")
    try:
        from servo_rt.plotting import plot_trajectories

        png = plot_trajectories(curves, out / "fig5-planner.png",
                                title="PVT vs jerk-continuous septic (paper Fig. 5)")
        lines.append(f"  plot: {png}")
    except Exception as exc:  # noqa: BLE001 - plotting is optional
        lines.append(f"  (no plot: {exc})")
    return lines


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for line in planner_section(out, args.dt):
        print(line)
    sys.stdout.flush()
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the paper's moves and print their numbers",
                       description="Plan the paper's moves, run them, print the numbers and "
                       "write the plots.")
    p.add_argument("--out", default="out/demo", help="folder for plots and reports "
                   "(default out/demo)")
    p.add_argument("--dt", type=float, default=0.0005, help="control period in s (0.0005)")
    p.set_defaults(func=run)
