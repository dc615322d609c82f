"""``servo-rt bench daemon``: the jitter of the REAL daemon loop while a client streams.

One invocation, one machine, side by side (issue 5, item 8 and its benchmark):

1. **before**: the bare C ``clock_nanosleep`` loop (``srt_rt_bare_loop``) and cyclictest, each
   for half of ``baseline_s``, at the daemon's period and SCHED_FIFO priority;
2. **daemon**: the simulated drive (``servo-rt plant``, its own process) and the daemon (its own
   process: :func:`serve` does what ``servo-rt run`` does -- config, bus, :class:`Daemon`,
   :class:`ControlServer` -- and also keeps every tick's timing samples); this process is the
   client: ``enable``, ``idle_s`` holding position with no client traffic, then ``duration_s``
   of a continuous back-and-forth stream of ``append`` requests (singular and regular
   waypoints, 4-periodic S S R R, one per request, kept ``lookahead_s`` ahead of the loop)
   while a second connection polls ``status`` at ``status_hz``;
3. **after**: bare C and cyclictest again for the other half.

Before/after (not concurrent) because on a 2-CPU machine a second SCHED_FIFO loop would steal
the CPU the daemon needs; split around the daemon phase so that a noisy minute of a shared VM
weighs on both. The ratios to the bare loop of the same run are the result.

The udp_multicast bus is only ever opened inside a private network namespace: when this
process is not in one it re-runs itself in a fresh one (``unshare --net``, root), with only
loopback and a multicast route on it. A SocketCAN configuration (vcan0 in the VM) runs as is.

Figures of the daemon come from its per-tick samples, restricted to the streaming window
(tick numbers taken from ``status`` right before the first and after the last append):

* wake latency: deadline -> end of clock_nanosleep (C; what the bare loop and cyclictest
  measure);
* start latency: deadline -> the first Python line of the tick (the GIL re-acquired): the
  latency the cycle really has, compared with the bare loop's wake latency for the goal;
* GIL wait: start - wake of the same tick;
* cycle: start to start; work: the tick's own time (bus I/O, C tick, telemetry ring).

Each tick is also classified by what the control thread was doing at its deadline (an
``append`` or a ``status`` request in flight, as seen from the client, or neither), which
separates the cost of the client traffic from that of the cycle itself.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.bench.loop_jitter import ratio
from servo_rt.daemon.rt import CpuDmaLatency, LatencyStats, RtSettings, other_cpus, unlock_memory
from servo_rt.errors import InputError
from servo_rt.jsonreport import write_json

SOCKET_NAME = "bench-daemon.sock"
START_GOAL = 1.2           # start-latency p99 / the bare C loop's p99 (issue 9)
SYNC_GOAL = 1.5            # SYNC-out p99 / the bare C loop's p99
STALL_TIMEOUT_S = 0.25     # s: the watchdogs while benchmarking (see stall_tolerant)


# ================================================================== the daemon (child process)

def stall_tolerant(cfg: Any) -> Any:
    """The example configuration as the benchmark runs it. The example runs the per-SYNC
    simulated drive in catch-up; a jitter measurement wants a real drive's policy (skip what
    was missed) and no overrun FAULT ending the run on one stall of this shared VM. For the
    same reason the drive's SYNC watchdog, the heartbeat consumer and the loop's feedback
    timeout get STALL_TIMEOUT_S (a 25 ms stall of the VM tripped the 10 ms default watchdog
    and ended a stream in EMCY 0x8700; a stall of the drive process, the 20-tick feedback
    timeout before a stream began)."""
    axes = tuple(replace(ax, sync_timeout_s=max(ax.sync_timeout_s, STALL_TIMEOUT_S),
                         heartbeat_timeout_s=max(ax.heartbeat_timeout_s, STALL_TIMEOUT_S))
                 for ax in cfg.axes)
    ticks = math.ceil(STALL_TIMEOUT_S / cfg.loop.period_s)
    return replace(cfg, loop=replace(cfg.loop, overrun="skip", overrun_fault_after=0,
                                     feedback_timeout_ticks=max(cfg.loop.feedback_timeout_ticks,
                                                                ticks)),
                   axes=axes)


def serve(config: str | None, socket_path: str, samples_path: str, record_ticks: int,
          priority: int | None = None, cpu: int | None = None,
          switch_interval_s: float | None = None, control_priority: int = 0,
          fast: bool | None = None, gil_hog: bool = False, ahead: bool | None = None,
          wake_early_us: float | None = None) -> int:
    """``servo-rt run`` (:func:`~servo_rt.daemon.runtime.run_daemon`) with per-cycle timing
    samples of the servo thread, saved to ``samples_path`` (.npz) on exit. With ``gil_hog`` a
    Python thread of the daemon's process holds the GIL for 50 ms once a second
    (:func:`~servo_rt.bench.loop_jitter.gil_hog`); the intervals are saved too. ``ahead`` and
    ``wake_early_us`` override the configuration's ``[loop] compute_ahead`` and
    ``wake_early_us``."""
    import logging

    from servo_rt.bench.loop_jitter import gil_hog as hold_gil
    from servo_rt.bus import netns_is_private
    from servo_rt.daemon.config import example_config_path, load_config
    from servo_rt.daemon.runtime import Daemon, run_daemon

    logging.basicConfig(level=logging.WARNING, stream=sys.stdout,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    cfg = load_config(config or str(example_config_path()))
    if cfg.bus.interface == "udp_multicast" and not netns_is_private():
        raise InputError("bench daemon: udp_multicast only inside a private network namespace")
    if config is None or Path(config).resolve() == example_config_path().resolve():
        cfg = stall_tolerant(cfg)
    loop = cfg.loop
    if priority is not None:
        loop = replace(loop, rt_priority=priority)
    if cpu is not None:
        loop = replace(loop, cpu=cpu)
    if switch_interval_s is not None:
        loop = replace(loop, switch_interval_s=switch_interval_s)
    if ahead is not None:
        loop = replace(loop, compute_ahead=ahead)
    if wake_early_us is not None:
        loop = replace(loop, wake_early_us=wake_early_us)
    cfg = replace(cfg, loop=loop, control=replace(cfg.control, socket=socket_path),
                  telemetry=replace(cfg.telemetry, file=""))
    hogs: list[tuple[int, int]] = []
    stop_hog = threading.Event()
    cpu_s: dict[str, float] = {}

    def hog() -> None:
        while not stop_hog.wait(1.0):
            t0 = time.monotonic_ns()
            hold_gil(0.05)
            hogs.append((t0, time.monotonic_ns()))

    def started(daemon: Daemon, server: Any) -> None:
        if control_priority:
            _control_thread_fifo(server, control_priority)
        if gil_hog:
            threading.Thread(target=hog, name="gil-hog", daemon=True).start()
        print("bench daemon: ready", flush=True)

    def stopping(daemon: Daemon) -> None:
        stop_hog.set()
        cpu_s.update(thread_cpu_seconds())

    d = run_daemon(cfg, record_timing=record_ticks, fast=fast, allow_network=False,
                   started=started, stopping=stopping)
    servo = d.servo
    assert servo is not None
    L = servo.cdata.loop
    st = d.status()
    arrays: dict[str, Any] = {k: servo.samples_in_order(k) for k in
                              ("wake", "start", "cycle", "work", "sync_out")}
    np.savez(samples_path, **arrays,
             transport=np.int64(d.endpoint is not None and d.endpoint.transport is not None),
             start_ns=np.int64(L.start_ns), period_ns=np.int64(L.period_ns),
             hogs=np.array(hogs, dtype=np.int64).reshape(-1, 2),
             snapshot=json.dumps(st.get("loop", {})), warnings=json.dumps(d.warnings),
             counters=json.dumps(st.get("counters", {})), thread_cpu_s=json.dumps(cpu_s),
             compute_us=json.dumps(servo.latency("compute").as_dict()),
             bus=json.dumps(st.get("bus", {})))
    return 0


def _control_thread_fifo(server: Any, priority: int) -> None:
    """SCHED_FIFO for the control server's thread (an experiment of this benchmark: a control
    thread preempted by ordinary processes while it holds the GIL stalls the loop)."""
    th = getattr(server, "_thread", None)
    tid = getattr(th, "native_id", None)
    if tid is None:
        print("bench daemon: warning: control thread not found; --control-priority ignored",
              flush=True)
        return
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        print(f"bench daemon: warning: control thread SCHED_FIFO {priority} refused: {exc}",
              flush=True)


def thread_cpu_seconds() -> dict[str, float]:
    """CPU time (user + system, s) of each thread of this process, by thread name."""
    out: dict[str, float] = {}
    tick = os.sysconf("SC_CLK_TCK")
    names = {t.native_id: t.name for t in threading.enumerate()}
    for task in Path("/proc/self/task").iterdir():
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        name = names.get(int(task.name), stat[stat.index("(") + 1:stat.rindex(")")])
        fields = stat[stat.rindex(")") + 2:].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return out


# ================================================================== the client (this process)

def stream_waypoint(i: int, q0: float, amp: float, freq: float, dt: float) -> dict[str, Any]:
    """Waypoint i of q(t) = q0 + amp * (1 - cos(2 pi f t)) at t = (i + 1) * dt: singular
    (q only) for i % 4 in (0, 1), regular (q, v, a, j exact) for i % 4 in (2, 3)."""
    w = 2 * math.pi * freq
    t = (i + 1) * dt
    c, s = math.cos(w * t), math.sin(w * t)
    wp: dict[str, Any] = {"q": q0 + amp * (1 - c), "T": dt}
    if i % 4 >= 2:
        wp.update(v=amp * w * s, a=amp * w * w * c, j=-amp * w ** 3 * s)
    return wp


def joint_waypoint(i: int, q0s: Sequence[float], amp: float, freq: float, dt: float
                   ) -> dict[str, Any]:
    """:func:`stream_waypoint` for several joints at once (a joint-space waypoint)."""
    wp = stream_waypoint(i, 0.0, amp, freq, dt)
    out: dict[str, Any] = {"q": [q + wp["q"] for q in q0s], "T": dt}
    for k in ("v", "a", "j"):
        if k in wp:
            out[k] = [wp[k]] * len(q0s)
    return out


@dataclass
class ClientLog:
    """What the client did, in CLOCK_MONOTONIC ns (the daemon's clock)."""

    appends: list[tuple[int, int]] = field(default_factory=list)   # (sent, replied)
    statuses: list[tuple[int, int]] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    starved_polls: int = 0
    max_depth: int = 0
    min_depth: int = 1 << 30
    states: dict[str, int] = field(default_factory=dict)
    fault: str | None = None
    waypoints: int = 0


def _status_poller(sock: str, hz: float, stop: threading.Event, log: ClientLog) -> None:
    from servo_rt.daemon.client import ControlClient, ControlError

    period = 1.0 / hz
    with ControlClient(sock, timeout=5.0) as c:
        nxt = time.monotonic()
        while not stop.is_set():
            t0 = time.monotonic_ns()
            try:
                st = c.status()
            except ControlError as exc:
                log.errors.append(f"status: {exc}")
                break
            log.statuses.append((t0, time.monotonic_ns()))
            state = str(st.get("state"))
            log.states[state] = log.states.get(state, 0) + 1
            ax: dict[str, Any] = next(iter(st.get("axes", {}).values()), {})
            d = int(ax.get("queue_depth", 0))
            log.max_depth = max(log.max_depth, d)
            log.min_depth = min(log.min_depth, d)
            if ax.get("starved"):
                log.starved_polls += 1
            if state == "FAULT":
                log.fault = str(st.get("fault"))
                stop.set()
            nxt += period
            stop.wait(max(0.0, nxt - time.monotonic()))


def stream(sock: str, duration_s: float, *, status_hz: float = 20.0, dt: float = 0.05,
           amp: float = 20.0, freq: float = 0.5, lookahead_s: float = 0.3) -> tuple[ClientLog,
                                                                                     int, int]:
    """Stream waypoints for ``duration_s`` (and poll status); (log, tick0, tick1) of the window.

    ``amp`` rad on the axis' side (the example axis is motor side: 20 rad = 0.25 rad at the
    link), ``freq`` Hz back and forth, one waypoint every ``dt`` s."""
    from servo_rt.daemon.client import ControlClient, ControlError

    log = ClientLog()
    stop = threading.Event()
    with ControlClient(sock, timeout=5.0) as c:
        st = c.status()
        names = list(st["axes"])
        q0s = [float(st["axes"][n]["position"]) for n in names]
        q0 = q0s[0]
        tick0 = int(st["loop"]["ticks"])
        poller = threading.Thread(target=_status_poller, args=(sock, status_hz, stop, log),
                                  name="status-poller", daemon=True)
        if status_hz > 0:
            poller.start()
        t_start = time.monotonic()
        t_end = t_start + duration_s
        planned = t_start + 0.02  # the daemon starts a stream LEAD_S after the request
        i = 0
        try:
            while not stop.is_set():
                now = time.monotonic()
                if now >= t_end:
                    break
                if dt > 0 and planned - now < lookahead_s:
                    t0 = time.monotonic_ns()
                    try:
                        if len(names) == 1:
                            c.request("append", waypoints=[stream_waypoint(i, q0, amp, freq,
                                                                           dt)], more=True)
                        else:          # every joint the same wave about its own start
                            c.request("append", joints=names, more=True, waypoints=[
                                joint_waypoint(i, q0s, amp, freq, dt)])
                    except ControlError as exc:
                        log.errors.append(f"append {i}: {exc}")
                        if exc.code in ("state", "connection", "timeout"):
                            break
                    log.appends.append((t0, time.monotonic_ns()))
                    planned += dt
                    i += 1
                    continue
                stop.wait(min(0.005, max(0.0, planned - lookahead_s - now)) if dt > 0 else
                          t_end - now)
        finally:
            stop.set()
            if poller.is_alive():
                poller.join(10.0)
        end = c.status()
        tick1 = int(end["loop"]["ticks"])
        if end.get("state") == "FAULT" and log.fault is None:
            log.fault = str(end.get("fault"))   # the stream stopped on it before a poll saw it
        log.waypoints = i
        try:
            c.stop()
        except ControlError as exc:
            log.errors.append(f"stop: {exc}")
    return log, tick0, tick1


# ================================================================== baselines

def cyclictest_hist(period_s: float, n: int, priority: int) -> tuple[dict[int, int], int, float,
                                                                     str]:
    """({us: count}, samples above the histogram, max us, note) of one cyclictest run."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return {}, 0, math.nan, "not run: cyclictest not installed (apt-get install rt-tests)"
    with tempfile.TemporaryDirectory(prefix="srt-ct-") as d:
        js = Path(d) / "ct.json"
        cmd = [exe, "-m", "-i", str(round(period_s * 1e6)), "-l", str(n), "-q",
               "-h", "100000", f"--json={js}"]
        if priority:
            cmd[2:2] = ["-p", str(priority)]
        try:
            p = subprocess.run(cmd, capture_output=True, text=True, check=False,
                               timeout=30 + 3 * n * period_s)
        except subprocess.TimeoutExpired:
            return {}, 0, math.nan, "not run: cyclictest timed out"
        if p.returncode != 0 or not js.exists():
            return {}, 0, math.nan, f"not run: cyclictest failed: {p.stderr.strip()[-300:]}"
        t = json.loads(js.read_text())["thread"]["0"]
    hist = {int(k): int(v) for k, v in t.get("histogram", {}).items() if int(v)}
    over = max(0, int(t["cycles"]) - sum(hist.values()))
    return hist, over, float(t["max"]), " ".join(Path(c).name for c in cmd[:1]) + " " + \
        " ".join(c for c in cmd[1:] if not c.startswith("--json"))


@dataclass
class Row:
    """One line of the table: a latency (or cycle) distribution, us."""

    name: str
    stats: LatencyStats
    sched: str = ""
    overruns: int | None = None
    missed: int | None = None
    note: str = ""
    samples_ns: np.ndarray | None = None
    hist: dict[int, int] | None = None
    typical_p99_us: float = math.nan   # median over 1 s windows of their p99 (see typical_p99)

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "sched": self.sched, "overruns": self.overruns,
                "missed": self.missed, "note": self.note, "us": self.stats.as_dict(),
                "typical_second_p99_us": self.typical_p99_us}


def typical_p99(samples_ns: np.ndarray | None, period_s: float, window_s: float = 1.0) -> float:
    """Median over consecutive ``window_s`` windows (of ticks, in tick order) of each window's
    p99, us: the p99 of a typical second. A shared VM's stalls come in bursts of a few
    seconds that set the p99 of a whole run in whichever phase they hit; this one is robust
    to them. NaN with fewer than 3 full windows."""
    if samples_ns is None:
        return math.nan
    w = max(1, round(window_s / period_s))
    n = len(samples_ns) // w
    if n < 3:
        return math.nan
    x = np.asarray(samples_ns[: n * w], dtype=np.float64).reshape(n, w) / 1e3
    return float(np.median(np.percentile(x, 99, axis=1)))


def _stats(ns: np.ndarray) -> LatencyStats:
    return LatencyStats.from_samples(np.asarray(ns, dtype=np.int64))


# ================================================================== the report

@dataclass
class DaemonBenchReport:
    period_s: float
    duration_s: float
    baseline_s: float
    latency: list[Row]               # bare C, cyclictest, then wake/start/SYNC out per path
    cycle: list[Row]                 # start-to-start: bare C, each daemon path
    extra: list[Row]                 # Python begins, work, by client activity, per path
    client: dict[str, dict[str, Any]]    # per path ("fast", "python"): what the client saw
    daemon: dict[str, dict[str, Any]]    # per path: the daemon's counters, CPU, warnings
    machine: dict[str, Any]
    warnings: list[str] = field(default_factory=list)
    goal_row: str = "servo thread, GIL hog"   # the daemon run the goal is judged on

    def _row(self, name: str) -> Row | None:
        return next((r for r in self.latency if r.name == name), None)

    def ratios(self) -> dict[str, dict[str, float]]:
        base = self._row("bare C")
        out: dict[str, dict[str, float]] = {}
        if base is None or base.stats.n == 0:
            return out
        b = base.stats
        for r in self.latency:
            if r is base or r.stats.n == 0:
                continue
            s = r.stats
            out[r.name] = {"p50": ratio(s.p50_us, b.p50_us), "p99": ratio(s.p99_us, b.p99_us),
                           "p99.9": ratio(s.p999_us, b.p999_us),
                           "max": ratio(s.max_us, b.max_us),
                           "p99 1s": ratio(r.typical_p99_us, base.typical_p99_us)}
        return out

    def goal(self) -> tuple[float, bool]:
        """(start-latency p99 of the goal's row / bare C p99, within 1.2x)."""
        r = self.ratios().get(f"{self.goal_row} start", {}).get("p99", math.nan)
        return r, bool(r <= START_GOAL)

    def sync_goal(self) -> tuple[float, bool]:
        """(SYNC-out p99 of the goal's row / bare C p99, within 1.5x)."""
        r = self.ratios().get(f"{self.goal_row} SYNC out", {}).get("p99", math.nan)
        return r, bool(r <= SYNC_GOAL)

    def table(self) -> str:
        hz = 1 / self.period_s
        per = ", ".join(f"{name}: {cl.get('appends', 0)} appends {cl.get('append_hz', 0):.1f}/s "
                        f"+ {cl.get('statuses', 0)} status {cl.get('status_hz', 0):.1f}/s"
                        for name, cl in self.client.items())
        head = (f"daemon loop jitter at {self.period_s * 1e6:g} us ({hz:g} Hz): "
                f"{self.duration_s:g} s streaming per path ({per}), baselines "
                f"{self.baseline_s / 2:g} s before + {self.baseline_s / 2:g} s after; us")
        cols = (f"{'latency (deadline ->)':<42}{'sched':<15}{'n':>8}{'p50':>8}{'p99':>8}"
                f"{'p99.9':>8}{'max':>9}{'overruns':>9}{'missed':>7}{'p99 1s':>8}")
        lines = [head, cols]

        def line(r: Row) -> str:
            s = r.stats
            if s.n == 0:
                return f"{r.name:<42}{r.note}"
            ov = "" if r.overruns is None else str(r.overruns)
            mi = "" if r.missed is None else str(r.missed)
            ty = "" if math.isnan(r.typical_p99_us) else f"{r.typical_p99_us:.0f}"
            return (f"{r.name:<42}{r.sched:<15}{s.n:>8}{s.p50_us:>8.0f}{s.p99_us:>8.0f}"
                    f"{s.p999_us:>8.0f}{s.max_us:>9.0f}{ov:>9}{mi:>7}{ty:>8}")

        lines += [line(r) for r in self.latency]
        lines.append(f"{'cycle (start to start)':<42}")
        lines += [line(r) for r in self.cycle]
        lines.append(f"{'daemon, per tick':<42}")
        lines += [line(r) for r in self.extra]
        lines.append("ratio to the bare C loop of this run (wake latency):")
        for name, rr in self.ratios().items():
            ty = "" if math.isnan(rr["p99 1s"]) else f"  p99 of a typical second {rr['p99 1s']:.2f}x"
            lines.append(f"  {name:<40}p50 {rr['p50']:.2f}x  p99 {rr['p99']:.2f}x  "
                         f"p99.9 {rr['p99.9']:.2f}x  max {rr['max']:.2f}x{ty}")
        g, ok = self.goal()
        typ = self.ratios().get(f"{self.goal_row} start", {}).get("p99 1s", math.nan)
        lines.append(f"goal: {self.goal_row}: start-latency p99 within {START_GOAL:g}x of the "
                     f"bare loop's: {g:.2f}x -> {'met' if ok else 'NOT met'}"
                     + ("" if math.isnan(typ) else
                        f" (p99 of a typical second: {typ:.2f}x; the whole run's p99 follows "
                        f"the VM's stall bursts, column 'p99 1s')"))
        gs, oks = self.sync_goal()
        lines.append(f"goal: {self.goal_row}: SYNC-out p99 within {SYNC_GOAL:g}x of the bare "
                     f"loop's p99: {gs:.2f}x -> {'met' if oks else 'NOT met'}")
        warn = list(self.warnings)
        for name, cl in self.client.items():
            d = self.daemon.get(name, {})
            lines.append(f"{name} path: stream of {cl.get('waypoints', 0)} waypoints, queue "
                         f"depth {cl.get('min_depth')}..{cl.get('max_depth')}, starved in "
                         f"{cl.get('starved_polls', 0)} polls, states {cl.get('states')}, "
                         f"errors {len(cl.get('errors', []))}"
                         + (f", FAULT {cl['fault']}" if cl.get("fault") else ""))
            lines.append(f"{name} path: bus {d.get('bus')}, counters {d.get('counters')}")
            lines.append(f"{name} path: GIL hogs {d.get('gil_hogs')}, cycles inside them "
                         f"{d.get('cycles_in_hog')}, SYNC later than a period inside "
                         f"{d.get('late_sync_in_hog')} / outside {d.get('late_sync_outside')}; "
                         f"C compute per cycle us {d.get('compute_us')}")
            lines.append(f"{name} path: CPU s by thread over its life {d.get('thread_cpu_s')}; "
                         f"client round trip ms: append {cl.get('append_rtt_ms')}, status "
                         f"{cl.get('status_rtt_ms')}")
            warn += [f"{name} path: {w}" for w in d.get("warnings", [])]
            warn += [f"{name} path: client error: {e}" for e in cl.get("errors", [])[:5]]
        lines.append(f"machine: {self.machine}")
        lines += [f"warning: {w}" for w in warn]
        return "\n".join(lines)

    def as_dict(self) -> dict[str, Any]:
        return {"period_s": self.period_s, "duration_s": self.duration_s,
                "baseline_s": self.baseline_s,
                "latency": [r.as_dict() for r in self.latency],
                "cycle": [r.as_dict() for r in self.cycle],
                "per_tick": [r.as_dict() for r in self.extra],
                "ratios_to_bare": self.ratios(),
                "goal": {"row": self.goal_row, "start_p99_ratio": self.goal()[0],
                         "met": self.goal()[1], "limit": START_GOAL,
                         "sync_p99_ratio": self.sync_goal()[0], "sync_met": self.sync_goal()[1],
                         "sync_limit": SYNC_GOAL},
                "client": self.client, "daemon": self.daemon, "machine": self.machine,
                "warnings": self.warnings}

    def write_samples(self, path: str | Path) -> None:
        """Every row's per-tick samples (ns, tick order) in one .npz, keyed by row name."""
        arrays: dict[str, Any] = {f"{part}/{r.name}": r.samples_ns for part, rows in
                  (("latency", self.latency), ("cycle", self.cycle), ("per_tick", self.extra))
                  for r in rows if r.samples_ns is not None}
        np.savez_compressed(path, **arrays)

    def write_json(self, path: str | Path) -> None:
        write_json(path, self.as_dict(), indent=1)

    def plot(self, path: str | Path) -> bool:
        from servo_rt.plotting import pyplot_or_none

        plt = pyplot_or_none()
        if plt is None:
            return False
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 8))
        top = 4 * self.period_s * 1e6
        bins = np.arange(0, top + 2, 2.0)
        for r in self.latency:
            if r.name.endswith(", idle") or (r.name.startswith("daemon") and
                                             r.name.endswith(" wake")):
                continue   # in the table; the plot keeps the baselines, start and SYNC out
            if r.samples_ns is not None and r.samples_ns.size:
                us = np.clip(r.samples_ns / 1e3, 0, top)
                a1.hist(us, bins=bins, histtype="step", log=True,
                        label=f"{r.name} (p99 {r.stats.p99_us:.0f} us)")
            elif r.hist:
                v = np.array(sorted(r.hist), dtype=float)
                c = np.array([r.hist[int(x)] for x in v], dtype=float)
                a1.hist(np.clip(v, 0, top), bins=bins, weights=c, histtype="step", log=True,
                        label=f"{r.name} (p99 {r.stats.p99_us:.0f} us)")
        a1.axvline(self.period_s * 1e6, color="k", ls=":", lw=1, label="one period")
        a1.set_xlabel("latency after the deadline, us (last bin: everything above)")
        a1.set_ylabel("ticks")
        a1.set_title(f"servo-rt daemon loop at {self.period_s * 1e6:g} us, "
                     f"{self.duration_s:g} s streaming")
        a1.legend(fontsize=8)
        cbins = np.arange(0, 2 * self.period_s * 1e6 + 2, 2.0)
        for r in self.cycle:
            if r.samples_ns is not None and r.samples_ns.size:
                a2.hist(np.clip(r.samples_ns / 1e3, 0, cbins[-1]), bins=cbins, histtype="step",
                        log=True, label=f"{r.name} (p99 {r.stats.p99_us:.0f} us)")
        a2.set_xlabel("cycle time (start to start), us (last bin: everything above)")
        a2.set_ylabel("ticks")
        a2.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return True


# ================================================================== the session (in the netns)

def _spawn(argv: Sequence[str], log_path: Path,
           cpus: set[int] | None = None) -> subprocess.Popen[bytes]:
    """Start argv with its output in log_path (on ``cpus`` only, if given: set right after the
    start, while the new process has its one thread; the threads it starts inherit it)."""
    f = open(log_path, "wb")  # noqa: SIM115 - closed with the process
    try:
        p = subprocess.Popen(list(argv), stdout=f, stderr=subprocess.STDOUT)
    finally:
        f.close()
    if cpus:
        os.sched_setaffinity(p.pid, cpus)
    return p


def _end(p: subprocess.Popen[bytes] | None, sig: int = signal.SIGTERM,
         timeout: float = 15.0) -> int | None:
    if p is None or p.poll() is not None:
        return None if p is None else p.returncode
    p.send_signal(sig)
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(5.0)


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def plant_commands(cfg: Any, plant_config: str | None) -> list[list[str]]:
    """The ``servo-rt plant`` processes the daemon configuration needs: with a [[nodes]] plant
    file one per bus (bus b = the b-th of [[buses]]), else the example drive for axis 1."""
    py = sys.executable
    if plant_config is None:
        from servo_rt.drive.config import example_plant_config_path

        cmd = [py, "-m", "servo_rt.cli.main", "plant", "--interface", str(cfg.bus.interface),
               "--channel", str(cfg.bus.channel), "--node-id", str(cfg.axes[0].node_id)]
        plant_toml = example_plant_config_path()
        return [cmd + (["--config", str(plant_toml)] if plant_toml.is_file() else [])]
    out = []
    for b, bus in enumerate(cfg.buses):
        port = bus.options.get("port")
        out.append([py, "-m", "servo_rt.cli.main", "plant", "--interface", str(bus.interface),
                    "--channel", str(bus.channel), "--config", plant_config, "--bus", str(b),
                    *(["--port", str(port)] if port is not None else [])])
    return out


def _daemon_phase(work: Path, config: str | None, period_s: float, duration_s: float,
                  idle_s: float, priority: int, cpu: int, plant_priority: int,
                  status_hz: float, append_dt: float, switch_interval_s: float | None,
                  control_priority: int, say: Callable[[str], None],
                  fast: bool | None = None, hog: bool = False,
                  plant_config: str | None = None, ahead: bool | None = None,
                  wake_early_us: float | None = None) -> tuple[dict[str, Any], ClientLog, int, int, int]:
    """Plant + daemon + client; the daemon's samples and the tick windows."""
    from servo_rt.daemon.client import ControlClient
    from servo_rt.daemon.config import example_config_path, load_config

    cfg_path = config or str(example_config_path())
    cfg = load_config(cfg_path)
    if abs(cfg.loop.period_s - period_s) > 1e-12:
        raise InputError(f"{cfg_path}: [loop].period_s = {cfg.loop.period_s:g} s, but the "
                         f"benchmark runs at --period {period_s:g} s")
    tag = {None: "auto", True: "socket", False: "transport"}[fast] + ("-hog" if hog else "") \
        + ("-deadline" if ahead is False else "") \
        + ("" if wake_early_us is None else f"-early{wake_early_us:g}")
    sock = str(work / f"{tag}-{SOCKET_NAME}")
    samples = work / f"daemon-samples-{tag}.npz"
    record = int((idle_s + duration_s + 60.0) / period_s)
    py = sys.executable
    plant_cmds = plant_commands(cfg, plant_config)
    if plant_priority:
        plant_cmds = [cmd + ["--rt-priority", str(plant_priority)] for cmd in plant_cmds]
    daemon_cmd = [py, "-m", "servo_rt.bench.daemon_jitter", "serve", "--config", cfg_path,
                  "--socket", sock, "--samples", str(samples), "--record", str(record),
                  "--priority", str(priority), "--cpu", str(cpu),
                  "--fast", {None: "auto", True: "1", False: "0"}[fast],
                  "--ahead", {None: "config", True: "1", False: "0"}[ahead]]
    if wake_early_us is not None:
        daemon_cmd += ["--wake-early-us", repr(wake_early_us)]
    if switch_interval_s is not None:
        daemon_cmd += ["--switch-interval", repr(switch_interval_s)]
    if control_priority:
        daemon_cmd += ["--control-priority", str(control_priority)]
    if hog:
        daemon_cmd += ["--gil-hog"]
    plants: list[subprocess.Popen[bytes]] = []
    daemon = None
    mask = os.sched_getaffinity(0)
    try:
        say(f"daemon: starting {len(plant_cmds)} simulated drive process(es) and the daemon "
            f"({len(cfg.axes)} axes on {', '.join(f'{b.interface} {b.channel}' for b in cfg.buses)})")
        # with --cpu the loop has that CPU to itself: the simulated drive (which a real
        # installation does not have on its PC) and this client run on the others
        off = other_cpus(cpu) if cpu >= 0 else None
        for b, cmd in enumerate(plant_cmds):
            plants.append(_spawn(cmd, work / f"plant-{tag}-{b}.log", off))
        time.sleep(1.0)
        for b, plant in enumerate(plants):
            if plant.poll() is not None:
                raise RuntimeError(f"servo-rt plant exited ({plant.returncode}):\n"
                                   f"{_tail(work / f'plant-{tag}-{b}.log')}")
        daemon = _spawn(daemon_cmd, work / f"daemon-{tag}.log")
        deadline = time.monotonic() + 30.0
        while not os.path.exists(sock):
            if daemon.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the daemon did not come up ({daemon.poll()}):\n"
                                   f"{_tail(work / f'daemon-{tag}.log')}")
            time.sleep(0.05)
        if off:
            os.sched_setaffinity(0, off)   # this thread and the poller it starts
        with ControlClient(sock, timeout=5.0) as c:
            c.enable()
            idle0 = int(c.status()["loop"]["ticks"])
        say(f"daemon: enabled, holding for {idle_s:g} s (no client traffic)")
        time.sleep(idle_s)
        say(f"daemon: streaming waypoints for {duration_s:g} s, status at {status_hz:g} Hz")
        log, t0, t1 = stream(sock, duration_s, status_hz=status_hz, dt=append_dt)
        time.sleep(0.5)
        rc = _end(daemon)
        daemon = None
        if rc != 0:
            raise RuntimeError(f"the daemon exited with {rc}:\n"
                               f"{_tail(work / f'daemon-{tag}.log')}")
    finally:
        _end(daemon)
        for plant in plants:
            _end(plant)
        os.sched_setaffinity(0, mask)
    z = np.load(samples)
    data = {k: z[k] for k in z.files}
    return data, log, idle0, t0, t1


def _deadlines(data: dict[str, Any], lo: int, hi: int) -> np.ndarray:
    """CLOCK_MONOTONIC deadlines (ns) of cycles lo..hi-1 from their start and cycle samples."""
    start, cycle = data["start"], data["cycle"]
    n = len(start)
    s_abs = np.empty(n, dtype=np.int64)     # cycle 0 released deadline 0 (D_0 = start_ns)
    s_abs[0] = int(data["start_ns"]) + int(start[0])
    s_abs[1:] = s_abs[0] + np.cumsum(cycle[: n - 1])
    return (s_abs - start)[lo:hi]


def _inside(dl: np.ndarray, iv: Sequence[tuple[int, int]], pad_ns: int = 0) -> np.ndarray:
    """Mask of the deadlines that fall inside one of the intervals (ns, padded at the end)."""
    m = np.zeros(len(dl), dtype=bool)
    if not len(iv):
        return m
    a = np.array(iv, dtype=np.int64)
    i0 = np.searchsorted(dl, a[:, 0], "left")
    i1 = np.searchsorted(dl, a[:, 1] + pad_ns, "right")
    for x, y in zip(i0, i1):
        m[x:y] = True
    return m


def _activity(dl: np.ndarray, log: ClientLog) -> dict[str, np.ndarray]:
    """Masks over the deadlines: inside an append / status request, or neither."""
    app = _inside(dl, log.appends)
    st = _inside(dl, log.statuses)
    return {"append": app, "status": st & ~app, "quiet": ~(app | st)}


@dataclass(frozen=True)
class BenchPath:
    """One --path: its rows' label and how its daemon differs from the configuration."""

    label: str
    socket: bool = True                 # the servo thread on the bus's socket, else the
                                        # Python transport
    ahead: bool | None = None           # [loop] compute_ahead (None: the configuration's)
    wake_early_us: float | None = None  # [loop] wake_early_us (None: the configuration's)


PATHS = {"socket": BenchPath("servo thread"),
         "transport": BenchPath("servo thr. via transport", socket=False),
         "deadline": BenchPath("servo thr. at deadline", ahead=False),
         "sleep": BenchPath("servo thr. no early wake", wake_early_us=0.0)}
"""--path names: the servo thread on the bus's own socket, or through the Python transport;
"deadline": on the socket, every tick read, computed and sent at its deadline, the baseline
of computing ahead; "sleep": on the socket, sleeping to each deadline, the baseline of the
early wake-up."""
ALIASES = {"fast": "socket", "c": "socket", "python": "transport"}


def run_session(period_s: float = 0.0005, duration_s: float = 30.0, *,
                baseline_s: float | None = None, idle_s: float = 3.0, priority: int = 80,
                cpu: int = -1, plant_priority: int = 70, status_hz: float = 20.0,
                append_dt: float = 0.05, switch_interval_s: float | None = None,
                control_priority: int = 0,
                config: str | None = None, cyclictest: bool = True,
                paths: Sequence[str] = ("socket",), hog: Sequence[bool] = (False, True),
                progress: Callable[[str], None] | None = None,
                plant_config: str | None = None) -> DaemonBenchReport:
    """The whole benchmark; must run where the configured bus may be opened (see module doc).

    ``paths``: the daemon runs once per entry and per ``hog`` setting ("socket": the servo
    thread on the bus's socket, "transport": through the Python transport; the GIL hog off
    and on), one after the other, between the two halves of the baselines; the goal is
    judged on the first path with the hog on (else off)."""
    from servo_rt.bench.loop_jitter import _hist_stats, machine_info, run_bare

    paths = [ALIASES.get(name, name) for name in paths]
    for name in paths:
        if name not in PATHS:
            raise InputError(f"--path: unknown {name!r} ({', '.join(PATHS)})")
    if not paths:
        raise InputError(f"--path: give at least one of {', '.join(PATHS)}")
    if not hog:
        raise InputError("hog: give at least one of off, on")
    say = progress or (lambda s: None)
    base_s = duration_s if baseline_s is None else baseline_s
    n_half = max(1, round(base_s / 2 / period_s))
    rt = RtSettings(priority=priority, cpu=cpu, mlockall=True)
    warnings: list[str] = []
    dma = CpuDmaLatency(0)  # as cyclictest does for itself: held for every phase alike
    if dma.warning:
        warnings.append(dma.warning)
    bare_parts = []
    ct: dict[int, int] = {}
    ct_over, ct_max, ct_note = 0, -math.inf, ""
    work = Path(tempfile.mkdtemp(prefix="srt-bench-daemon-"))
    runs = []
    try:
        for phase in ("before", "daemon", "after"):
            if phase == "daemon":
                for name in paths:
                    for hog_on in hog:
                        say(f"daemon, {name} path, GIL hog {'on' if hog_on else 'off'}:")
                        runs.append((name, hog_on, *_daemon_phase(
                            work, config, period_s, duration_s, idle_s, priority, cpu,
                            plant_priority, status_hz, append_dt, switch_interval_s,
                            control_priority, say, fast=PATHS[name].socket, hog=hog_on,
                            plant_config=plant_config, ahead=PATHS[name].ahead,
                            wake_early_us=PATHS[name].wake_early_us)))
                continue
            say(f"{phase}: bare C loop ({n_half} ticks)")
            bare_parts.append(run_bare(period_s, n_half, rt))
            unlock_memory()
            if cyclictest:
                say(f"{phase}: cyclictest ({n_half} ticks)")
                h, o, mx, note = cyclictest_hist(period_s, n_half, priority)
                for k, v in h.items():
                    ct[k] = ct.get(k, 0) + v
                ct_over += o
                ct_max = max(ct_max, mx) if math.isfinite(mx) else ct_max
                ct_note = note
    finally:
        dma.close()
        shutil.rmtree(work, ignore_errors=True)
    sched = bare_parts[0].sched
    bare_wake = np.concatenate([p.samples_ns for p in bare_parts if p.samples_ns is not None])
    bare_cycle = np.concatenate([_bare_cycle(p) for p in bare_parts])
    rows = [Row("bare C", _stats(bare_wake), sched, sum(p.overruns for p in bare_parts),
                sum(p.missed for p in bare_parts), samples_ns=bare_wake,
                typical_p99_us=typical_p99(bare_wake, period_s))]
    if cyclictest:
        if ct:
            rows.append(Row("cyclictest", _hist_stats(ct, ct_over, ct_max),
                            f"SCHED_FIFO {priority}" if priority else "SCHED_OTHER",
                            note=ct_note, hist=ct))
        else:
            rows.append(Row("cyclictest", _stats(np.zeros(0)), note=ct_note))
    cycles = [Row("bare C", _stats(bare_cycle), sched, samples_ns=bare_cycle)]
    extra: list[Row] = []
    clients: dict[str, Any] = {}
    daemons: dict[str, Any] = {}
    for name, hog_on, data, log, idle0, t0, t1 in runs:
        label = PATHS[name].label + (", GIL hog" if hog_on else "")
        key = name + (" + GIL hog" if hog_on else "")
        lat, cyc, ext, clients[key], daemons[key] = _daemon_rows(
            label, data, log, idle0, t0, t1, period_s, priority, duration_s)
        if bool(data["transport"]) == PATHS[name].socket:
            warnings.append(f"{label}: the daemon ran "
                            f"{'through the Python transport' if bool(data['transport']) else 'on the socket'}"
                            f" (see its log)")
        rows += lat
        cycles += cyc
        extra += ext
    machine = machine_info()
    machine["cpu_dma_latency"] = "held at 0 us" if dma.warning is None else "not held"
    for p in bare_parts:
        warnings += [w for w in p.warnings if w not in warnings]
    goal = PATHS[paths[0]].label + (", GIL hog" if True in hog else "")
    return DaemonBenchReport(period_s, duration_s, base_s, rows, cycles, extra, clients,
                             daemons, machine, warnings, goal_row=goal)


def _daemon_rows(label: str, data: dict[str, Any], log: ClientLog, idle0: int, t0: int,
                 t1: int, period_s: float, priority: int, duration_s: float
                 ) -> tuple[list[Row], list[Row], list[Row], dict[str, Any], dict[str, Any]]:
    """Rows of one daemon run over its streaming window (cycles t0..t1)."""
    lo, hi = t0, min(t1, len(data["wake"]))
    start = data["start"][lo:hi]             # the servo thread's cycle begins at its wake-up
    cyc = data["cycle"][max(0, lo - 1):hi - 1]  # cycle[i-1] is cycle i's start - cycle i-1's
    wk = data["work"][lo:hi]
    sync_all = data["sync_out"][lo:hi]
    snap = json.loads(str(data["snapshot"]))
    warned = json.loads(str(data["warnings"]))
    dsched = f"SCHED_FIFO {priority}" if priority and not warned else "see warnings"
    win_over = _overruns_in(cyc, period_s)
    rows = [Row(f"{label} start", _stats(start), dsched, win_over[0], win_over[1],
                note="the C cycle begins at the wake-up", samples_ns=start,
                typical_p99_us=typical_p99(start, period_s)),
            Row(f"{label} SYNC out", _stats(sync_all), dsched, samples_ns=sync_all,
                typical_p99_us=typical_p99(sync_all, period_s))]
    if t0 - idle0 > 100:
        istart = data["start"][idle0:t0]
        rows.append(Row(f"{label} start, idle", _stats(istart), dsched,
                        note="enabled, holding, no requests", samples_ns=istart))
    cycles = [Row(label, _stats(cyc), dsched, samples_ns=cyc)]
    dl = _deadlines(data, lo, hi)
    act = _activity(dl, log)
    in_hog = _inside(dl, [tuple(x) for x in data["hogs"]] if "hogs" in data else [],
                     pad_ns=round(period_s * 1e9))
    short = label.replace("servo thread", "thread")
    extra = [Row(f"{short}: work", _stats(wk),
                 note="wake -> next wait: I/O, the wait for the TPDOs of a tick computed ahead"),
             Row(f"{short}: SYNC out - start", _stats(sync_all - start),
                 note="the thread's own part of SYNC out: what it does between its wake-up "
                      "and the SYNC")]
    late_hog = int((sync_all[in_hog] > period_s * 1e9).sum())
    late_else = int((sync_all[~in_hog] > period_s * 1e9).sum())
    if in_hog.any():
        extra.append(Row(f"{short}: start, GIL held", _stats(start[in_hog]),
                         note=f"{int(in_hog.sum())} cycles; SYNC later than a period: "
                              f"{late_hog} (outside: {late_else} in {int((~in_hog).sum())})"))
        extra.append(Row(f"{short}: SYNC out, GIL held", _stats(sync_all[in_hog])))
    for key, what in (("append", "append in flight"), ("status", "status in flight"),
                      ("quiet", "no request")):
        m = act[key]
        extra.append(Row(f"{short}: start, {what}", _stats(start[m]), note="no ticks"))
    wall = duration_s
    client = {"appends": len(log.appends), "statuses": len(log.statuses),
              "append_hz": len(log.appends) / wall, "status_hz": len(log.statuses) / wall,
              "waypoints": log.waypoints, "starved_polls": log.starved_polls,
              "min_depth": log.min_depth if log.statuses else None,
              "max_depth": log.max_depth, "states": log.states, "fault": log.fault,
              "errors": log.errors,
              "append_rtt_ms": _rtt(log.appends), "status_rtt_ms": _rtt(log.statuses)}
    daemon = {"path": "Python transport" if bool(data["transport"]) else "bus socket",
              "ticks_window": hi - lo, "snapshot_since_start": snap,
              "gil_hogs": len(data["hogs"]) if "hogs" in data else 0,
              "cycles_in_hog": int(in_hog.sum()), "late_sync_in_hog": late_hog,
              "late_sync_outside": late_else,
              "compute_us": json.loads(str(data["compute_us"])),
              "counters": json.loads(str(data["counters"])), "bus": json.loads(str(data["bus"])),
              "thread_cpu_s": json.loads(str(data["thread_cpu_s"])), "warnings": warned}
    return rows, cycles, extra, client, daemon


def _rtt(iv: list[tuple[int, int]]) -> dict[str, float]:
    if not iv:
        return {}
    d = np.array([b - a for a, b in iv], dtype=np.float64) / 1e6
    return {"p50": round(float(np.median(d)), 3), "p99": round(float(np.quantile(d, 0.99)), 3),
            "max": round(float(d.max()), 3)}


def _bare_cycle(p: Any) -> np.ndarray:
    """Start-to-start (wake to wake) samples of one bare-loop run."""
    x = p.cycle_samples_ns
    return np.asarray(x if x is not None else np.zeros(0), dtype=np.int64)


def _overruns_in(cycle_ns: np.ndarray, period_s: float) -> tuple[int, int]:
    """(ticks that came later than one period after the previous, deadlines skipped)."""
    per = period_s * 1e9
    late = cycle_ns > 1.5 * per
    skipped = np.maximum(np.round(cycle_ns / per) - 1, 0)
    return int(late.sum()), int(skipped.sum())


# ================================================================== entry points

def in_private_netns() -> bool:
    from servo_rt.bus import netns_is_private

    return netns_is_private()


def needs_netns(config: str | None) -> bool:
    from servo_rt.daemon.config import example_config_path, load_config

    cfg = load_config(config or str(example_config_path()))
    return cfg.bus.interface == "udp_multicast"


def session_argv(args: Sequence[str]) -> list[str]:
    """The command that runs ``servo-rt bench daemon ARGS`` inside a fresh private netns."""
    from servo_rt.bus.netns import netns_command

    return netns_command([sys.executable, "-m", "servo_rt.cli.main", "bench", "daemon",
                          *args])


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m servo_rt.bench.daemon_jitter")
    sub = ap.add_subparsers(dest="what", required=True)
    s = sub.add_parser("serve", help="the daemon with per-tick timing samples (internal)")
    s.add_argument("--config")
    s.add_argument("--socket", required=True)
    s.add_argument("--samples", required=True)
    s.add_argument("--record", type=int, required=True)
    s.add_argument("--priority", type=int)
    s.add_argument("--cpu", type=int)
    s.add_argument("--switch-interval", type=float)
    s.add_argument("--control-priority", type=int, default=0)
    s.add_argument("--fast", choices=("0", "1", "auto"), default="auto")
    s.add_argument("--gil-hog", action="store_true")
    s.add_argument("--ahead", choices=("0", "1", "config"), default="config")
    s.add_argument("--wake-early-us", type=float)
    a = ap.parse_args(argv)
    return serve(a.config, a.socket, a.samples, a.record, a.priority, a.cpu, a.switch_interval,
                 a.control_priority, fast={"0": False, "1": True, "auto": None}[a.fast],
                 gil_hog=a.gil_hog, ahead={"0": False, "1": True, "config": None}[a.ahead],
                 wake_early_us=a.wake_early_us)


if __name__ == "__main__":
    sys.exit(main())
