"""``servo-rt bench loop``: loop jitter of this machine, like LinuxCNC's latency-test.

Runs, at one period and in one run: the bare C clock_nanosleep loop, the daemon's Python loop
thread (idle, then with busy Python threads beside it) and cyclictest (if installed), then
prints p50 / p99 / p99.9 / max latency and overruns in us with the ratios to the bare loop,
and writes a JSON report and, with matplotlib, a histogram PNG.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from servo_rt.errors import InputError


def _positive(kind: type, what: str):
    def conv(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what}: not a number: {text!r}") from None
        if not v > 0:
            raise argparse.ArgumentTypeError(f"{what}: must be > 0, got {text}")
        return v
    return conv


def run_loop(args: argparse.Namespace) -> int:
    from servo_rt.daemon.jitter import run_benchmark

    if not 0 <= args.priority <= 99:
        raise InputError(f"--priority: must be 0..99, got {args.priority}")
    if args.busy < 0:
        raise InputError(f"--busy: must be >= 0, got {args.busy}")
    if args.period > 0.1:
        raise InputError(f"--period: {args.period} s is not a servo period (<= 0.1 s)")

    def progress(msg: str) -> None:
        if not args.quiet:
            print(f"bench loop: {msg}", file=sys.stderr, flush=True)

    report = run_benchmark(args.period, args.duration, busy=args.busy, priority=args.priority,
                           cpu=args.cpu, mlock=not args.no_mlock, rounds=args.rounds,
                           switch_interval_s=args.switch_interval, cyclictest=not args.no_cyclictest,
                           progress=progress)
    print(report.table())
    if args.json:
        report.write_json(args.json)
        print(f"wrote {args.json}", file=sys.stderr)
    if args.plot:
        if report.plot(args.plot):
            print(f"wrote {args.plot}", file=sys.stderr)
        else:
            print("bench loop: matplotlib not installed; no plot (pip install servo-rt[plot])",
                  file=sys.stderr)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks of this machine (loop jitter)",
                       description=__doc__.splitlines()[0])
    bsub = p.add_subparsers(dest="bench", metavar="WHAT")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])
    lp = bsub.add_parser("loop", help="loop latency: bare C vs Python loop thread vs cyclictest",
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
    lp.add_argument("--switch-interval", type=float, default=2e-5,
                    help="sys.setswitchinterval while the Python loop runs, s (default 2e-5; 0: keep 5 ms)")
    lp.add_argument("--no-mlock", action="store_true", help="do not mlockall")
    lp.add_argument("--no-cyclictest", action="store_true", help="skip cyclictest")
    lp.add_argument("--json", type=Path, help="write the JSON report here")
    lp.add_argument("--plot", type=Path, help="write a histogram PNG here (needs matplotlib)")
    lp.add_argument("-q", "--quiet", action="store_true", help="no progress on stderr")
    lp.set_defaults(func=run_loop)
