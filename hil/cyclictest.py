#!/usr/bin/env python3
"""Run cyclictest (Debian rt-tests) and summarise its wake-up latency: p50, p99, p99.9, max.

The timing benchmark runs this beside the servo loop in the same run (absolute latencies on the
shared 2-core VMs vary from run to run; compare ratios). The exact invocation is::

    cyclictest -m -p 80 -i 500 -l LOOPS -q -h HIST_US --histfile=H --json=J [-a CPU]

``-q`` prints nothing during the run; ``-h HIST_US`` keeps a 1-us histogram up to HIST_US us
(only its non-empty buckets go to the JSON); ``--json`` (rt-tests >= 2.0; Debian 12 has 2.4)
gives per thread: ``histogram`` {us: count}, ``cycles``, ``min``, ``max``, ``avg``. Samples above
HIST_US are not in the histogram (``cycles - sum(histogram)`` overflows); they are counted and
taken at ``max`` for the percentiles, which is an upper bound. ``-p 80`` (SCHED_FIFO) and ``-m``
(mlockall) need root or CAP_SYS_NICE / CAP_IPC_LOCK; ``run_cyclictest(priority=None)`` runs
without them.

Library::

    from cyclictest import run_cyclictest
    r = run_cyclictest(interval_us=500, loops=20000)        # 10 s at 2 kHz
    r.p50_us, r.p99_us, r.p999_us, r.max_us, r.overflows, r.as_dict()

CLI::

    python hil/cyclictest.py [--interval 500] [--loops 20000] [--priority 80] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = ["CyclictestError", "CyclictestResult", "parse_json", "percentile", "run_cyclictest"]


class CyclictestError(RuntimeError):
    pass


@dataclass
class CyclictestResult:
    """Wake-up latency of one cyclictest thread, in microseconds."""

    interval_us: int
    loops: int
    cycles: int
    priority: int | None
    min_us: float
    avg_us: float
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    overflows: int  # samples above the histogram range (taken at max_us in the percentiles)
    command: list[str]
    version: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    def table(self) -> str:
        return (f"cyclictest -i {self.interval_us} ({self.cycles} cycles, "
                f"prio {self.priority if self.priority is not None else 'none'}): "
                f"min {self.min_us:.0f}  p50 {self.p50_us:.0f}  p99 {self.p99_us:.0f}  "
                f"p99.9 {self.p999_us:.0f}  max {self.max_us:.0f} us  "
                f"(avg {self.avg_us:.1f}, overflows {self.overflows})")


def percentile(hist: Mapping[int, int], total: int, q: float, overflow_value: float) -> float:
    """Nearest-rank percentile ``q`` (0..100) of ``total`` samples whose values are in ``hist``
    ({value: count}) plus ``total - sum(hist)`` samples above it, valued at ``overflow_value``."""
    if total <= 0:
        return math.nan
    rank = max(1, math.ceil(q / 100.0 * total))
    seen = 0
    for value in sorted(hist):
        seen += hist[value]
        if seen >= rank:
            return float(value)
    return float(overflow_value)


def parse_json(doc: Mapping[str, Any], thread: str = "0") -> dict[str, float | int]:
    """Summary of one thread of a cyclictest --json document (see the module docstring)."""
    try:
        t = doc["thread"][thread]
        hist = {int(k): int(v) for k, v in t.get("histogram", {}).items()}
        cycles = int(t["cycles"])
        mx = float(t["max"])
    except (KeyError, TypeError, ValueError) as e:
        raise CyclictestError(f"unexpected cyclictest JSON (thread {thread}): {e!r}") from e
    overflows = max(0, cycles - sum(hist.values()))
    return {
        "cycles": cycles,
        "min_us": float(t["min"]),
        "avg_us": float(t["avg"]),
        "max_us": mx,
        "p50_us": percentile(hist, cycles, 50, mx),
        "p99_us": percentile(hist, cycles, 99, mx),
        "p999_us": percentile(hist, cycles, 99.9, mx),
        "overflows": overflows,
    }


def run_cyclictest(
    interval_us: int = 500,
    loops: int = 20000,
    *,
    priority: int | None = 80,
    mlock: bool = True,
    cpu: int | None = None,
    hist_us: int = 100_000,
    timeout: float | None = None,
    extra_args: Sequence[str] = (),
    binary: str = "cyclictest",
) -> CyclictestResult:
    """Run one cyclictest thread for ``loops`` wake-ups every ``interval_us`` and summarise it.

    Raises CyclictestError if cyclictest is missing or fails (e.g. -p without permission).
    """
    exe = shutil.which(binary)
    if exe is None:
        raise CyclictestError("cyclictest not found: apt-get install rt-tests (hil/setup-ci.sh)")
    if timeout is None:
        timeout = 30 + 3 * loops * interval_us / 1e6
    with tempfile.TemporaryDirectory(prefix="hil-cyclictest-") as d:
        js, hf = Path(d) / "ct.json", Path(d) / "ct.hist"
        cmd = [exe, "-i", str(interval_us), "-l", str(loops), "-q",
               "-h", str(hist_us), f"--histfile={hf}", f"--json={js}"]
        if mlock:
            cmd.insert(1, "-m")
        if priority is not None:
            cmd[2:2] = ["-p", str(priority)]
        if cpu is not None:
            cmd += ["-a", str(cpu)]
        cmd += list(extra_args)
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
        except subprocess.TimeoutExpired as e:
            raise CyclictestError(f"cyclictest timed out after {timeout:.0f} s") from e
        if p.returncode != 0 or not js.exists():
            raise CyclictestError(f"{' '.join(cmd)} failed ({p.returncode}): "
                                  f"{(p.stderr or p.stdout).strip()[-500:]}")
        doc = json.loads(js.read_text())
    s = parse_json(doc)
    return CyclictestResult(
        interval_us=interval_us, loops=loops, priority=priority, command=cmd,
        version=str(doc.get("rt_test_version:", doc.get("rt_test_version", ""))),
        **s,  # type: ignore[arg-type]
    )


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cyclictest.py", description=__doc__.splitlines()[0])
    ap.add_argument("--interval", type=int, default=500, help="us (default 500 = 2 kHz)")
    ap.add_argument("--loops", type=int, default=20000, help="wake-ups (default 20000 = 10 s)")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority; 0 = none")
    ap.add_argument("--no-mlock", action="store_true")
    ap.add_argument("--cpu", type=int, default=None, help="pin to this CPU (-a)")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    args = ap.parse_args(argv)
    try:
        r = run_cyclictest(args.interval, args.loops, priority=args.priority or None,
                           mlock=not args.no_mlock, cpu=args.cpu)
    except CyclictestError as e:
        print(f"cyclictest.py: {e}", file=sys.stderr)
        return 1
    print(json.dumps(r.as_dict(), indent=2) if args.json else r.table())
    return 0


if __name__ == "__main__":
    sys.exit(main())
