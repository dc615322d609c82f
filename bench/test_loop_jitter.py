"""Loop jitter at 2 kHz: the bare C clock_nanosleep loop, the daemon's Python loop thread
(idle, and with a busy Python thread beside it) and cyclictest, side by side in one run.

    .venv/bin/python -m pytest bench/test_loop_jitter.py -s --benchmark-enable

Prints the table of `servo-rt bench loop` (p50, p99, p99.9, max, overruns, in us) and the
ratios to the bare loop of this run. No assertion on the figures (a shared VM's latency varies
run to run; the ratio is the result). SERVO_RT_BENCH_S sets the seconds per scenario (default
2). The issue's full run -- the real daemon for 30 s with a client streaming waypoints -- is
bench/test_daemon_jitter.py (docs/benchmarks.md).
"""
from __future__ import annotations

import os

from servo_rt.bench.loop_jitter import run_benchmark


def test_loop_jitter(benchmark):
    seconds = float(os.environ.get("SERVO_RT_BENCH_S", "2"))
    holder = {}

    def run():
        holder["report"] = run_benchmark(0.0005, seconds, busy=1, priority=80, mlock=True)

    benchmark.pedantic(run, rounds=1, iterations=1)
    report = holder["report"]
    print()
    print(report.table())
    for name, r in report.ratios().items():
        benchmark.extra_info[f"{name} p99 ratio"] = r["p99"]
    names = [r.name for r in report.results]
    assert names[:3] == ["bare C", "servo thread", "servo thread + 1 busy"]
