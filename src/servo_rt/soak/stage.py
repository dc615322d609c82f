"""The soak inside a private network namespace (``servo-rt soak`` re-executes this there):

    python -m servo_rt.soak.stage --out DIR --duration S [--period S] [--seed N] ...

Prints progress lines and the summary; writes DIR/soak.json. Exit status 0 when every
check passed, 1 when one failed, 2 on a refused set-up (not in a private namespace).
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from servo_rt.jsonreport import write_json
from servo_rt.soak.faults import KINDS


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="out/soak", help="folder for soak.json, the logs and "
                   "the segments' files (default out/soak)")
    p.add_argument("--duration", type=float, default=60.0, help="s of soak (default 60)")
    p.add_argument("--period", type=float, default=0.0005,
                   help="s, the daemon's control period (default 0.0005 = 2 kHz)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--fault-every", type=float, default=6.0,
                   help="s, mean time between injected faults (default 6)")
    p.add_argument("--faults", default=",".join(KINDS),
                   help=f"comma-separated fault kinds (default all: {','.join(KINDS)})")
    p.add_argument("--segment", type=float, default=600.0,
                   help="s, restart the drive and the daemon this often (bounds a "
                   "recording's size; default 600)")
    p.add_argument("--keep", action="store_true",
                   help="keep every segment's recording and drive log")
    p.add_argument("--progress", type=float, default=10.0,
                   help="s between progress lines (default 10)")


def check_arguments(a: argparse.Namespace) -> tuple[str, ...]:
    """The fault kinds; InputError naming the argument for a bad value."""
    from servo_rt.errors import InputError
    from servo_rt.inputs import output_dir

    for name in ("duration", "period", "fault_every", "segment", "progress"):
        v = getattr(a, name)
        if not 0 < v < float("inf"):
            raise InputError(f"--{name.replace('_', '-')}: must be a number > 0, got {v:g}")
    if not 0.0001 <= a.period <= 0.01:
        raise InputError(f"--period: {a.period:g} s is outside 0.0001 .. 0.01 s")
    kinds = tuple(k.strip() for k in a.faults.split(",") if k.strip())
    for k in kinds:
        if k not in KINDS:
            raise InputError(f"--faults: unknown fault kind {k!r} (kinds: {', '.join(KINDS)})")
    if not kinds:
        raise InputError("--faults: no fault kind given")
    output_dir("--out", a.out)
    return kinds


def main(argv: Sequence[str] | None = None) -> int:
    from servo_rt.bus import netns_is_private
    from servo_rt.demo.stage import Progress
    from servo_rt.errors import InputError
    from servo_rt.soak.runner import Soak, SoakOptions, summary_lines

    ap = argparse.ArgumentParser(prog="python -m servo_rt.soak.stage")
    add_arguments(ap)
    a = ap.parse_args(argv)
    try:
        kinds = check_arguments(a)
    except InputError as exc:
        print(f"servo-rt soak: error: {exc}", file=sys.stderr)
        return 2
    if not netns_is_private():
        print("servo-rt soak: error: refusing udp_multicast outside a private network "
              "namespace (run servo-rt soak, which makes one)", file=sys.stderr)
        return 2
    out = Path(a.out)
    opts = SoakOptions(out=out, duration_s=a.duration, period_s=a.period, seed=a.seed,
                       fault_every_s=a.fault_every, kinds=kinds, segment_s=a.segment,
                       keep=a.keep, progress_s=a.progress)
    try:
        report = Soak(opts, Progress()).run()
    except KeyboardInterrupt:
        print("servo-rt soak: interrupted", file=sys.stderr)
        return 130
    path = write_json(out / "soak.json", report)
    print()
    for line in summary_lines(report):
        print(line)
    print(f"  report: {path}")
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
