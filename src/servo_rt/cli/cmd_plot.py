"""``servo-rt plot``: draw trajectory CSVs (q, v, a, j, s over t) side by side, or daemon
recordings (``servo-rt run --record RUN.npz``): reference vs measured, torque, following
error, link-tip acceleration."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from servo_rt.errors import InputError
from servo_rt.inputs import PLOT_SUFFIXES, input_file, output_file
from servo_rt.planner.csvio import read_trajectory


def run(args: argparse.Namespace) -> int:
    from servo_rt.plotting import (
        is_recording,
        load_recording,
        plot_recording_joints,
        plot_recordings,
        plot_trajectories,
        pyplot,
    )

    labels = args.label or []
    if labels and len(labels) != len(args.csv):
        raise InputError(f"--label: given {len(labels)} times for {len(args.csv)} files")
    from servo_rt.daemon.recorder import journal_path

    for i, p in enumerate(args.csv):
        if not Path(p).exists() and journal_path(p).exists():
            # a run that did not end cleanly (SIGKILL, power loss): its journal
            print(f"servo-rt plot: {p} was not written; reading its journal "
                  f"{journal_path(p)} (at most the last second is missing)", file=sys.stderr)
            args.csv[i] = str(journal_path(p))
        input_file("", args.csv[i])
    out = Path(args.out) if args.out else Path(args.csv[0]).with_suffix(".png")
    output_file("--out" if args.out else "output (the first file with .png)", out,
                PLOT_SUFFIXES)
    if any(out.resolve() == Path(p).resolve() for p in args.csv):
        raise InputError(f"--out {out}: is one of the input files")
    kinds = [is_recording(p) for p in args.csv]
    if any(kinds):
        if not all(kinds):
            traj = args.csv[kinds.index(False)]
            raise InputError(f"{traj}: a trajectory CSV cannot be drawn with daemon recordings "
                             f"(plot them separately)")
        runs = [(labels[i] if labels else Path(p).stem, load_recording(p))
                for i, p in enumerate(args.csv)]
        names = list(dict.fromkeys(n for _, by_joint in runs for n in by_joint))
        joints = names
        if args.joints:
            joints = [j.strip() for j in args.joints.split(",") if j.strip()]
            unknown = [j for j in joints if j not in names]
            if unknown or not joints:
                raise InputError(f"--joints: no joint {unknown[0] if unknown else '(empty)'!r} "
                                 f"in the recording (joints: {', '.join(names)})")
        pyplot()  # InputError with the pip command when matplotlib is missing
        if len(joints) == 1 and not args.joints:
            plot_recordings([(label, by_joint[joints[0]]) for label, by_joint in runs], out,
                            title=args.title or "")
        else:
            plot_recording_joints(runs, joints, out, title=args.title or "")
    else:
        curves = []
        for i, path in enumerate(args.csv):
            header, rows = read_trajectory(path)
            curves.append((labels[i] if labels else Path(path).stem, header, rows))
        pyplot()
        plot_trajectories(curves, out, title=args.title or "")
    print(f"wrote {out}", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("plot", help="plot trajectory CSVs or daemon recordings",
                       description="Overlay trajectory CSVs written by 'servo-rt plan' (q, v, a, "
                       "j, s over t; e.g. PVT and septic as in the paper's Fig. 5), or draw "
                       "daemon recordings written by 'servo-rt run --record RUN.npz' (or .csv): "
                       "reference vs measured, torque, following error, link-tip acceleration; a column per joint "
                       "for a robot's recording.")
    p.add_argument("csv", nargs="+", metavar="FILE",
                   help="trajectory CSV files (header t,q,v,a,j,s[,tau_ff]) or daemon "
                   "recordings (.npz, or .csv with the recorder's header)")
    p.add_argument("--label", action="append", help="legend label per file (repeat)")
    p.add_argument("--out", help="PNG (or .pdf, .svg) file (default: first file with .png)")
    p.add_argument("--title", help="figure title")
    p.add_argument("--joints", metavar="J1,J2,...",
                   help="recordings: the joints to draw, a column of panels each (default: "
                   "every joint of the recording; one joint: the panels stacked)")
    p.set_defaults(func=run)
