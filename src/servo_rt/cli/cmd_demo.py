"""``servo-rt demo``: the paper's moves, end to end, with their numbers and plots."""
from __future__ import annotations

import argparse
import math
import sys
from importlib import resources
from pathlib import Path

import numpy as np

from servo_rt.core import sample
from servo_rt.errors import InputError
from servo_rt.inputs import check_memory, int_range, output_dir, positive
from servo_rt.planner import SegmentTable, plan_pvt, plan_septic
from servo_rt.planner.csvio import read_waypoints


def nine_points_path() -> Path:
    return Path(str(resources.files("servo_rt") / "data" / "paper-nine-points.csv"))


def planner_section(out: Path, dt: float) -> list[str]:
    wps = read_waypoints(nine_points_path())[""]
    lines = [("Planner: the paper's nine points (Section 4.1), sampled by the C core at "
              f"{dt * 1e3:g} ms"), ""]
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


def offline_section(out: Path) -> list[str]:
    """The Fig. 9 session in the offline simulator only (when no virtual bus is available)."""
    from servo_rt.demo.moves import SESSION
    from servo_rt.demo.report import table_lines
    from servo_rt.demo.stage import offline_only, paper_fig9_metrics

    _, metrics = offline_only()
    paper = paper_fig9_metrics()
    labels = {s.key: s.short for s in SESSION}
    results = {k: {"offline": m, "paper": paper.get(k, {})} for k, m in metrics.items()}
    lines = [("Offline simulator only: the Fig. 9 moves (162 rad motor side in 0.82 s), "
              "window 0.82 .. 2 s"),
             ("  offline: the CAN loop timing; paper: servo-rt paper fig9 (no transport delay, "
              "ideal torque)")]
    lines += table_lines(results, labels, columns=("offline", "paper"),
                         headers={"offline": "offline", "paper": "paper"})
    tr, se = metrics["trapezoid_pid"], metrics["septic_ff_pid"]
    lines.append(f"  residual ratio trapezoid/septic: offline "
                 f"{tr['residual_accel_rms'] / se['residual_accel_rms']:.0f}x")
    return lines


#: the default output folder (made with its parents; a given --out needs its parent)
DEFAULT_OUT = "out/demo"


def check(args: argparse.Namespace) -> Path:
    """The options of ``servo-rt demo``, checked before anything runs; the output folder."""
    positive("--dt", args.dt)
    span = read_waypoints_span()
    # the planner section samples two plans; per sample: t and five states, sample()'s copy
    check_memory(f"--dt {args.dt:g}", 2 * (span / args.dt + 2), 3 * 6 * 8, "samples",
                 hint=f"{span:g} s of trajectory; use a larger --dt")
    int_range("--rt-priority", args.rt_priority, 0, 99)
    if args.robot and args.offline:
        raise InputError("--robot --offline: the robot demo runs over CAN only (the offline "
                         "comparison is part of it)")
    if not args.channel:
        raise InputError("--channel: must name a SocketCAN interface, e.g. vcan0")
    if args.out is None:
        return Path(DEFAULT_OUT).resolve()
    return output_dir("--out", args.out).resolve()


def read_waypoints_span() -> float:
    """s from the first to the last of the paper's nine points."""
    wps = read_waypoints(nine_points_path())[""]
    return float(sum(w.T or 0.0 for w in wps[:-1]))


def run(args: argparse.Namespace) -> int:
    import subprocess
    import time

    from servo_rt.demo.bus import choose_bus

    t0 = time.monotonic()
    out = check(args)
    out.mkdir(parents=args.out is None, exist_ok=True)
    if args.robot:
        return run_robot(args, out, t0)
    for line in planner_section(out, args.dt):
        print(line)
    print()
    sys.stdout.flush()
    bus = choose_bus(args.bus, args.channel)
    if not bus.usable:
        for line in offline_section(out):
            print(line)
        print()
        print(f"servo-rt demo: the CAN part did not run: {bus.missing}", file=sys.stderr)
        print("servo-rt demo: run as root (a private network namespace for udp_multicast) or "
              "create vcan0, or pass --offline for the offline part alone", file=sys.stderr)
        return 0 if args.offline else 3
    if args.offline:
        for line in offline_section(out):
            print(line)
        return 0
    print(f"Fig. 9 over CAN: simulated CiA 402 drive (servo-rt plant) + servo daemon (servo-rt "
          f"run) on {bus.description}", flush=True)
    if bus.kind == "socketcan":
        from servo_rt.demo.stage import Progress, run_stage

        return run_stage(out, bus.interface or "socketcan", bus.channel or args.channel,
                         bus.description, rt_priority=args.rt_priority, progress=Progress(t0))
    from servo_rt.bus.netns import netns_command

    argv = [sys.executable, "-m", "servo_rt.demo.stage", "--out", str(out), "--interface",
            bus.interface or "udp_multicast", "--channel", bus.channel or "", "--bus",
            "udp_multicast in a private network namespace", "--rt-priority",
            str(args.rt_priority), "--t0-offset", f"{time.monotonic() - t0:.3f}"]
    try:
        rc = subprocess.run(netns_command(argv), check=False).returncode
    except KeyboardInterrupt:
        return 130
    if rc not in (0, 1, 2, 130):
        print(f"servo-rt demo: error: the bus part inside the network namespace exited with "
              f"status {rc} (unshare --net / ip set-up failed?)", file=sys.stderr)
    return rc


def run_robot(args: argparse.Namespace, out: Path, t0: float) -> int:
    """The 6-joint arm over three buses: vcan0..vcan2 if they exist, else three udp_multicast
    groups in a private network namespace."""
    import subprocess
    import time

    from servo_rt.demo.bus import choose_bus, vcan_state
    from servo_rt.demo.robot_config import GROUPS, PORTS

    bus = choose_bus(args.bus, "vcan0")
    vcans = [f"vcan{b}" for b in range(3)]
    if bus.kind == "socketcan" and all(vcan_state(v) for v in vcans):
        from servo_rt.demo.robot import run_robot_stage
        from servo_rt.demo.stage import Progress

        print("The 6-joint arm over CAN: 3 simulated drive processes + servo daemon on "
              f"{', '.join(vcans)}", flush=True)
        return run_robot_stage(out, "socketcan", vcans, [None] * 3, "SocketCAN vcan0..vcan2",
                               rt_priority=args.rt_priority, progress=Progress(t0))
    if bus.kind == "socketcan" or not bus.usable:
        bus = choose_bus("netns", "vcan0")
    if not bus.usable:
        print(f"servo-rt demo: the robot demo did not run: {bus.missing}", file=sys.stderr)
        print("servo-rt demo: run as root (a private network namespace for udp_multicast) or "
              "create vcan0, vcan1 and vcan2", file=sys.stderr)
        return 3
    from servo_rt.bus.netns import netns_command

    print("The 6-joint arm over CAN: 3 simulated drive processes + servo daemon on 3 "
          "udp_multicast groups in a private network namespace", flush=True)
    argv = [sys.executable, "-m", "servo_rt.demo.robot", "--out", str(out), "--interface",
            "udp_multicast", "--channels", ",".join(GROUPS), "--ports",
            ",".join(map(str, PORTS)), "--bus",
            "3 udp_multicast groups in a private network namespace", "--rt-priority", str(args.rt_priority), "--t0-offset",
            f"{time.monotonic() - t0:.3f}"]
    try:
        return subprocess.run(netns_command(argv), check=False).returncode
    except KeyboardInterrupt:
        return 130


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the paper's moves and print their numbers",
                       description="Plan the paper's nine points; then run the paper's Fig. 9 "
                       "move (trapezoid + PID out, septic + feed-forward + PID back) through "
                       "the servo daemon and the simulated CiA 402 drive on the best virtual "
                       "bus (vcan0, else udp_multicast in a private network namespace, which "
                       "needs root), and print the residual vibration beside the offline "
                       "simulator's. Exit status 0 on success, 1 if the run failed, 3 if no "
                       "virtual bus is available.")
    p.add_argument("--out", default=None, help="folder for plots, logs and the JSON "
                   f"report (default {DEFAULT_OUT}; a given folder's parent must exist)")
    p.add_argument("--dt", type=float, default=0.0005, help="sampling period of the planner "
                   "section in s (0.0005)")
    p.add_argument("--bus", choices=("auto", "vcan", "netns"), default="auto",
                   help="auto (default): vcan0 if it exists, else a private network namespace")
    p.add_argument("--channel", default="vcan0", help="SocketCAN interface (default vcan0)")
    p.add_argument("--rt-priority", type=int, default=70, help="SCHED_FIFO priority of the "
                   "simulated drive process (default 70; the daemon's is in its TOML)")
    p.add_argument("--offline", action="store_true", help="run only the offline parts (no bus)")
    p.add_argument("--robot", action="store_true", help="the simulated 6-joint arm on 3 CAN "
                   "buses instead (data/robot6-sim.toml + robot6-plant.toml): a joint-space "
                   "move out with a trapezoid, back with the septic + feed-forward; per joint "
                   "residual vibration, tracking, arrival tick; per bus the load")
    p.set_defaults(func=run)
