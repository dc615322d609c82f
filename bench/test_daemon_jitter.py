"""The real daemon at 2 kHz while a client streams waypoints and polls status, beside the bare
C clock_nanosleep loop and cyclictest in the same run (issue 5's benchmark, with issue 9's
GIL-hog phase).

    .venv/bin/python -m pytest bench/test_daemon_jitter.py -s --benchmark-enable

Runs ``servo-rt bench daemon``: the simulated drive and the daemon in their own processes inside
a private network namespace created for the run (udp_multicast; needs root, skipped otherwise),
once without and once with a GIL hog (a Python thread of the daemon holding the GIL for 50 ms
once a second), each 30 s of streaming ``append`` requests (singular and regular waypoints,
back and forth) with ``status`` polled at 20 Hz, and the bare loop and cyclictest for 15 s
before and 15 s after. Prints the table (p50, p99, p99.9, max, overruns of the servo thread's
start latency, SYNC out and cycle time, in us) with the ratios to the bare loop of this run;
the goals (start p99 within 1.2x, SYNC out p99 within 1.5x of the bare loop's p99, with the
hog) are reported, not asserted: a shared VM's latency varies from run to run
(docs/benchmarks.md). Asserted: the run completed and produced the table.

SERVO_RT_BENCH_DAEMON_S sets the seconds of streaming (default 30, the issue's minimum; e.g. 5
for a quick local run); the baselines take as long, split before/after.

``robot``: the same with the simulated 6-joint arm (``--robot``: 6 axes on 3 buses at 1 ms, one
simulated drive process per bus; issue 10's goal: start p99 within 1.2x of the bare loop's,
with the hog), the GIL-hog run only.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from servo_rt.bus.netns import netns_available

VARIANTS = {"axis": [], "robot": ["--robot", "--gil-hog", "on"]}


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_daemon_jitter(benchmark, tmp_path, variant):
    why = netns_available()
    if why is not None:
        pytest.skip(f"bench daemon: {why}")
    seconds = float(os.environ.get("SERVO_RT_BENCH_DAEMON_S", "30"))
    out = tmp_path / "daemon-jitter.json"
    holder = {}

    def run():
        holder["p"] = subprocess.run(
            [sys.executable, "-m", "servo_rt.cli.main", "bench", "daemon", "--duration",
             repr(seconds), "--json", str(out), "-q", *VARIANTS[variant]],
            capture_output=True, text=True, check=False, timeout=180 + 6 * seconds)

    benchmark.pedantic(run, rounds=1, iterations=1)
    p = holder["p"]
    print()
    print(p.stdout)
    assert p.returncode == 0, p.stderr[-3000:]
    doc = json.loads(out.read_text())
    for name, r in doc["ratios_to_bare"].items():
        benchmark.extra_info[f"{name} p99 ratio"] = r["p99"]
    benchmark.extra_info["goal met"] = doc["goal"]["met"]
    results = os.environ.get("BENCH_RESULTS")
    if results:
        os.makedirs(results, exist_ok=True)
        name = "daemon_jitter.json" if variant == "axis" else f"daemon_jitter_{variant}.json"
        with open(os.path.join(results, name), "w") as f:
            json.dump(doc, f, indent=1)
    names = [r["name"] for r in doc["latency"]]
    assert names[0] == "bare C" and "servo thread, GIL hog start" in names
    if variant == "axis":
        assert "servo thread start" in names
    if variant == "axis":
        assert doc["daemon"]["socket"]["path"] == "bus socket"
    assert doc["daemon"]["socket + GIL hog"]["gil_hogs"] > 0
    for path, cl in doc["client"].items():
        if cl["fault"]:  # reported (the figures cover the stream up to it), not failed
            print(f"warning: the {path} path daemon went to FAULT during the stream: "
                  f"{cl['fault']}")
