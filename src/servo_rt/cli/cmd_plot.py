"""``servo-rt plot``: draw trajectory CSVs (q, v, a, j, s over t) side by side."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from servo_rt.errors import InputError
from servo_rt.planner.csvio import read_trajectory


def run(args: argparse.Namespace) -> int:
    from servo_rt.plotting import plot_trajectories

    labels = args.label or []
    if labels and len(labels) != len(args.csv):
        raise InputError(f"--label: given {len(labels)} times for {len(args.csv)} files")
    curves = []
    for i, path in enumerate(args.csv):
        header, rows = read_trajectory(path)
        curves.append((labels[i] if labels else Path(path).stem, header, rows))
    out = Path(args.out) if args.out else Path(args.csv[0]).with_suffix(".png")
    plot_trajectories(curves, out, title=args.title or "")
    print(f"wrote {out}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="plot trajectory CSV files (q, v, a, j, s over t)",
                       description="Overlay trajectory CSVs written by 'servo-rt plan', e.g. "
                       "PVT and septic as in the paper's Fig. 5.")
    p.add_argument("csv", nargs="+", help="trajectory CSV files (header t,q,v,a,j,s[,tau_ff])")
    p.add_argument("--label", action="append", help="legend label per file (repeat)")
    p.add_argument("--out", help="PNG file (default: first CSV with .png)")
    p.add_argument("--title", help="figure title")
    p.set_defaults(func=run)
