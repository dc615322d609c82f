"""``servo-rt plan``: waypoints CSV -> sampled trajectory CSV (and optionally a plot)."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from servo_rt.core import FeedForward, sample
from servo_rt.errors import InputError
from servo_rt.inputs import (
    PLOT_HINT,
    PLOT_SUFFIXES,
    check_disk,
    check_memory,
    input_file,
    output_file,
    positive,
)
from servo_rt.planner import SegmentTable, plan_pvt, plan_septic
from servo_rt.planner.csvio import read_waypoints, write_csv_atomic

FF_KEYS = ("J1", "J2", "b1", "b2", "k")
FF_UNITS = {"J1": "kg*m^2", "J2": "kg*m^2", "b1": "N*m*s/rad", "b2": "N*m*s/rad", "k": "N*m/rad"}
METHODS = {"septic": plan_septic, "pvt": plan_pvt}


def parse_ff(text: str) -> FeedForward:
    """``J1=..,J2=..,b1=..,b2=..,k=..`` -> FeedForward (InputError names the parameter)."""
    values: dict[str, float] = {}
    for item in text.split(","):
        if "=" not in item:
            raise InputError(f"--ff: expected NAME=VALUE, got {item.strip()!r}")
        name, _, raw = (s.strip() for s in item.partition("="))
        if name not in FF_KEYS:
            raise InputError(f"--ff: unknown parameter {name!r} (expected {', '.join(FF_KEYS)})")
        if name in values:
            raise InputError(f"--ff: parameter {name} given twice")
        try:
            val = float(raw)
        except ValueError:
            raise InputError(f"--ff: parameter {name}: not a number: {raw!r}") from None
        if not math.isfinite(val):
            raise InputError(f"--ff: parameter {name}: must be finite, got {raw!r}")
        values[name] = val
    missing = [k for k in FF_KEYS if k not in values]
    if missing:
        raise InputError(f"--ff: missing parameter {', '.join(missing)} "
                         f"(need {', '.join(f'{k} [{FF_UNITS[k]}]' for k in FF_KEYS)})")
    try:
        return FeedForward.from_physical(**values)
    except InputError as exc:
        raise InputError(f"--ff: {exc}") from None


def plan_file(path: Path, method: str) -> dict[str, SegmentTable]:
    joints = read_waypoints(path)
    planner = METHODS[method]
    return {joint: planner(wps, source=f"{path} row") for joint, wps in joints.items()}


def trajectory_table(tables: dict[str, SegmentTable], dt: float,
                     ff: FeedForward | None) -> tuple[list[str], np.ndarray]:
    first = next(iter(tables.values()))
    t = first.sample_times(dt)
    header = ["t"]
    cols = [t]
    for joint, table in tables.items():
        states = sample(table, t)
        prefix = f"{joint}." if joint else ""
        header += [f"{prefix}{f}" for f in ("q", "v", "a", "j", "s")]
        cols += [states[:, i] for i in range(5)]
        if ff is not None:
            header.append(f"{prefix}tau_ff")
            cols.append(ff.torque(states))
    return header, np.column_stack(cols)


#: what one sample of one joint costs while the table is built: the five states, sample()'s
#: copy of them and the column_stack copy of the output row (float64)
SAMPLE_BYTES_PER_JOINT = 3 * 6 * 8
#: characters of one value in the CSV (%.17g and the comma)
CSV_CHARS_PER_VALUE = 24


def run(args: argparse.Namespace) -> int:
    # every argument and path before any work: nothing is written unless all are good
    positive("--dt", args.dt)
    ff = parse_ff(args.ff) if args.ff else None
    waypoints = input_file("", args.waypoints)
    if args.out:
        output_file("--out", args.out, (".csv",))
    if args.segments:
        output_file("--segments", args.segments, (".csv",))
    plot = bool(args.plot)
    if args.plot:
        from servo_rt.plotting import pyplot_or_none

        output_file("--plot", args.plot, PLOT_SUFFIXES)
        plot = pyplot_or_none() is not None
    tables = plan_file(waypoints, args.method)
    first = next(iter(tables.values()))
    n = (first.t_end - first.t_start) / args.dt + 2
    cols = 1 + len(tables) * (6 + (ff is not None))
    check_memory(f"--dt {args.dt:g}", n, 8 + len(tables) * SAMPLE_BYTES_PER_JOINT,
                 "samples", hint=f"{first.t_end - first.t_start:g} s of trajectory; "
                 "use a larger --dt")
    if args.out:
        check_disk("--out", Path(args.out), n * cols * CSV_CHARS_PER_VALUE)
    header, rows = trajectory_table(tables, args.dt, ff)
    if args.out:
        write_csv_atomic(args.out, header, rows)
    else:
        sys.stdout.write(",".join(header) + "\n")
        np.savetxt(sys.stdout, rows, delimiter=",", fmt="%.17g")
    if args.segments:
        seg_header = ["joint_index", "t0", "T", "degree", "tag"] + [f"c{k}" for k in range(10)]
        seg_rows = np.vstack([
            np.column_stack([np.full(len(tab), i), tab.t0, tab.T, tab.degree, tab.data["tag"],
                             tab.coef])
            for i, tab in enumerate(tables.values())
        ])
        write_csv_atomic(args.segments, seg_header, seg_rows)
    if args.plot and plot:
        from servo_rt.plotting import plot_trajectories

        plot_trajectories([(args.method, header, rows)], Path(args.plot),
                          title=f"{args.waypoints} ({args.method})")
    elif args.plot:
        print(f"servo-rt plan: no plot {args.plot}: matplotlib is not installed ({PLOT_HINT})",
              file=sys.stderr)
    if args.out:
        durations = ", ".join(f"{j or 'axis'}: {len(t)} segments, {t.t_end - t.t_start:g} s"
                              for j, t in tables.items())
        print(f"wrote {args.out}: {len(rows)} samples at dt={args.dt:g} s ({durations})",
              file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plan",
        help="plan a trajectory through waypoints and sample it",
        description="Plan a trajectory through waypoints (CSV with header q,v,a,j,T in "
        "rad, rad/s, rad/s^2, rad/s^3, s; empty or 'invalid' = unknown) and write it sampled "
        "as t,q,v,a,j,s (s = snap, rad/s^4).",
    )
    p.add_argument("waypoints", help="waypoint CSV file")
    p.add_argument("--method", choices=sorted(METHODS), default="septic",
                   help="septic: the jerk-continuous planner (default); pvt: cubic Hermite on q, v")
    p.add_argument("--dt", type=float, default=0.0005, help="sample period in s (default 0.0005)")
    p.add_argument("--out", help="output CSV (default: standard output)")
    p.add_argument("--ff", metavar="J1=..,J2=..,b1=..,b2=..,k=..",
                   help="add a tau_ff column (N*m): fourth-order feed-forward of the two-mass "
                   "model with the trajectory as the load angle; J in kg*m^2, b in N*m*s/rad, "
                   "k in N*m/rad")
    p.add_argument("--segments", metavar="SEG.csv",
                   help="also write the segment table (t0, T, degree, c0..c9 in x=(t-t0)/T)")
    p.add_argument("--plot", metavar="PNG", help="draw q, v, a, j, s over t (needs matplotlib)")
    p.set_defaults(func=run)
