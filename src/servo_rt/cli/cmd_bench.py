"""``servo-rt bench loop``: loop jitter of this machine, like LinuxCNC's latency-test.

Runs, at one period and in one run: the bare C clock_nanosleep loop, the daemon's C servo
thread (idle, then with busy Python threads and a GIL hog beside it) and cyclictest (if
installed), then
prints p50 / p99 / p99.9 / max latency and overruns in us with the ratios to the bare loop,
and writes a JSON report and, with matplotlib, a histogram PNG.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import (
    PLOT_SUFFIXES,
    check_memory,
    did_you_mean,
    input_file,
    int_range,
    non_negative,
    output_file,
)

OLD_PATHS = ("fast", "python")   # old names of --path socket, transport


#: estimated bytes kept per loop tick and scenario (latency, work and cycle samples, int64,
#: and their sorted copies for the percentiles)
TICK_BYTES = 6 * 8
#: the same for the daemon session: its per-tick timing samples and the recording
DAEMON_TICK_BYTES = 6 * 8 + 128


def _positive(kind: type, what: str) -> Callable[[str], Any]:
    def conv(text: str) -> Any:
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not (math.isfinite(v) and v > 0):
            raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
        return v
    return conv


def _outputs(args: argparse.Namespace) -> None:
    """--json, --plot (and --samples) name files in existing folders, with their suffix."""
    if args.json is not None:
        output_file("--json", args.json, (".json",))
    if args.plot is not None:
        output_file("--plot", args.plot, PLOT_SUFFIXES)
    if getattr(args, "samples", None) is not None:
        output_file("--samples", args.samples, (".npz",))


def _cpu(cpu: int) -> None:
    n = os.cpu_count() or 1
    if not -1 <= cpu < n:
        raise InputError(f"--cpu: must be -1 (no affinity) or 0..{n - 1}, got {cpu}")


def run_loop(args: argparse.Namespace) -> int:
    from servo_rt.bench.loop_jitter import run_benchmark

    int_range("--priority", args.priority, 0, 99)
    if args.busy < 0:
        raise InputError(f"--busy: must be >= 0, got {args.busy}")
    if args.period > 0.1:
        raise InputError(f"--period: {args.period} s is not a servo period (<= 0.1 s)")
    _cpu(args.cpu)
    _outputs(args)
    check_memory("--duration", 4 * args.duration / args.period, TICK_BYTES, "tick samples",
                 hint=f"{args.duration:g} s per scenario at {args.period:g} s")

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"bench loop: {msg}", file=sys.stderr, flush=True)

    report = run_benchmark(args.period, args.duration, busy=args.busy, priority=args.priority,
                           cpu=args.cpu, mlock=not args.no_mlock, rounds=args.rounds,
                           cyclictest=not args.no_cyclictest,
                           progress=progress)
    return _emit(report, args, "loop")


DAEMON_DOC = """Jitter of the real daemon loop while a client streams waypoints and polls status.

In one run: the bare C clock_nanosleep loop and cyclictest (half of --baseline before, half
after), and between them the simulated drive (servo-rt plant) and the daemon in their own
processes, this process streaming `append` requests (a continuous back-and-forth stream of
singular and regular waypoints) and polling `status`, once with no GIL hog and once with a
Python thread of the daemon holding the GIL for 50 ms once a second. Prints the servo
thread's start latency, SYNC out, cycle and work (p50, p99, p99.9, max, overruns) with the
ratios to the bare loop (goals: start p99 within 1.2x, SYNC out p99 within 1.5x, with the
hog on). udp_multicast runs only inside a private network namespace, which this command
creates itself (needs root).
"""


def _daemon_argv(args: argparse.Namespace) -> list[str]:
    """The options of this invocation, for the re-run inside the network namespace."""
    out = ["--period", repr(args.period), "--duration", repr(args.duration), "--idle",
           repr(args.idle), "--priority", str(args.priority), "--cpu", str(args.cpu),
           "--plant-priority", str(args.plant_priority), "--status-hz", repr(args.status_hz),
           "--in-netns"]
    if args.baseline is not None:
        out += ["--baseline", repr(args.baseline)]
    out += ["--path", args.path, "--gil-hog", args.gil_hog]
    for opt in ("config", "plant_config", "json", "plot", "samples"):
        v = getattr(args, opt)
        if v is not None:
            out += [f"--{opt.replace('_', '-')}", str(Path(v).resolve())]
    if args.no_cyclictest:
        out.append("--no-cyclictest")
    if args.quiet:
        out.append("-q")
    return out


def run_daemon(args: argparse.Namespace) -> int:
    import os
    import subprocess

    from servo_rt.bench import daemon_jitter as bd

    int_range("--priority", args.priority, 0, 99)
    int_range("--plant-priority", args.plant_priority, 0, 99)
    if args.robot:
        if args.config is not None or args.plant_config is not None:
            raise InputError("--robot: the 6-joint arm's own files; give --robot or "
                             "--config/--plant-config")
        from servo_rt.demo.robot_config import shipped_paths

        plant, daemon = shipped_paths()
        args.config, args.plant_config = str(daemon), str(plant)
        args.robot = False                   # the re-run inside the namespace gets the files
    if args.period is None:
        from servo_rt.daemon.config import example_config_path, load_config

        args.period = load_config(input_file("--config", args.config)
                                  if args.config else example_config_path()).loop.period_s
    if args.period > 0.1:
        raise InputError(f"--period: {args.period} s is not a servo period (<= 0.1 s)")
    non_negative("--idle", args.idle)
    if args.plant_config is not None:
        from servo_rt.drive.config import PlantFile

        if args.config is None:
            raise InputError("--plant-config: give the daemon --config of those nodes too")
        PlantFile.load(input_file("--plant-config", args.plant_config))
    _cpu(args.cpu)
    _outputs(args)
    paths = _paths(args.path)
    known = (*bd.PATHS, *OLD_PATHS)
    for name in paths:
        if name not in known:
            raise InputError(f"--path: unknown exchange {name!r}{did_you_mean(name, known)} "
                             f"(one of {', '.join(bd.PATHS)})")
    if not paths:
        raise InputError(f"--path: name at least one exchange ({', '.join(bd.PATHS)})")
    hogs = {"off": (False,), "on": (True,), "both": (False, True)}.get(args.gil_hog)
    if hogs is None:
        raise InputError(f"--gil-hog: {args.gil_hog!r}: one of off, on, both")
    if args.config is not None:
        from servo_rt.daemon.config import load_config

        load_config(input_file("--config", args.config))
    baseline = args.baseline if args.baseline is not None else args.duration
    check_memory("--duration", len(paths) * len(hogs) * (args.idle + args.duration + 60) / args.period
                 + 2 * baseline / args.period, DAEMON_TICK_BYTES, "tick samples",
                 hint=f"{args.duration:g} s at {args.period:g} s")
    if bd.needs_netns(args.config) and not bd.in_private_netns():
        if args.in_netns:
            raise InputError("bench daemon: still not in a private network namespace after "
                             "unshare --net; refusing to open udp_multicast")
        from servo_rt.bus.netns import netns_available

        why = netns_available()
        if why is not None:
            print(f"bench daemon: udp_multicast needs a private network namespace: {why}. "
                  "Run as root, or give --config with a SocketCAN bus (vcan0).", file=sys.stderr)
            return 2
        return subprocess.run(bd.session_argv(_daemon_argv(args)), check=False,
                              env={**os.environ, "PYTHONUNBUFFERED": "1"}).returncode

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"bench daemon: {msg}", file=sys.stderr, flush=True)

    report = bd.run_session(args.period, args.duration, baseline_s=args.baseline,
                            idle_s=args.idle, priority=args.priority, cpu=args.cpu,
                            plant_priority=args.plant_priority, status_hz=args.status_hz,
                            config=args.config, cyclictest=not args.no_cyclictest,
                            paths=paths, hog=hogs, progress=progress,
                            plant_config=args.plant_config)
    if args.samples is not None:
        report.write_samples(args.samples)
        print(f"wrote {args.samples}", file=sys.stderr)
    return _emit(report, args, "daemon")


def _paths(spec: str) -> tuple[str, ...]:
    """--path: 'socket,transport' -> ('socket', 'transport')."""
    return tuple(x.strip() for x in spec.split(",") if x.strip())


def _emit(report: Any, args: argparse.Namespace, name: str) -> int:
    """Print the table; write the JSON report and the plot if asked."""
    print(report.table(), flush=True)
    if args.json:
        report.write_json(args.json)
        print(f"wrote {args.json}", file=sys.stderr)
    if args.plot:
        if report.plot(args.plot):
            print(f"wrote {args.plot}", file=sys.stderr)
        else:
            print(f"bench {name}: matplotlib not installed; no plot (pip install "
                  "servo-rt[plot])", file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks of this machine (loop jitter, daemon jitter)",
                       description=__doc__.splitlines()[0])
    bsub = p.add_subparsers(dest="bench", metavar="WHAT", required=True)
    lp = bsub.add_parser("loop", help="loop latency: bare C vs the C servo thread vs cyclictest",
                         description=__doc__)
    lp.add_argument("--period", type=_positive(float, "--period"), default=0.0005,
                    help="loop period in s (default 0.0005 = 2 kHz)")
    lp.add_argument("--duration", type=_positive(float, "--duration"), default=10.0,
                    help="s per scenario (default 10)")
    lp.add_argument("--rounds", type=_positive(int, "--rounds"), default=1,
                    help="interleave the scenarios in this many rounds (default 1)")
    lp.add_argument("--busy", type=int, default=1,
                    help="busy Python threads beside the loop in the extra scenario (0: none)")
    lp.add_argument("--priority", type=int, default=80,
                    help="SCHED_FIFO priority of the loops (0: SCHED_OTHER; default 80)")
    lp.add_argument("--cpu", type=int, default=-1, help="pin the loops to this CPU")
    lp.add_argument("--no-mlock", action="store_true", help="do not mlockall")
    lp.add_argument("--no-cyclictest", action="store_true", help="skip cyclictest")
    lp.add_argument("--json", type=Path, help="write the JSON report here")
    lp.add_argument("--plot", type=Path, help="write a histogram PNG here (needs matplotlib)")
    lp.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    lp.set_defaults(func=run_loop)
    dp = bsub.add_parser("daemon", help="jitter of the real daemon loop while a client streams",
                         description=DAEMON_DOC,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    dp.add_argument("--period", type=_positive(float, "--period"), default=None,
                    help="loop period in s; must match [loop].period_s (default: the "
                         "configuration's, 0.0005 for the example)")
    dp.add_argument("--duration", type=_positive(float, "--duration"), default=30.0,
                    help="s of streaming (default 30, the issue's minimum)")
    dp.add_argument("--baseline", type=_positive(float, "--baseline"), default=None,
                    help="s of the bare loop and of cyclictest, half before and half after "
                         "(default: --duration)")
    dp.add_argument("--idle", type=float, default=3.0,
                    help="s enabled and holding with no client traffic before the stream "
                         "(default 3)")
    dp.add_argument("--priority", type=int, default=80,
                    help="SCHED_FIFO priority of the daemon loop and the baselines (default 80)")
    dp.add_argument("--plant-priority", type=int, default=70,
                    help="SCHED_FIFO priority of the simulated drive process (0: none; "
                         "default 70)")
    dp.add_argument("--cpu", type=int, default=-1,
                    help="pin the loops (bare, cyclictest, the daemon's) to this CPU and keep "
                         "the daemon's other threads, the simulated drive and the client off it")
    dp.add_argument("--status-hz", type=_positive(float, "--status-hz"), default=20.0,
                    help="status polls per s (default 20)")
    dp.add_argument("--path", default="socket",
                    help="how the servo thread reaches the bus, one run each, in this order: "
                         "'socket' (the bus's own socket: the default of servo-rt run on "
                         "SocketCAN and udp_multicast), 'transport' (the Python transport of "
                         "buses without a socket), 'deadline' (the socket, with every tick "
                         "read, computed and sent at its deadline: [loop] compute_ahead = "
                         "false, the baseline of computing ahead), 'sleep' (the socket, "
                         "sleeping to each deadline: [loop] wake_early_us = 0, the baseline of "
                         "the early wake-up); the goal is judged on the first (default socket)")
    dp.add_argument("--gil-hog", default="both",
                    help="the GIL-hog phase: 'off', 'on' or 'both' (one run without, then one "
                         "with; default both)")
    dp.add_argument("--robot", action="store_true",
                    help="the simulated 6-joint arm: 6 axes on 3 buses at 1 ms "
                         "(data/robot6-sim.toml, one simulated drive process per bus from "
                         "data/robot6-plant.toml)")
    dp.add_argument("--plant-config", metavar="PLANT.toml",
                    help="a [[nodes]] plant file: one simulated drive process per bus of "
                         "--config (bus b = its b-th [[buses]] table)")
    dp.add_argument("--config", help="daemon axis.toml (default: the example for the "
                    "simulated drive, udp_multicast)")
    dp.add_argument("--no-cyclictest", action="store_true", help="skip cyclictest")
    dp.add_argument("--json", type=Path, help="write the JSON report here")
    dp.add_argument("--plot", type=Path, help="write a histogram PNG here (needs matplotlib)")
    dp.add_argument("--samples", type=Path, help="write every row's per-tick samples (ns, in "
                    "tick order) to this .npz")
    dp.add_argument("--in-netns", action="store_true", help=argparse.SUPPRESS)
    dp.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    dp.set_defaults(func=run_daemon)
