"""The loop-jitter benchmark behind ``servo-rt bench loop`` (like LinuxCNC's latency-test).

At one period, in one run, side by side:

* ``bare C``: ``srt_rt_bare_loop``, an empty clock_nanosleep(TIMER_ABSTIME) loop in C (the
  baseline: what this machine gives any periodic thread);
* ``servo thread``: the daemon's C servo thread (csrc/servo.c) with one axis on a socketpair
  (every cycle: drain, the axis' decisions, RPDO, SYNC, status and telemetry), other Python
  threads idle;
* ``servo thread + N busy``: the same while N Python threads stay busy the way the control
  server and the planner are (JSON decoding and encoding of waypoint messages) and one of
  them holds the GIL for 50 ms once a second (a pure-Python loop, switch interval 1 s);
* ``cyclictest`` (rt-tests), if installed.

The absolute figures on a shared VM vary from run to run; the ratios to the bare loop measured
in the same run are the result. ``rounds`` > 1 interleaves the scenarios (A B C A B C ...) so
that a noisy minute hurts them all alike.

The servo thread's latency is its wake latency: its cycle is C from the wake-up on (it never
takes the GIL).
"""
from __future__ import annotations

import importlib.util
import json
import math
import platform
import re
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import numpy as np

from servo_rt.daemon.rt import (
    CpuDmaLatency,
    LatencyStats,
    RtLoop,
    RtSettings,
    apply_thread_rt,
    thread_sched,
)
from servo_rt.jsonreport import write_json


@dataclass
class ScenarioResult:
    name: str
    period_s: float
    ticks: int
    overruns: int
    missed: int
    latency: LatencyStats                  # wake latency
    wake: LatencyStats | None = None       # wake latency of the servo thread (= latency)
    cycle: LatencyStats | None = None      # start-to-start time
    work: LatencyStats | None = None       # cycle work time
    sched: str = ""
    warnings: list[str] = field(default_factory=list)
    samples_ns: np.ndarray | None = None   # latency samples (not in the JSON)
    note: str = ""
    cycle_samples_ns: np.ndarray | None = None  # start-to-start samples (not in the JSON)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "name": self.name, "period_s": self.period_s, "ticks": self.ticks,
            "overruns": self.overruns, "missed": self.missed, "sched": self.sched,
            "latency_us": self.latency.as_dict(), "warnings": self.warnings, "note": self.note,
        }
        for key in ("wake", "cycle", "work"):
            v = getattr(self, key)
            d[f"{key}_us"] = v.as_dict() if v is not None else None
        if self.samples_ns is not None and self.samples_ns.size:
            us = np.maximum(self.samples_ns, 0) // 1000
            top = int(min(us.max(), 100_000))
            counts = np.bincount(np.minimum(us, top).astype(np.int64), minlength=top + 1)
            d["histogram_us"] = {str(i): int(c) for i, c in enumerate(counts) if c}
        return d


# ---- busy threads ----------------------------------------------------------------------------

def _busy_worker(stop: threading.Event, hog: bool = False) -> None:
    msg = json.dumps({"id": 1, "cmd": "append", "waypoints": [
        {"q": 0.1 * i, "v": None, "a": None, "j": None, "T": 0.05} for i in range(10)]})
    next_hog = time.monotonic() + 1.0
    while not stop.is_set():
        if hog and time.monotonic() >= next_hog:
            gil_hog(0.05)
            next_hog += 1.0
        req = json.loads(msg)
        for wp in req["waypoints"]:
            float(wp["q"]) + float(wp["T"])
        json.dumps({"id": req["id"], "ok": True, "result": {"queued": len(req["waypoints"])}})


def gil_hog(seconds: float) -> None:
    """Hold the GIL for ``seconds``: a pure-Python busy loop with a 1 s switch interval, so
    that no other Python thread runs meanwhile (what a long json.loads or a numpy call under
    the GIL does to a Python loop)."""
    old = sys.getswitchinterval()
    sys.setswitchinterval(1.0)
    try:
        t_end = time.perf_counter() + seconds
        while time.perf_counter() < t_end:
            pass
    finally:
        sys.setswitchinterval(old)


class BusyThreads:
    """N Python threads busy like a control server and a planner, until the block ends; with
    ``hog`` the first of them also holds the GIL for 50 ms once a second."""

    def __init__(self, n: int, hog: bool = False) -> None:
        self.n = n
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=_busy_worker, args=(self._stop, hog and i == 0),
                                          name=f"busy-{i}", daemon=True) for i in range(n)]

    def __enter__(self) -> Self:
        for t in self._threads:
            t.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        for t in self._threads:
            t.join()


# ---- scenarios -------------------------------------------------------------------------------

def run_bare(period_s: float, n: int, rt: RtSettings, policy: str = "skip") -> ScenarioResult:
    """The bare C loop on a fresh thread with the real-time settings applied there."""
    loop = RtLoop(period_s, policy, record=n)
    info: dict[str, Any] = {}

    def body() -> None:
        info["warnings"] = apply_thread_rt(rt)
        pol, prio = thread_sched()
        info["sched"] = f"{pol} {prio}"
        loop.bare(n)

    t = threading.Thread(target=body, name="bare-loop")
    t.start()
    t.join()
    return ScenarioResult("bare C", loop.period_s, loop.ticks, loop.overruns, loop.missed,
                          LatencyStats.from_samples(loop.samples("wake")),
                          cycle=LatencyStats.from_samples(loop.samples("cycle")),
                          sched=info.get("sched", ""), warnings=info.get("warnings", []),
                          samples_ns=loop.samples("wake"), cycle_samples_ns=loop.samples("cycle"))


def run_servo(period_s: float, n: int, rt: RtSettings, *, busy: int = 0, axes: int = 1,
              policy: str = "skip") -> ScenarioResult:
    """The C servo thread for n cycles with ``axes`` axes on one socketpair (nothing answers:
    the axes stay off, every cycle still drains, decides, sends RPDOs and SYNC, publishes
    status and telemetry), with ``busy`` busy Python threads (one of them a GIL hog)."""
    import socket

    from servo_rt.canopen.master import default_plan
    from servo_rt.cia402.units import Scaling
    from servo_rt.core import Axis, PidParams
    from servo_rt.daemon.exchange import LoopLimits, PdoExchange
    from servo_rt.daemon.servo import ServoSettings, ServoThread

    c_end, peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    peer.settimeout(0.05)
    stop = threading.Event()

    def drain() -> None:        # the other end of the "bus": frames read and dropped
        while not stop.is_set():
            try:
                peer.recv(64)
            except (TimeoutError, OSError):
                continue

    servo = ServoThread(ServoSettings(period_s=period_s, overrun=policy,
                                      rt_priority=rt.priority, cpu=rt.cpu,
                                      mlockall=rt.mlockall, record=n + 16))
    keep = []
    b = servo.add_bus(c_end.fileno(), sync_overflow=240)
    for i in range(axes):
        ex = PdoExchange(c_end.fileno(), i + 1, default_plan(), Scaling(65536, 80.0, 0.3),
                         side="motor", limits=LoopLimits(period_s=period_s))
        ax = Axis(PidParams(kp=8.0, ki=200.0, kd=0.03, d_tau=0.0005, i_limit=0.5,
                            out_limit=1.9, dt=period_s))
        servo.add_axis(ex.io, ax.cdata, b)
        keep += [ex, ax]
    reader = threading.Thread(target=drain, name="bus-drain", daemon=True)
    reader.start()
    try:
        with BusyThreads(busy, hog=busy > 0):
            servo.start()
            while int(servo.cdata.loop.ticks) < n and not servo.ended:
                time.sleep(0.01)
            servo.stop()
    finally:
        stop.set()
        reader.join(1.0)
        c_end.close()
        peer.close()
    L = servo.cdata.loop
    wake = servo.samples_in_order("wake")
    name = "servo thread" if busy == 0 else f"servo thread + {busy} busy"
    sched = f"SCHED_FIFO {rt.priority}" if rt.priority and not servo.warnings() else \
        "SCHED_OTHER"
    return ScenarioResult(name, period_s, int(L.ticks), int(L.overruns), int(L.missed),
                          LatencyStats.from_samples(wake),
                          wake=LatencyStats.from_samples(wake),
                          cycle=LatencyStats.from_samples(servo.samples_in_order("cycle")[1:]),
                          work=LatencyStats.from_samples(servo.samples_in_order("work")),
                          sched=sched, warnings=servo.warnings(), samples_ns=wake,
                          note=f"{axes} axis, C cycle; SYNC out p99 "
                               f"{servo.latency('sync').p99_us:.0f} us, compute p50 "
                               f"{servo.latency('compute').p50_us:.2f} us"
                               + (", 50 ms GIL hog once a second" if busy else ""))


def _load_hil_cyclictest() -> Any | None:
    """hil/cyclictest.py of a source checkout, if there is one."""
    path = Path(__file__).resolve().parents[3] / "hil" / "cyclictest.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("servo_rt_hil_cyclictest", path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    try:
        spec.loader.exec_module(mod)
    except Exception:  # noqa: BLE001
        sys.modules.pop(spec.name, None)
        return None
    return mod


def parse_cyclictest_histogram(text: str) -> tuple[dict[int, int], int, float]:
    """({us: count}, overflows, max us) from `cyclictest -q -h N` output (one thread)."""
    hist: dict[int, int] = {}
    overflows = 0
    mx = math.nan
    for line in text.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)\s*$", line)
        if m:
            c = int(m.group(2))
            if c:
                hist[int(m.group(1))] = c
        elif line.startswith("# Max Latencies:"):
            mx = float(line.split(":")[1].split()[0])
        elif line.startswith("# Histogram Overflows:"):
            overflows = int(line.split(":")[1].split()[0])
    return hist, overflows, mx


def _hist_stats(hist: dict[int, int], overflows: int, mx: float) -> LatencyStats:
    values = np.array(sorted(hist), dtype=np.float64)
    counts = np.array([hist[int(v)] for v in values], dtype=np.int64)
    n = int(counts.sum()) + overflows
    if n == 0:
        return LatencyStats.from_samples(np.zeros(0))

    def q(p: float) -> float:
        rank = max(1, math.ceil(p * n))
        cum = np.cumsum(counts)
        i = int(np.searchsorted(cum, rank))
        return float(values[i]) if i < len(values) else mx

    mean = (float((values * counts).sum()) + overflows * mx) / n
    return LatencyStats(n, q(0.5), q(0.99), q(0.999), mx, mean,
                        float(values[0]) if len(values) else mx)


def run_cyclictest(period_s: float, n: int, priority: int) -> ScenarioResult | None:
    """cyclictest at the same period; None (with the reason) if it is not installed."""
    interval_us = round(period_s * 1e6)
    hil = _load_hil_cyclictest()
    if hil is not None:
        try:
            r = hil.run_cyclictest(interval_us, n, priority=priority or None, mlock=True,
                                   hist_us=100_000)
        except hil.CyclictestError as exc:
            return _no_cyclictest(period_s, str(exc))
        lat = LatencyStats(r.cycles, r.p50_us, r.p99_us, r.p999_us, r.max_us, r.avg_us, r.min_us)
        return ScenarioResult("cyclictest", period_s, r.cycles, 0, 0, lat,
                              sched=f"SCHED_FIFO {priority}" if priority else "SCHED_OTHER",
                              note=" ".join(Path(c).name if i == 0 else c
                                            for i, c in enumerate(r.command[:9])))
    exe = shutil.which("cyclictest")
    if exe is None:
        return _no_cyclictest(period_s, "cyclictest not installed (apt-get install rt-tests)")
    cmd = [exe, "-m", "-i", str(interval_us), "-l", str(n), "-q", "-h", "100000"]
    if priority:
        cmd[2:2] = ["-p", str(priority)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, check=False,
                           timeout=30 + 3 * n * period_s)
    except subprocess.TimeoutExpired:
        return _no_cyclictest(period_s, "cyclictest timed out")
    if p.returncode != 0:
        return _no_cyclictest(period_s, f"cyclictest failed: {p.stderr.strip()[-300:]}")
    hist, overflows, mx = parse_cyclictest_histogram(p.stdout)
    return ScenarioResult("cyclictest", period_s, n, 0, 0, _hist_stats(hist, overflows, mx),
                          sched=f"SCHED_FIFO {priority}" if priority else "SCHED_OTHER",
                          note=" ".join(cmd[1:]))


def _no_cyclictest(period_s: float, why: str) -> ScenarioResult:
    nan = LatencyStats.from_samples(np.zeros(0))
    return ScenarioResult("cyclictest", period_s, 0, 0, 0, nan, note=f"not run: {why}")


def _merge(parts: Sequence[ScenarioResult]) -> ScenarioResult:
    """One result from the rounds of one scenario (samples concatenated)."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    samples = [p.samples_ns for p in parts if p.samples_ns is not None]
    merged = np.concatenate(samples) if samples else None
    lat = (LatencyStats.from_samples(merged) if merged is not None else first.latency)
    return ScenarioResult(first.name, first.period_s, sum(p.ticks for p in parts),
                          sum(p.overruns for p in parts), sum(p.missed for p in parts), lat,
                          wake=first.wake, cycle=first.cycle, work=first.work, sched=first.sched,
                          warnings=first.warnings, samples_ns=merged,
                          note=first.note + f" ({len(parts)} rounds; wake/cycle/work of round 1)")


@dataclass
class BenchReport:
    period_s: float
    duration_s: float
    results: list[ScenarioResult]
    machine: dict[str, Any]

    def baseline(self) -> ScenarioResult:
        return self.results[0]

    def ratios(self) -> dict[str, dict[str, float]]:
        base = self.baseline().latency
        out: dict[str, dict[str, float]] = {}
        for r in self.results[1:]:
            if r.latency.n == 0:
                continue
            out[r.name] = {
                "p50": ratio(r.latency.p50_us, base.p50_us),
                "p99": ratio(r.latency.p99_us, base.p99_us),
                "p99.9": ratio(r.latency.p999_us, base.p999_us),
                "max": ratio(r.latency.max_us, base.max_us),
            }
        return out

    def table(self) -> str:
        lines = [(f"loop jitter at {self.period_s * 1e6:g} us period ({1 / self.period_s:g} Hz), "
                  f"{self.duration_s:g} s per scenario, latency in us "
                  "(wake latency: deadline -> the thread runs)"),
                 (f"{'scenario':<22}{'sched':<15}{'ticks':>8}{'p50':>9}{'p99':>9}{'p99.9':>9}"
                  f"{'max':>10}{'overruns':>10}{'missed':>8}")]
        for r in self.results:
            s = r.latency
            if s.n == 0:
                lines.append(f"{r.name:<22}{r.note}")
                continue
            lines.append(f"{r.name:<22}{r.sched:<15}{r.ticks:>8}{s.p50_us:>9.0f}{s.p99_us:>9.0f}"
                         f"{s.p999_us:>9.0f}{s.max_us:>10.0f}{r.overruns:>10}{r.missed:>8}")
        lines.append("ratio to the bare C loop of this run:")
        for name, rr in self.ratios().items():
            lines.append(f"  {name:<20} p50 {rr['p50']:.2f}x  p99 {rr['p99']:.2f}x  "
                         f"p99.9 {rr['p99.9']:.2f}x  max {rr['max']:.2f}x")
        for r in self.results:
            if r.work is not None:
                lines.append(f"  {r.name:<20} work p50 {r.work.p50_us:.0f} p99 "
                             f"{r.work.p99_us:.0f} us; {r.note}")
        for r in self.results:
            for w in r.warnings:
                lines.append(f"warning ({r.name}): {w}")
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"period_s": self.period_s, "duration_s": self.duration_s,
                "machine": self.machine, "results": [r.as_dict() for r in self.results],
                "ratios_to_bare": self.ratios()}

    def write_json(self, path: str | Path) -> None:
        write_json(path, self.as_dict(), indent=1)

    def plot(self, path: str | Path) -> bool:
        """Histogram PNG (log counts over latency); False if matplotlib is missing."""
        from servo_rt.plotting import pyplot_or_none

        plt = pyplot_or_none()
        if plt is None:
            return False
        fig, ax = plt.subplots(figsize=(9, 5))
        for r in self.results:
            if r.samples_ns is None or r.samples_ns.size == 0:
                continue
            us = np.maximum(r.samples_ns, 0) / 1e3
            top = max(10.0, float(np.quantile(us, 0.9999)))
            bins = np.linspace(0, top, 200)
            ax.hist(np.minimum(us, top), bins=bins, histtype="step", log=True,
                    label=f"{r.name} (p99 {r.latency.p99_us:.0f} us)")
        ax.axvline(self.period_s * 1e6, color="k", ls=":", lw=1, label="one period")
        ax.set_xlabel("latency, us (last bin: everything above)")
        ax.set_ylabel("ticks")
        ax.set_title(f"servo-rt loop latency at {self.period_s * 1e6:g} us")
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return True


def ratio(a: float, b: float) -> float:
    """a / b, NaN when either is not finite or b <= 0."""
    if not (math.isfinite(a) and math.isfinite(b)) or b <= 0:
        return float("nan")
    return a / b


def machine_info() -> dict[str, Any]:
    import os

    info: dict[str, Any] = {"kernel": platform.release(), "cpus": os.cpu_count(),
                            "python": platform.python_version(),
                            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    try:
        info["preempt"] = "PREEMPT_RT" if Path("/sys/kernel/realtime").read_text().strip() == "1" \
            else "not RT"
    except OSError:
        info["preempt"] = "not RT"
    return info


def run_benchmark(period_s: float = 0.0005, duration_s: float = 10.0, *, busy: int = 1,
                  priority: int = 80, cpu: int = -1, mlock: bool = True, rounds: int = 1,
                  cyclictest: bool = True,
                  dma_latency: bool = True,
                  progress: Callable[[str], None] | None = None) -> BenchReport:
    """All scenarios at one period, ``rounds`` interleaved rounds of ``duration_s/rounds``."""
    n = max(1, round(duration_s / period_s / max(1, rounds)))
    rt = RtSettings(priority=priority, cpu=cpu, mlockall=mlock)
    names: list[str] = ["bare C", "servo thread"] + \
        ([f"servo thread + {busy} busy"] if busy else []) + \
        (["cyclictest"] if cyclictest else [])
    parts: dict[str, list[ScenarioResult]] = {k: [] for k in names}
    say = progress or (lambda s: None)
    # as cyclictest does for itself: no deep C-states during the loops (released at the end)
    dma = CpuDmaLatency(0) if dma_latency else None
    try:
        _rounds(names, parts, rounds, n, period_s, rt, busy, priority, say)
    finally:
        if dma is not None:
            dma.close()
    if mlock:
        from servo_rt.daemon.rt import unlock_memory

        unlock_memory()
    results = []
    for name in names:
        ps = [p for p in parts[name] if p.latency.n > 0] or parts[name][:1]
        if ps:
            results.append(_merge(ps) if name != "cyclictest" else _merge_ct(ps))
    machine = machine_info()
    machine["cpu_dma_latency"] = ("held at 0 us" if dma is not None and dma.held else
                                  "not held" + (f" ({dma.warning})" if dma and dma.warning else ""))
    return BenchReport(period_s, duration_s, results, machine)


def _rounds(names: list[str], parts: dict[str, list[ScenarioResult]], rounds: int, n: int,
            period_s: float, rt: RtSettings, busy: int, priority: int, say: Callable[[str], None]) -> None:
    for rnd in range(max(1, rounds)):
        for name in names:
            say(f"round {rnd + 1}/{rounds}: {name} ({n} ticks)")
            if name == "bare C":
                parts[name].append(run_bare(period_s, n, rt))
            elif name == "servo thread":
                parts[name].append(run_servo(period_s, n, rt, busy=0))
            elif name == "cyclictest":
                r = run_cyclictest(period_s, n, priority)
                if r is not None:
                    parts[name].append(r)
            else:
                parts[name].append(run_servo(period_s, n, rt, busy=busy))


def _merge_ct(parts: Sequence[ScenarioResult]) -> ScenarioResult:
    if len(parts) == 1:
        return parts[0]
    # cyclictest gives summaries only: report the worst round's figures (an upper bound)
    worst = max(parts, key=lambda p: p.latency.p99_us if p.latency.n else -1)
    worst.ticks = sum(p.ticks for p in parts)
    worst.note += f" ({len(parts)} rounds; figures of the worst round)"
    return worst
