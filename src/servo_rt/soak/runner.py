"""The soak session: the simulated drive and the daemon (servo_rt.demo.session.DemoSession),
random moves, random good and bad requests, random injected faults, and the checks.

Runs inside a private network namespace (servo_rt.soak.stage re-executes itself there); the
soak opens the same udp_multicast bus to send its fault frames. The daemon is restarted
(a new *segment*: new drive process, new daemon, new recording) every ``segment_s`` seconds,
which bounds the size of a recording, and after a fault that fault-reset + enable cannot
recover (an NMT reset of the drive).

Checks (each failure is listed in the report, the exit status is 1):

* every injected fault detected: FAULT with an expected reason (servo_rt.soak.faults);
* torque zero from the tick of the fault until the fault reset, in the recording;
* the next move after fault-reset + enable (or after the restart) completes;
* every bad request refused with its error code, and the move it came into completes at
  its target (no disturbance);
* every segment's recording complete: rows = the loop's tick counter, k = 0, 1, 2, ...
"""
from __future__ import annotations

import json
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.daemon.client import ControlClient, ControlError
from servo_rt.daemon.protocol import Limits
from servo_rt.daemon.state import timing_fault
from servo_rt.demo.session import DemoFailure, DemoSession, data_file
from servo_rt.errors import ServoRtError
from servo_rt.soak import faults as FK
from servo_rt.soak.plan import BadRequest, MoveBox, bad_requests, random_move

CHANNEL = "239.74.163.2"        # python-can's IPv4 group (servo_rt.demo.bus.UDP_GROUP)
RESET_ATTEMPTS = 3              # fault-reset + enable tried this often before a restart
FAULT_STATE = 4                 # servo_rt.daemon.recorder STATE_CODES[State.FAULT]
WRITTEN = re.compile(r"telemetry written to (\S+): (\d+) rows, (\d+) loop ticks")


@dataclass(frozen=True)
class SoakOptions:
    out: Path
    duration_s: float = 60.0          # s of soak (wall clock)
    period_s: float = 0.0005          # s, the daemon's control period
    seed: int = 1
    fault_every_s: float = 6.0        # s, mean time between injected faults
    kinds: tuple[str, ...] = FK.KINDS
    bad_per_s: float = 4.0            # bad requests per second of move
    segment_s: float = 600.0          # s, the daemon and drive are restarted this often
    stop_s: tuple[float, float] = (0.03, 0.3)   # s, range of plant-stop durations
    keep: bool = False                # keep recordings and drive logs of finished segments
    progress_s: float = 10.0          # s between progress lines


@dataclass
class FaultResult:
    kind: str
    segment: int
    k_before: int                     # loop tick read right before the injection
    param: float
    reason: str = ""
    detail: str = ""
    detected: bool = False
    k_fault: int | None = None        # tick of the FAULT (recording)
    ticks_to_detect: int | None = None
    torque_zero: bool | None = None   # tau = 0 in the recording from k_fault to the reset
    recovered: bool = False
    recovered_by: str = ""            # "fault-reset + enable" or "daemon restart"
    notes: list[str] = field(default_factory=list)


@dataclass
class SegmentResult:
    n: int
    ticks: int = 0
    rows: int = 0
    record_ok: bool = False
    overruns: int = 0
    missed: int = 0
    stale_ticks: int = 0
    daemon_rc: int | None = None
    spontaneous: list[dict[str, Any]] = field(default_factory=list)   # faults not injected
    notes: list[str] = field(default_factory=list)


def soak_config(text: str, period_s: float) -> str:
    """The example daemon configuration at ``period_s``; the drive's SYNC watchdog 0.1 s
    and the heartbeat timeout 0.5 s (stalls of this shared VM up to ~90 ms were measured:
    the faults under test are the injected ones)."""
    subs = {("loop", "period_s"): repr(period_s), ("axes", "sync_timeout_s"): "0.1",
            ("axes", "heartbeat_timeout_s"): "0.5"}
    section, out = "", []
    for ln in text.splitlines():
        head = re.match(r"^\s*\[\[?([^\]]+)\]\]?", ln)
        if head:
            section = head.group(1).strip()
        m = re.match(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)(\S+)(.*)$", ln)
        if m and (section, m.group(2)) in subs:
            ln = f"{m.group(1)}{m.group(2)}{m.group(3)}{subs.pop((section, m.group(2)))}" \
                 f"{m.group(5)}"
        out.append(ln)
    if subs:
        raise ValueError(f"not in the example configuration: {sorted(subs)}")
    return "\n".join(out) + "\n"


def raw_request(path: Path, line: bytes, timeout: float = 10.0) -> dict[str, Any]:
    """One raw line on a fresh connection; the first reply."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(path))
        s.sendall(line)
        buf = b""
        while b"\n" not in buf:
            chunk = s.recv(65536)
            if not chunk:
                raise ControlError("connection", "closed before the reply")
            buf += chunk
        return dict(json.loads(buf.split(b"\n", 1)[0]))
    finally:
        s.close()


class Soak:
    def __init__(self, opts: SoakOptions, progress: Callable[[str], None]) -> None:
        from servo_rt.daemon.config import load_config

        self.o = opts
        self.progress = progress
        self.rng = np.random.default_rng(opts.seed)
        opts.out.mkdir(parents=True, exist_ok=True)
        self.axis_toml = opts.out / "axis.toml"
        self.axis_toml.write_text(soak_config(data_file("axis-sim.toml").read_text(),
                                              opts.period_s))
        cfg = load_config(self.axis_toml)
        ax = cfg.axes[0]
        self.joint, self.node = ax.name, ax.node_id
        lim = ax.limits
        self.limits = Limits(lim.position_min_rad, lim.position_max_rad, lim.velocity_rad_s,
                             lim.acceleration_rad_s2, lim.jerk_rad_s3)
        self.box = MoveBox.from_limits(self.limits)
        self.bad: list[BadRequest] = bad_requests(self.joint, self.limits,
                                                  cfg.control.max_line_bytes)
        self.session: DemoSession | None = None
        self.seg: SegmentResult | None = None
        self.seg_t0 = 0.0
        self.segments: list[SegmentResult] = []
        self.faults: list[FaultResult] = []
        self.pending: FaultResult | None = None      # recovered once the next move completes
        self.moves = {"ok": 0, "failed": 0, "cut_by_fault": 0}
        self.bad_stats = {"sent": 0, "refused": 0, "wrong": 0}
        self.good_requests = 0
        self.failures: list[str] = []
        self._work: Path | None = None
        self._bus: Any = None
        self.injector: FK.Injector | None = None

    # ------------------------------------------------------------------ segments
    def _c(self) -> ControlClient:
        assert self.session is not None and self.session.client is not None
        return self.session.client

    def status(self) -> dict[str, Any]:
        return self._c().status()

    def start_segment(self) -> None:
        n = len(self.segments) + 1
        d = self.o.out / f"seg{n:03d}"
        d.mkdir(parents=True, exist_ok=True)
        self._work = Path(tempfile.mkdtemp(prefix="servo-rt-soak-"))
        s = DemoSession(d, self._work, "udp_multicast", CHANNEL, lambda m: None)
        s.axis_toml = self.axis_toml
        self.session = s
        self.seg = SegmentResult(n)
        self.segments.append(self.seg)
        s.start()
        self.seg_t0 = time.monotonic()
        self._c().enable()
        self.progress(f"segment {n}: drive and daemon started ({d})")

    def end_segment(self) -> None:
        s, seg = self.session, self.seg
        assert s is not None and seg is not None
        try:
            st = self.status()
            loop = st.get("loop") or {}
            seg.overruns, seg.missed = int(loop.get("overruns", 0)), int(loop.get("missed", 0))
            seg.stale_ticks = int((st.get("counters") or {}).get("stale_ticks", 0))
        except ControlError as exc:
            seg.notes.append(f"no final status: {exc.message}")
        s.stop()
        s.close()
        seg.daemon_rc = s.daemon_rc
        if s.daemon_rc != 0:
            self.fail(f"segment {seg.n}: the daemon exited with status {s.daemon_rc}")
        m = WRITTEN.search(s.daemon_out.read_text(errors="replace"))
        if m is None:
            self.fail(f"segment {seg.n}: the daemon did not report its recording")
        else:
            seg.rows, seg.ticks = int(m.group(2)), int(m.group(3))
            try:
                self._check_recording(s, seg)
            except (OSError, ValueError, ServoRtError) as exc:
                self.fail(f"segment {seg.n}: recording {s.record} unreadable: {exc}")
        if not self.o.keep:
            for p in (s.record, s.drive_log):
                p.unlink(missing_ok=True)
        if self._work is not None:
            shutil.rmtree(self._work, ignore_errors=True)
        self.session = None

    def _check_recording(self, s: DemoSession, seg: SegmentResult) -> None:
        from servo_rt.daemon.recorder import load

        rec = load(s.record)
        k = rec["k"]
        seg.record_ok = bool(seg.rows == seg.ticks == len(k)
                             and np.array_equal(k, np.arange(len(k))))
        if not seg.record_ok:
            self.fail(f"segment {seg.n}: recording incomplete: {len(k)} rows, the daemon "
                      f"said {seg.rows} rows of {seg.ticks} loop ticks")
        state, tau = rec["state"], rec["tau"]
        fault = state == FAULT_STATE
        starts = np.flatnonzero(fault & ~np.concatenate(([False], fault[:-1])))
        mine = [f for f in self.faults if f.segment == seg.n]
        used: set[int] = set()
        for f in mine:
            after = starts[k[starts] >= f.k_before]
            if not len(after):
                if f.detected:
                    f.notes.append("no FAULT row in the recording after the injection")
                    self.fail(f"{f.kind} fault at tick {f.k_before}: not in the recording")
                continue
            i0 = int(after[0])
            used.add(i0)
            f.k_fault = int(k[i0])
            f.ticks_to_detect = int(k[i0]) - f.k_before
            i1 = _episode_end(fault, i0)
            f.torque_zero = bool(np.all(tau[i0:i1] == 0.0))
            if not f.torque_zero:
                self.fail(f"{f.kind} fault at tick {f.k_fault}: torque not zero in the "
                          f"recording ({int(np.count_nonzero(tau[i0:i1]))} ticks)")
        for start in starts.tolist():
            if start in used:
                continue
            end = _episode_end(fault, start)
            zero = bool(np.all(tau[start:end] == 0.0))
            for sp in seg.spontaneous:
                if sp.get("k_fault") is None:
                    sp["k_fault"], sp["torque_zero"] = int(k[start]), zero
                    break
            if not zero:
                self.fail(f"segment {seg.n}: FAULT at tick {int(k[start])} with torque not "
                          "zero")

    def restart(self, why: str) -> None:
        self.progress(f"restarting the drive and the daemon: {why}")
        self.end_segment()
        self.start_segment()

    def fail(self, msg: str) -> None:
        self.failures.append(msg)
        self.progress(f"CHECK FAILED: {msg}")

    # ------------------------------------------------------------------ faults
    def inject(self, kind: str) -> FaultResult:
        assert self.session is not None and self.seg is not None
        assert self.injector is not None and self.session.plant is not None
        k0 = int(self.status()["loop"]["ticks"])
        param = 0.0
        if kind == "plant-stop":
            param = float(self.rng.uniform(*self.o.stop_s))
            self.injector.stop_process(self.session.plant.pid, param)
        elif kind == "emcy":
            param = FK.INJECTED_EMCY
            self.injector.emcy()
        elif kind == "nmt-reset":
            param = self.node
            self.injector.nmt_reset()
        elif kind == "bad-rpdo":
            self.injector.bad_rpdo()
        else:
            raise ValueError(kind)
        f = FaultResult(kind, self.seg.n, k0, param)
        self.faults.append(f)
        self._detect_and_recover(f)
        return f

    def _wait_fault(self, timeout: float = 5.0) -> dict[str, Any]:
        end = time.monotonic() + timeout
        while True:
            st = self.status()
            if st["state"] == "FAULT" or time.monotonic() > end:
                return st
            time.sleep(0.005)

    def _detect_and_recover(self, f: FaultResult) -> None:
        st = self._wait_fault()
        fault = st.get("fault") or {}
        f.reason, f.detail = str(fault.get("reason", "")), str(fault.get("detail", ""))
        f.detected = FK.matches(f.kind, st.get("fault"))
        if st["state"] != "FAULT":
            self.fail(f"{f.kind}: not detected within 5 s (state {st['state']})")
        elif not f.detected:
            self.fail(f"{f.kind}: FAULT {f.reason}: {f.detail} (expected "
                      f"{'/'.join(FK.EXPECTED[f.kind])})")
        self.recover(f)

    def recover(self, f: FaultResult | None) -> None:
        """fault-reset + enable; a restart where that does not bring the drive back."""
        how = "fault-reset + enable"
        try:
            for attempt in range(1, RESET_ATTEMPTS + 1):
                self._c().fault_reset()
                time.sleep(0.1)
                st = self.status()
                if st["state"] == "FAULT":
                    # e.g. the drive's own SYNC watchdog, latched when a stopped drive process
                    # runs again, arrives after the first reset: reset again, as an operator
                    fault = st.get("fault") or {}
                    if f is not None:
                        f.notes.append(f"reset {attempt}: FAULT again: {fault.get('reason')}: "
                                       f"{fault.get('detail')}")
                    continue
                try:
                    self._c().enable()
                except ControlError as exc:      # faulted again between reset and enable
                    if f is not None:
                        f.notes.append(f"enable {attempt}: {exc.message}")
                    continue
                st = self.status()
                if st["state"] == "ENABLED":
                    break
            else:
                raise ControlError("state", f"state {st['state']} after {RESET_ATTEMPTS} "
                                            "fault resets")
        except ControlError as exc:
            if f is not None:
                f.notes.append(f"fault-reset + enable: {exc.message}")
                if f.kind not in FK.NEEDS_RESTART:
                    self.fail(f"{f.kind}: fault-reset + enable failed: {exc.message}")
            self.restart(f"after {f.kind if f else 'a fault'}: {exc.message}")
            how = "daemon restart"
        if f is not None:
            f.recovered_by = how
            self.pending = f

    def spontaneous(self, st: dict[str, Any]) -> None:
        """A FAULT nobody injected: recorded; a timing fault (a stall of this machine) is
        not a failure of the daemon, any other is."""
        assert self.seg is not None
        fault = st.get("fault") or {}
        why = timing_fault(st)
        entry = {"reason": fault.get("reason"), "detail": fault.get("detail"),
                 "timing": why is not None, "k_status": int(st["loop"]["ticks"])}
        self.seg.spontaneous.append(entry)
        self.progress(f"FAULT not injected: {fault.get('reason')}: {fault.get('detail')}"
                      f"{' (a timing fault: this machine stalled)' if why else ''}")
        if why is None:
            self.fail(f"FAULT not injected: {fault.get('reason')}: {fault.get('detail')}")
        self.recover(None)

    # ------------------------------------------------------------------ requests
    def send_bad(self) -> None:
        assert self.session is not None
        b = self.bad[int(self.rng.integers(len(self.bad)))]
        self.bad_stats["sent"] += 1
        try:
            rep = raw_request(self.session.socket, b.line)
        except (OSError, ControlError, ValueError) as exc:
            self.bad_stats["wrong"] += 1
            self.fail(f"bad request {b.what!r}: no reply ({exc})")
            return
        code = (rep.get("error") or {}).get("code")
        if rep.get("ok") is False and code in b.codes:
            self.bad_stats["refused"] += 1
        else:
            self.bad_stats["wrong"] += 1
            self.fail(f"bad request {b.what!r}: reply {rep} (expected {'/'.join(b.codes)})")

    def send_good(self) -> None:
        c = self._c()
        pick = int(self.rng.integers(3))
        if pick == 0:
            c.ping()
        elif pick == 1:
            c.status()
        else:
            c.subscribe(decimation=int(self.rng.integers(1, 100)))
            c.unsubscribe()
        self.good_requests += 1

    # ------------------------------------------------------------------ moves
    def move(self, inject_kind: str | None) -> None:
        st = self.status()
        if st["state"] == "FAULT":
            self.spontaneous(st)
            return
        q0 = float(st["axes"][self.joint]["reference"])
        req = random_move(self.rng, self.joint, q0, self.box)
        target = float(req["waypoints"][-1]["q"][0])
        fields = {k: v for k, v in req.items() if k != "cmd"}
        try:
            rep = self._c().request("move", **fields)
        except ControlError as exc:
            st = self.status()
            if st["state"] == "FAULT":
                self.spontaneous(st)
                return
            self.moves["failed"] += 1
            self.fail(f"move {req} refused: {exc.message}")
            return
        t_end = float(rep["t_end"])
        span = t_end - float(rep["t_start"])
        wall0 = time.monotonic()
        inject_at = wall0 + float(self.rng.uniform(0.1, 0.9)) * span if inject_kind else None
        budget = 3.0 * span + 10.0
        bad_p = min(1.0, self.o.bad_per_s * 0.02)
        while True:
            if inject_at is not None and time.monotonic() >= inject_at:
                self.moves["cut_by_fault"] += 1
                self.inject(inject_kind or "")
                return
            if self.rng.random() < bad_p:
                self.send_bad()
            if self.rng.random() < bad_p / 2:
                self.send_good()
            st = self.status()
            if st["state"] == "FAULT":
                self.moves["cut_by_fault"] += 1
                self.spontaneous(st)
                return
            ax = st["axes"][self.joint]
            if st["state"] == "ENABLED" and float(st["t"]) >= t_end:
                if abs(float(ax["reference"]) - target) > 1e-6:
                    self.moves["failed"] += 1
                    self.fail(f"move to {target:g} rad ended at reference {ax['reference']}")
                else:
                    self.moves["ok"] += 1
                    if self.pending is not None:
                        self.pending.recovered = True
                        self.pending = None
                return
            if time.monotonic() - wall0 > budget:
                self.moves["failed"] += 1
                self.fail(f"move to {target:g} rad did not end within {budget:.1f} s: "
                          f"state {st['state']}, t {st['t']:.3f} s (ends {t_end:.3f} s)")
                self._c().stop()
                return
            time.sleep(0.02)

    # ------------------------------------------------------------------ the run
    def run(self) -> dict[str, Any]:
        from servo_rt.bus import BusConfig, open_bus

        t0 = time.monotonic()
        self._bus = open_bus(BusConfig("udp_multicast", CHANNEL))
        self.injector = FK.Injector(self._bus, self.node)
        try:
            self.start_segment()
            t_stop = t0 + self.o.duration_s
            next_fault = t0 + float(self.rng.exponential(self.o.fault_every_s))
            next_progress = t0 + self.o.progress_s
            while time.monotonic() < t_stop:
                if time.monotonic() - self.seg_t0 > self.o.segment_s:
                    self.restart(f"segment of {self.o.segment_s:g} s done")
                kind = None
                # no fault into the move that checks the recovery from the last one
                if time.monotonic() >= next_fault and self.pending is None:
                    kind = str(self.rng.choice(self.o.kinds))
                    next_fault = time.monotonic() + float(
                        self.rng.exponential(self.o.fault_every_s))
                try:
                    if self.rng.random() < 0.3:
                        self.send_good()
                    self.move(kind)
                except ControlError as exc:     # no reply (timeout, daemon gone): restart
                    self.fail(f"control socket: {exc.message}")
                    self.restart(f"the daemon did not answer: {exc.message}")
                if time.monotonic() >= next_progress:
                    next_progress = time.monotonic() + self.o.progress_s
                    self.progress(self.progress_line(time.monotonic() - t0))
            if self.pending is not None:        # the last fault's recovery gets its move
                self.move(None)
            self.end_segment()
        except DemoFailure as exc:
            self.fail(f"the drive or the daemon failed: {exc}")
        finally:
            if self.session is not None:
                self.session.close()
            self._bus.shutdown()
        return self.report(time.monotonic() - t0)

    def progress_line(self, elapsed: float) -> str:
        ticks = sum(s.ticks for s in self.segments[:-1])
        try:
            st = self.status()
            ticks += int(st["loop"]["ticks"])
            late = int(st["loop"]["overruns"]) + sum(s.overruns for s in self.segments[:-1])
        except ControlError:
            late = -1
        inj = len(self.faults)
        det = sum(f.detected for f in self.faults)
        rec = sum(f.recovered for f in self.faults)
        return (f"soak {elapsed:.0f}/{self.o.duration_s:g} s: {ticks} cycles, moves "
                f"{self.moves['ok']} ok, faults {inj} injected / {det} detected / {rec} "
                f"recovered, bad requests {self.bad_stats['refused']}/{self.bad_stats['sent']} "
                f"refused, {late} late ticks, {len(self.failures)} failed checks")

    def report(self, elapsed: float) -> dict[str, Any]:
        per_kind: dict[str, Any] = {}
        for kind in self.o.kinds:
            fs = [f for f in self.faults if f.kind == kind]
            ticks = [f.ticks_to_detect for f in fs if f.ticks_to_detect is not None]
            per_kind[kind] = {
                "injected": len(fs), "detected": sum(f.detected for f in fs),
                "torque_zero": sum(bool(f.torque_zero) for f in fs),
                "recovered": sum(f.recovered for f in fs),
                "recovered_by_restart": sum(f.recovered_by == "daemon restart" for f in fs),
                # faults that needed more than one fault-reset (FAULT again right after it)
                "reset_again": sum(any(n.startswith(("reset ", "enable ")) for n in f.notes)
                                   for f in fs),
                "ticks_to_detect_p50": float(np.median(ticks)) if ticks else None,
                "ticks_to_detect_max": max(ticks) if ticks else None,
                "reasons": sorted({f.reason for f in fs}),
            }
        for f in self.faults:
            if not f.recovered and f is not self.pending:
                self.failures.append(f"{f.kind} fault at tick {f.k_before} (segment "
                                     f"{f.segment}): the next move did not complete")
        spont = [s for seg in self.segments for s in seg.spontaneous]
        return {
            "options": {k: (str(v) if isinstance(v, Path) else v)
                        for k, v in asdict(self.o).items()},
            "elapsed_s": elapsed,
            "cycles": sum(s.ticks for s in self.segments),
            "segments": [asdict(s) for s in self.segments],
            "moves": self.moves,
            "good_requests": self.good_requests,
            "bad_requests": self.bad_stats,
            "faults": per_kind,
            "fault_log": [asdict(f) for f in self.faults],
            "spontaneous_faults": spont,
            "late_ticks": {"overruns": sum(s.overruns for s in self.segments),
                           "missed": sum(s.missed for s in self.segments),
                           "stale": sum(s.stale_ticks for s in self.segments)},
            "recording_complete": all(s.record_ok for s in self.segments),
            "failures": self.failures,
            "ok": not self.failures,
            "units": {"elapsed_s": "s", "cycles": "ticks", "ticks_to_detect": "ticks",
                      "period_s": "s"},
        }


def _episode_end(fault: np.ndarray, i0: int) -> int:
    """Index after the last row of the FAULT episode starting at i0."""
    rest = np.flatnonzero(~fault[i0:])
    return i0 + int(rest[0]) if len(rest) else len(fault)


def summary_lines(r: dict[str, Any]) -> list[str]:
    o, lt, b, sp = r["options"], r["late_ticks"], r["bad_requests"], r["spontaneous_faults"]
    lines = [(f"servo-rt soak: {r['elapsed_s']:.0f} s at {float(o['period_s']) * 1e6:g} us, "
              f"{r['cycles']} cycles in {len(r['segments'])} segment(s), {r['moves']['ok']} "
              f"moves completed ({r['moves']['cut_by_fault']} cut by a fault, "
              f"{r['moves']['failed']} failed)"),
             (f"  {'fault':<11} {'injected':>8} {'detected':>8} {'torque 0':>8} "
              f"{'recovered':>9} {'restart':>7} {'ticks p50':>9} {'max':>6}  reasons")]
    for kind, k in r["faults"].items():
        p50 = "-" if k["ticks_to_detect_p50"] is None else f"{k['ticks_to_detect_p50']:.0f}"
        mx = "-" if k["ticks_to_detect_max"] is None else str(k["ticks_to_detect_max"])
        lines.append(f"  {kind:<11} {k['injected']:>8} {k['detected']:>8} "
                     f"{k['torque_zero']:>8} {k['recovered']:>9} "
                     f"{k['recovered_by_restart']:>7} {p50:>9} {mx:>6}  "
                     f"{', '.join(k['reasons'])}")
    timing = sum(1 for x in sp if x["timing"])
    lines.append(f"  faults not injected: {len(sp)} ({timing} timing faults of this machine)")
    lines.append(f"  late ticks: {lt['overruns']} overruns, {lt['missed']} deadlines skipped; "
                 f"{lt['stale']} ticks on a stale position")
    lines.append(f"  requests: {b['refused']}/{b['sent']} bad ones refused with their code, "
                 f"{r['good_requests']} good ones answered")
    lines.append("  recording complete (rows = loop ticks, every segment): "
                 + ("yes" if r["recording_complete"] else "NO"))
    lines.append("  checks: " + ("all passed" if r["ok"] else f"{len(r['failures'])} FAILED"))
    lines += [f"    {x}" for x in r["failures"][:20]]
    return lines


__all__ = ["FaultResult", "SegmentResult", "Soak", "SoakOptions", "soak_config",
           "summary_lines"]
