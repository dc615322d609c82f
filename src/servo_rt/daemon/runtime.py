"""The servo daemon: one CST axis over CAN, the 0.5 ms loop, the control socket.

Threads and who owns what:

* **loop thread** (:class:`~servo_rt.daemon.loop.LoopThread`, SCHED_FIFO where permitted):
  every period TPDOs -> C tick -> RPDO -> SYNC (:meth:`Daemon.cycle`; on the C fast path the
  wait and that exchange are one C call, :meth:`Daemon._fast_step`, and Python does the
  bookkeeping after the frames are out, :meth:`Daemon._cycle_fast`). It is the only thread
  that touches the C axis (queue push and reset, tick) and the bus. It takes work from
  :attr:`Daemon.inbox`, a deque (atomic under the GIL, never blocks), a few items per tick.
* **control thread** (:class:`~servo_rt.daemon.server.ControlServer`): parses requests and
  calls the :class:`~servo_rt.daemon.controller.Controller` methods here, which check the
  state, plan (the online planner runs here, not in the loop) and post work to the inbox.
* **main thread**: set-up, signals, the systemd watchdog, the controlled shutdown.

A request that fails (bad waypoints, a planned path beyond the limits, a full queue) is
refused whole: the planner is restored and nothing reaches the loop.
"""
from __future__ import annotations

import copy
import logging
import math
import signal
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.cia402.statemachine import State as DriveState
from servo_rt.core import Axis, FeedForward, ffi, lib
from servo_rt.daemon.config import AxisSection, DaemonConfig
from servo_rt.daemon.drive_link import CW_ENABLE, CW_QUICK_STOP, CW_SHUTDOWN, DriveLink
from servo_rt.daemon.loop import LoopThread
from servo_rt.daemon.protocol import Limits, Waypoint
from servo_rt.daemon.recorder import Recorder
from servo_rt.daemon.rt import CpuDmaLatency, RtSettings, keep_off_cpu, ring_in_order
from servo_rt.daemon.sdnotify import LoopWatchdog, SdNotifier
from servo_rt.daemon.state import CommandRefused, FaultReason, State, StateMachine
from servo_rt.daemon.telemetry import TelemetryRing
from servo_rt.errors import InputError
from servo_rt.planner import OnlinePlanner, SegmentTable, plan_septic, trapezoid_from_times
from servo_rt.planner import Waypoint as PWaypoint

log = logging.getLogger("servo_rt.daemon")

LEAD_S = 0.02               # a new move starts this long after the request (s)
PUSH_PER_TICK = 16          # segments the loop moves from the inbox into the C queue per tick
CHECK_BLOCK = 4096          # path samples per numpy call when a request is checked (GIL)
STATUS = {0: "ok", 1: "hold", 2: "starved", 3: "waiting"}


@dataclass(frozen=True)
class MoveOptions:
    """Per-move options of the protocol's ``move``/``append`` (docs/control-protocol.md)."""

    profile: str = "septic"          # "septic" (jerk-continuous) or "trapezoid"
    feedforward: bool | None = None  # None: as configured
    accel: float | None = None       # rad/s^2, trapezoid only (default: the axis limit)
    more: bool = False               # more waypoints will be appended to this stream


class TickExtras:
    """Per-tick timing samples beside RtLoop's (``record_timing``, servo-rt bench daemon), in
    RtLoop's ring order: when the SYNC had gone out, and when the tick's Python code began
    (the GIL re-acquired), both ns after the deadline; on the C path also the GIL hand-over
    before the tick's wait (ns from the Python call to the C function's entry: cffi's
    release of the GIL, which waits for a thread that asked for it to take it)."""

    def __init__(self, cap: int, loop_c: Any) -> None:
        self.cap = cap
        self._c = loop_c
        self.buffers = {name: np.zeros(cap, np.int64) for name in ("sync_out", "python",
                                                                    "handover")}

    def put(self, name: str, v: int) -> None:
        self.buffers[name][(self._c.ticks - 1) % self.cap] = v

    def sync_out(self, timing: Any, done_ns: int) -> None:
        self.put("sync_out", done_ns - timing.deadline_ns if done_ns else -1)

    def python(self, timing: Any) -> None:
        self.put("python", time.monotonic_ns() - timing.deadline_ns)

    def samples(self, name: str) -> np.ndarray:
        """In tick order, the last ``cap`` ticks (as RtLoop.samples('wake'))."""
        return ring_in_order(self.buffers[name], int(self._c.ticks))


def feedforward_of(ax: AxisSection) -> FeedForward | None:
    f = ax.feedforward
    if f.model == "physical":
        return FeedForward.from_physical(f.J1, f.J2, f.b1, f.b2, f.k)
    if f.model == "gains":
        return FeedForward.from_gains(f.a4, f.a3, f.a2, f.a1, f.k)
    return None


class Daemon:
    """One axis; implements the control server's Controller interface."""

    def __init__(self, cfg: DaemonConfig, bus: Any, *, record: str | None = None,
                 record_timing: int = 0, fast: bool | None = None) -> None:
        if len(cfg.axes) != 1:
            raise InputError(f"{cfg.source}: axes: servo-rt run drives one axis per process "
                             f"(found {len(cfg.axes)}); run one daemon per axis")
        self.cfg = cfg
        self.record_timing = record_timing  # per-tick timing samples kept (servo-rt bench daemon)
        self.ax_cfg = ax = cfg.axes[0]
        self.period = cfg.loop.period_s
        self.ff = feedforward_of(ax)
        self.ff_default = bool(ax.feedforward.enabled and self.ff is not None)
        self.axis = Axis(ax.pid_params(self.period), self.ff, ff_enabled=self.ff_default,
                         ref_mode="motor" if ax.feedforward.reference == "motor" else "load")
        self.link = DriveLink(bus, cfg, ax, fast=fast)  # fast: the C fast path (fastpath.py)
        self.sm = StateMachine()
        self.inbox: deque[tuple[Any, ...]] = deque()
        ring_n = max(1, int(cfg.telemetry.ring_s / self.period))
        self.ring = TelemetryRing(ring_n)
        path = record if record is not None else cfg.telemetry.file
        self.recorder = Recorder(Path(path), cfg.telemetry.decimation) if path else None
        lim = ax.limits
        self._limits = {ax.name: Limits(lim.position_min_rad, lim.position_max_rad,
                                        lim.velocity_rad_s, lim.acceleration_rad_s2,
                                        lim.jerk_rad_s3)}
        self.sat_ticks = lim.saturation_ticks(self.period)
        self.feedback_timeout = cfg.loop.feedback_timeout_ticks
        self.wait_s = cfg.loop.tpdo_wait * self.period  # longest wait for a late TPDO
        # --- shared between threads (single writer each; plain attribute writes)
        self.t_now = 0.0            # control time of the last tick (s)   [loop]
        self.meas = 0.0             # last measured position (rad)        [loop]
        self.gen = 0                # move generation: stale inbox items are dropped [loop]
        self.drive_enabled = False  # the drive is in Operation Enabled and the loop commands it
        self.starved = False
        self.fault_tick: int | None = None
        self.missing = 0
        self.feedback_seen = False
        self.saturated = 0
        self.counters = {"feedback_missing": 0, "segments_pushed": 0, "refused": 0}
        self._cw = CW_SHUTDOWN
        self._pending: SegmentTable | None = None   # segments waiting for room in the C queue
        self._pending_gen = -1
        self._stop_quick = False
        self._k = 0
        self._fast_in: tuple[State, bool, int] = (State.IDLE, False, CW_SHUTDOWN)
        self._extras: TickExtras | None = None     # per-tick timing beyond RtLoop's (bench)
        # --- control thread only
        self._lock = threading.Lock()              # serialises controller calls
        self._planner: OnlinePlanner | None = None
        self._plan_end: tuple[float, tuple[float, float, float, float]] | None = None
        self._plan_gen = 0
        self.loop: LoopThread | None = None
        self._dma: CpuDmaLatency | None = None
        self._shutdown = threading.Event()

    # ================================================================ Controller (control thread)
    def limits(self) -> Mapping[str, Limits]:
        return self._limits

    def _axis_ok(self, axis: str | None) -> None:
        if axis is not None and axis != self.ax_cfg.name:
            raise CommandRefused(f"no axis {axis!r}", code="unknown-axis")

    def _reply(self) -> dict[str, Any]:
        return {"state": self.sm.state.value, "queue_depth": self.axis.depth}

    def enable(self, axis: str | None, timeout: float = 2.0) -> dict[str, Any]:
        self._axis_ok(axis)
        with self._lock:
            if self.sm.state is State.FAULT:
                self.sm.enable()  # raises: send fault-reset first
            if self.sm.state is State.IDLE:
                self.inbox.append(("enable",))
                self.sm.enable()
        deadline = time.monotonic() + timeout
        while not self.drive_enabled and time.monotonic() < deadline:
            if self.sm.state is State.FAULT:
                raise CommandRefused(f"enable: the drive faulted: {self.sm.snapshot.detail}",
                                     code="state")
            time.sleep(0.002)
        if not self.drive_enabled:
            raise CommandRefused(f"enable: the drive did not reach Operation Enabled within "
                                 f"{timeout:g} s (drive state: {self.link.drive_state()})",
                                 code="state")
        return self._reply()

    def disable(self, axis: str | None) -> dict[str, Any]:
        self._axis_ok(axis)
        with self._lock:
            self.sm.disable()
            self._planner = None
            self._plan_end = None
            self.inbox.append(("disable",))
        return self._reply()

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self._axis_ok(axis)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self._lock:
            st = self.sm.state
            if st is not State.ENABLED:
                self.sm.move()  # raises with the reason
            t0 = max(self.t_now + LEAD_S, self.axis.queue_end[0])
            q0 = self.axis.queue_end[1]
            start = (q0, 0.0, 0.0, 0.0)
            table = self._plan(None, start, t0, waypoints, opts)
            # post before MOVING: else the loop can see MOVING with an empty queue and inbox
            # in between and call it done (the move then runs in state ENABLED)
            self._post(table, opts)
            self.sm.move()
            return {**self._reply(), "t_start": t0, "t_end": self._plan_end[0] if self._plan_end
                    else t0, "segments": len(table)}

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self._axis_ok(axis)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self._lock:
            if self.sm.state not in (State.ENABLED, State.MOVING):
                self.sm.append()  # raises with the reason
            planner = self._planner
            if self._plan_end is None or self._plan_end[0] < self.t_now + LEAD_S * 0.5:
                # nothing planned ahead (idle, or the queue ran dry): start from where it holds
                planner = None
                t0 = max(self.t_now + LEAD_S, self.axis.queue_end[0])
                start = (self.axis.queue_end[1], 0.0, 0.0, 0.0)
            else:
                t0, start = self._plan_end
            table = self._plan(planner, start, t0, waypoints, opts)
            self._post(table, opts)  # before the state change, as in move()
            self.sm.append()
            return {**self._reply(), "segments": len(table),
                    "pending_waypoints": self._planner.pending if self._planner else 0}

    def _plan(self, planner: OnlinePlanner | None, start: tuple[float, float, float, float],
              t0: float, wps: Sequence[Waypoint], opts: MoveOptions) -> SegmentTable:
        """Plan ``wps`` (all or nothing); updates the planner state only on success."""
        if opts.profile == "trapezoid":
            return self._plan_trapezoid(start, t0, wps, opts)
        if opts.profile != "septic":
            raise CommandRefused(f"profile: unknown {opts.profile!r} (septic, trapezoid)",
                                 code="bad-request")
        trial = copy.deepcopy(planner) if planner is not None else OnlinePlanner(
            PWaypoint(*start, T=None), t0, source="stream waypoint")
        parts = []
        for i, w in enumerate(wps):
            try:
                parts.append(trial.push(PWaypoint(w.q, w.v, w.a, w.j, None), after=w.T))
            except InputError as exc:
                raise CommandRefused(f"waypoints[{i}]: {exc}", code="bad-waypoint") from None
        if not opts.more:
            parts.append(trial.finish())
        table = SegmentTable.concat(parts)
        self._check_path(table, wps)
        if len(table) > self.axis.free:
            raise CommandRefused(f"queue full: {len(table)} segments do not fit "
                                 f"({self.axis.free} free)", code="busy")
        self._planner = trial if opts.more else None
        self._plan_end = (trial.t_end, trial.state)
        return table

    def _plan_trapezoid(self, start: tuple[float, float, float, float], t0: float,
                        wps: Sequence[Waypoint], opts: MoveOptions) -> SegmentTable:
        if len(wps) != 1:
            raise CommandRefused("trapezoid: give exactly one waypoint (target q, T = move "
                                 "time)", code="bad-waypoint")
        if any(abs(x) > 0 for x in start[1:]):
            raise CommandRefused("trapezoid: starts only from rest", code="state")
        a = opts.accel if opts.accel is not None else self._limits[self.ax_cfg.name] \
            .acceleration_rad_s2
        d = wps[0].q - start[0]
        T = wps[0].T
        if d == 0:
            raise CommandRefused("trapezoid: already at the target", code="bad-waypoint")
        disc = T * T - 4 * abs(d) / a
        if not (math.isfinite(a) and a > 0) or disc < 0:
            raise CommandRefused(f"trapezoid: {abs(d):g} rad in {T:g} s needs an acceleration "
                                 f">= {4 * abs(d) / T**2:g} rad/s^2, got {a:g}",
                                 code="bad-waypoint")
        t_acc = (T - math.sqrt(disc)) / 2
        table = trapezoid_from_times(start[0], math.copysign(a, d), t_acc, T - 2 * t_acc, t_acc,
                                     t0)
        self._check_path(table, wps)
        self._planner = None
        self._plan_end = (table.t_end, (wps[0].q, 0.0, 0.0, 0.0))
        return table

    def _check_path(self, table: SegmentTable, wps: Sequence[Waypoint]) -> None:
        """The planned path itself must respect the limits (not only its waypoints)."""
        if not len(table):
            return
        lim = self._limits[self.ax_cfg.name]
        t_all = np.linspace(table.t_start, table.t_end, 40 * len(table) + 1)
        # in blocks: one numpy call over the whole path (40 samples per segment, 10
        # coefficients each) held the GIL for milliseconds, and the loop's Python
        # bookkeeping waits for the GIL (csrc/canio.c sends the frames, but only after it)
        for b in range(0, len(t_all), CHECK_BLOCK):
            self._check_block(table, t_all[b:b + CHECK_BLOCK], lim)

    def _check_block(self, table: SegmentTable, t: np.ndarray, lim: Limits) -> None:
        st = table.evaluate(t, order=3)
        checks = ((0, "position", "rad"), (1, "velocity", "rad/s"), (2, "acceleration",
                                                                      "rad/s^2"))
        for col, name, unit in checks:
            x = st[:, col]
            if col == 0:
                bad = (x < lim.position_min_rad - 1e-9) | (x > lim.position_max_rad + 1e-9)
                bound = f"[{lim.position_min_rad:g}, {lim.position_max_rad:g}]"
            else:
                lim_v = lim.velocity_rad_s if col == 1 else lim.acceleration_rad_s2
                bad = np.abs(x) > lim_v * (1 + 1e-9)
                bound = f"{lim_v:g}"
            if bad.any():
                i = int(np.argmax(bad))
                seg = int(table.data["tag"][min(np.searchsorted(table.t0, t[i], "right") - 1,
                                                len(table) - 1)])
                raise CommandRefused(
                    f"the planned path exceeds the {name} limit {bound} {unit}: {x[i]:.6g} "
                    f"{unit} {t[i] - table.t_start:.4g} s into the request, between "
                    f"waypoints {seg - 1} and {seg} of the request (rows counted from 0, "
                    f"-1 = the start)", code="bad-waypoint")

    def _post(self, table: SegmentTable, opts: MoveOptions) -> None:
        ff = self.ff_default if opts.feedforward is None else (opts.feedforward and
                                                                 self.ff is not None)
        self.inbox.append(("ff", ff))
        if len(table):
            self.inbox.append(("segments", self.gen, table))

    def stop(self, axis: str | None) -> dict[str, Any]:
        self._axis_ok(axis)
        with self._lock:
            if self.sm.state is State.MOVING:
                self._planner = None
                self._plan_end = None
                self.inbox.append(("stop",))
            self.sm.stop()
        return self._reply()

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        self._axis_ok(axis)
        with self._lock:
            self._planner = None
            self._plan_end = None
            if self.sm.state in (State.MOVING, State.ENABLED, State.STOPPING):
                self.inbox.append(("quick-stop",))
            self.sm.quick_stop()
        return self._reply()

    def fault_reset(self, axis: str | None) -> dict[str, Any]:
        self._axis_ok(axis)
        with self._lock:
            if self.sm.state is State.FAULT:
                self.inbox.append(("fault-reset",))
            self.sm.fault_reset()
        return self._reply()

    def status(self) -> dict[str, Any]:
        snap = self.sm.snapshot.as_dict()
        out = self.axis.out
        loop = self.loop.snapshot() if self.loop is not None else {}
        loop["exchange"] = "c" if self.link.fast else "python"   # [loop] exchange, as running
        return {**snap,
                "t": self.t_now,
                "drive": {"state": str(self.link.drive_state()), "statusword":
                          self.link.sample.statusword, "enabled": self.drive_enabled},
                "axes": {self.ax_cfg.name: {
                    "position": self.meas, "reference": out.ref.q, "velocity_ref": out.ref.v,
                    "following_error": out.error, "torque": out.tau, "torque_ff": out.tau_ff,
                    "queue_depth": self.axis.depth, "starved": self.starved,
                    "feedforward": bool(self.axis.cdata.ff_enabled), "side": self.ax_cfg.side,
                    "units": {"position": "rad", "torque": "N*m"}}},
                "loop": loop, "counters": dict(self.counters),
                "bus": vars(self.link.cx.stats) if self.link.cx is not None else {}}

    def telemetry(self) -> TelemetryRing | None:
        return self.ring

    @property
    def tick_extras(self) -> TickExtras | None:
        """Per-tick SYNC-out and Python-start samples (with ``record_timing``), else None."""
        return self._extras

    # ================================================================ the loop (loop thread)
    def _fault(self, reason: FaultReason, detail: str) -> None:
        if self.sm.state is not State.FAULT:
            log.error("FAULT %s: %s (tick %d)", reason.value, detail, self._k)
            self.fault_tick = self._k
        self.sm.fault(reason, detail)
        self.drive_enabled = False

    def on_loop_fault(self, axis: int, reason: FaultReason, detail: str) -> None:
        self._fault(reason, detail)

    def _reset_hold(self, t: float, q: float) -> None:
        st = ffi.new("srt_state *", {"q": q})
        lib.srt_queue_reset(ffi.addressof(self.axis.cdata, "queue"), t, st)
        self._pending = None

    def _drain_inbox(self, t: float) -> None:
        inbox = self.inbox
        for _ in range(8):
            if not inbox:
                break
            item = inbox.popleft()
            kind = item[0]
            if kind == "segments":
                if item[1] == self.gen:
                    self._pending = item[2] if self._pending is None else SegmentTable.concat(
                        [self._pending, item[2]])
                    self._pending_gen = item[1]
            elif kind == "ff":
                self.axis.cdata.ff_enabled = 1 if item[1] else 0
            elif kind == "enable":
                self.drive_enabled = False
            elif kind == "disable":
                self.gen += 1
                self._reset_hold(t, self.meas)
            elif kind == "stop":
                self.gen += 1
                self._smooth_stop(t)
            elif kind == "quick-stop":
                self.gen += 1
                self._stop_quick = True
                self._reset_hold(t, self.meas)
            elif kind == "fault-reset":
                self.gen += 1
                self._reset_hold(t, self.meas)
        if self._pending is not None and self._pending_gen == self.gen:
            n = min(len(self._pending), PUSH_PER_TICK, self.axis.free)
            if n:
                q = ffi.addressof(self.axis.cdata, "queue")
                data = self._pending.data
                ptr = ffi.cast("srt_segment *", ffi.from_buffer(data))
                for i in range(n):
                    rc = lib.srt_queue_push(q, ptr + i)
                    if rc < 0:
                        self._fault(FaultReason.INTERNAL, f"srt_queue_push returned {rc}")
                        break
                self.counters["segments_pushed"] += n
                self._pending = SegmentTable(data[n:]) if n < len(data) else None
        elif self._pending is not None:
            self._pending = None

    def _smooth_stop(self, t: float) -> None:
        """Replace what is queued by a jerk-continuous stop from the last reference state."""
        r = self.axis.out.ref
        t_prev = t - self.period
        q, v, a, j = r.q, r.v, r.a, r.j
        lim = self._limits[self.ax_cfg.name]
        self._reset_hold(t_prev, q)
        if abs(v) < 1e-9 and abs(a) < 1e-9:
            return
        # the septic from (v, a) to rest over T with displacement ~ v*T/2 peaks near
        # 2.2*|v|/T in acceleration: stop at half the acceleration limit (gentle on a flexible
        # joint); bringing |a| to 0 needs about 4*|a|/j_max
        T = max(0.05, 4.4 * abs(v) / lim.acceleration_rad_s2,
                4 * abs(a) / lim.jerk_rad_s3 if math.isfinite(lim.jerk_rad_s3) else 0.0)
        T = min(T, 5.0)
        qf = q + v * T / 2 + a * T * T / 10
        qf = min(max(qf, lim.position_min_rad), lim.position_max_rad)
        table = plan_septic([PWaypoint(q, v, a, j, T), PWaypoint(qf, 0.0, 0.0, 0.0)], t0=t_prev)
        q_ptr = ffi.addressof(self.axis.cdata, "queue")
        ptr = ffi.cast("srt_segment *", ffi.from_buffer(table.data))
        rc = lib.srt_queue_push(q_ptr, ptr)
        if rc < 0:
            self._fault(FaultReason.INTERNAL, f"stop: srt_queue_push returned {rc}")

    def cycle(self, k: int, t: float) -> None:
        """One tick of the Python path: inbox, TPDOs, C tick, RPDO1 + SYNC, bookkeeping."""
        if self._extras is not None:
            self._extras.python(self._timing)
        self._k = k
        self.t_now = t
        self._drain_inbox(t)
        link = self.link
        s = link.read(time.monotonic() + self.wait_s)
        if s.fresh:
            self.missing = 0
            self.meas = s.position
            self.feedback_seen = True
        elif self.feedback_seen:  # armed from the first TPDO on (tick 0 has no answer yet)
            # a late TPDO: carry the position forward with the reference velocity, so the PID
            # sees the last error rather than a jump (and no derivative kick when it comes)
            self.meas += self.axis.out.ref.v * self.period
            self.missing += 1
            self._feedback_missing()
        dstate, state = self._link_faults(k)
        tau = 0.0
        out = self.axis.out
        if state in (State.ENABLED, State.MOVING) or (state is State.STOPPING
                                                      and not self._stop_quick):
            if dstate is DriveState.OPERATION_ENABLED:
                if not self.drive_enabled:
                    self._reset_hold(t, self.meas)
                    lib.srt_pid_reset(ffi.addressof(self.axis.cdata, "pid"))
                    self.drive_enabled = True
                rc = self.axis.tick_raw(t, self.meas)
                if rc < 0:
                    self._fault(FaultReason.INTERNAL, f"srt_axis_tick returned {rc}")
                else:
                    tau = out.tau
                    self._guards(out)
                    self._queue_outcome(rc, out, state)
                cw = CW_ENABLE
            else:
                cw = link.controlword_towards(s.statusword, DriveState.OPERATION_ENABLED,
                                              self._cw)
        elif state is State.STOPPING:  # quick stop: the drive ramps down by itself
            cw = CW_QUICK_STOP
            self.drive_enabled = False
            if dstate in (DriveState.SWITCH_ON_DISABLED, DriveState.READY_TO_SWITCH_ON):
                self._stop_quick = False
                self.sm.stopped()
        elif state is State.IDLE:
            self.drive_enabled = False
            cw = link.controlword_towards(s.statusword, DriveState.READY_TO_SWITCH_ON, self._cw)
        else:  # FAULT: zero torque, drive disabled
            self.drive_enabled = False
            cw = CW_SHUTDOWN
        if self.sm.state is State.FAULT:
            tau = 0.0
            cw = CW_SHUTDOWN
        self._cw = cw
        link.command(cw, tau)
        if self._extras is not None:
            self._extras.sync_out(self._timing, time.monotonic_ns())
        self.ring.push(k, t, out.ref.q, self.meas, out.error, tau, out.status)
        if self.recorder is not None:
            self.recorder.push(k, t, out, self.meas, tau, s.link_acc, s.link_q,
                               self.sm.state, s.fresh, self._timing.latency_ns)

    # ---------------------------------------------------------------- C fast path
    def _fast_step(self, loop: Any, prev_start_ns: int, timing: Any) -> int:
        """The loop's wait on the fast path (LoopThread ``wait_step``): sleep to the deadline,
        then read, C tick, RPDO1 and SYNC in ONE C call (servo_rt.daemon.fastpath,
        csrc/canio.c) with the inputs :meth:`_prepare_fast` left; no Python runs between the
        wake-up and the frames."""
        fio = self.link.fastio
        assert fio is not None
        _, run, cw_idle = self._fast_in
        fio.wait_cycle(loop, prev_start_ns, timing, self.axis, run, self.drive_enabled, cw_idle)
        return 0

    def _prepare_fast(self, t_next: float) -> None:
        """The inputs of the next fast tick: the inbox, then run or not and the controlword
        of a state walk from this tick's statusword."""
        self._drain_inbox(t_next)
        link = self.link
        state0 = self.sm.state
        sw = link.sample.statusword
        run = state0 in (State.ENABLED, State.MOVING) or (state0 is State.STOPPING
                                                           and not self._stop_quick)
        if run:
            cw_idle = link.controlword_towards(sw, DriveState.OPERATION_ENABLED, self._cw)
        elif state0 is State.STOPPING:
            cw_idle = CW_QUICK_STOP
        elif state0 is State.IDLE:
            cw_idle = link.controlword_towards(sw, DriveState.READY_TO_SWITCH_ON, self._cw)
        else:
            cw_idle = CW_SHUTDOWN
        self._fast_in = (state0, run, cw_idle)

    def _cycle_fast(self, k: int, t: float) -> None:
        """:meth:`cycle` of the fast path, after :meth:`_fast_step` sent the frames: the same
        decisions, but the inputs of a tick were prepared at the end of the previous one, and
        the guards that zero the torque in the tick they trip run in C (EMCY/heartbeat zero it
        from the next tick). Then the inputs of the next tick."""
        if self._extras is not None:
            self._extras.python(self._timing)
        self._k = k
        self.t_now = t
        link = self.link
        assert link.fastio is not None
        r = link.fastio.ex.res            # what _fast_step's C call did (reused struct)
        state0, run, _ = self._fast_in
        s = link.sample
        self.meas = r.position
        self.missing = r.missing
        if r.fresh:
            self.feedback_seen = True
        elif self.feedback_seen:
            self._feedback_missing()
        dstate, state = self._link_faults(k)
        out = self.axis.out
        tau = out.tau if r.ticked and r.guard == 0 else 0.0   # what went out (N*m)
        if r.ticked:
            if r.engaged_now:
                self._pending = None
                self.drive_enabled = True
            rc = r.tick_rc
            if rc < 0:
                self._fault(FaultReason.INTERNAL, f"srt_axis_tick returned {rc}")
            else:
                self._guards(out)
                if r.guard == lib.SRT_CAN_GUARD_NAN:
                    self._fault(FaultReason.INTERNAL, f"torque {out.tau!r} N*m not finite")
                self._queue_outcome(rc, out, state)
        elif not run and state0 is State.STOPPING:   # quick stop: the drive ramps down
            self.drive_enabled = False
            if state is State.STOPPING and dstate in (DriveState.SWITCH_ON_DISABLED,
                                                       DriveState.READY_TO_SWITCH_ON):
                self._stop_quick = False
                self.sm.stopped()
        elif not run:
            self.drive_enabled = False
        if self.sm.state is State.FAULT:
            self.drive_enabled = False
        self._cw = r.controlword
        self.ring.push(k, t, out.ref.q, self.meas, out.error, tau, out.status)
        if self.recorder is not None:
            self.recorder.push(k, t, out, self.meas, tau, s.link_acc, s.link_q,
                               self.sm.state, s.fresh, self._timing.latency_ns)
        if self._extras is not None:
            self._extras.sync_out(self._timing, r.done_ns)
            self._extras.put("handover", link.fastio.ex.handover_ns)
        self._prepare_fast(t + self.period)

    def _feedback_missing(self) -> None:
        """A tick without a fresh TPDO (``self.missing`` already counts it)."""
        self.counters["feedback_missing"] += 1
        if self.missing >= self.feedback_timeout:
            self._fault(FaultReason.FEEDBACK_LOST, f"no TPDO for {self.missing} ticks")

    def _link_faults(self, k: int) -> tuple[DriveState | None, State]:
        """EMCY and heartbeat (every 8 ticks) and the statusword's fault bit; returns the
        drive's state and the daemon's state after them."""
        link = self.link
        if k % 8 == 0:
            codes = link.new_emcy()
            if codes:
                self._fault(FaultReason.EMCY, f"EMCY {', '.join(codes)} from node "
                                              f"{self.ax_cfg.node_id}")
            if link.heartbeat_lost():
                self._fault(FaultReason.HEARTBEAT_LOST, f"no heartbeat from node "
                                                        f"{self.ax_cfg.node_id} within "
                                                        f"{self.ax_cfg.heartbeat_timeout_s:g} s")
        state = self.sm.state
        if link.drive_fault() and state is not State.FAULT and state is not State.IDLE:
            codes = link.new_emcy()  # the drive says why in its EMCY (sent with the fault)
            why = f"; EMCY {', '.join(codes)}" if codes else ""
            self._fault(FaultReason.DRIVE_FAULT, f"drive statusword "
                                                 f"0x{link.sample.statusword:04X} (fault bit)"
                                                 f"{why}")
            state = State.FAULT
        return link.drive_state(), state

    def _queue_outcome(self, rc: int, out: Any, state: State) -> None:
        """Starved, or the move/stop is over when the queue is empty and holds at rest."""
        self.starved = rc == lib.SRT_STARVED
        if rc == lib.SRT_HOLD and out.depth == 0 and self._pending is None and not self.inbox:
            if state is State.MOVING:
                self.sm.motion_done()
            elif state is State.STOPPING:
                self.sm.stopped()

    def _guards(self, out: Any) -> None:
        lim = self.ax_cfg.limits
        if abs(out.error) > lim.following_error_rad:
            self._fault(FaultReason.FOLLOWING_ERROR, f"|{out.error:.6g}| rad > "
                                                     f"{lim.following_error_rad:g} rad")
        if out.saturated:
            self.saturated += 1
            if self.sat_ticks and self.saturated >= self.sat_ticks:
                self._fault(FaultReason.TORQUE_SATURATED,
                            f"torque saturated at {lim.torque_nm:g} N*m for "
                            f"{self.saturated * self.period:g} s")
        else:
            self.saturated = 0

    # ================================================================ life cycle (main thread)
    def start(self, *, boot_timeout: float = 6.0,
              before_loop: Callable[[], None] | None = None) -> None:
        """Boot the drive, then start the loop thread. ``before_loop`` runs in between: start
        there every thread the daemon needs (the control server). The loop locks the process'
        memory (mlockall, current and future), and a thread started after that holds the GIL
        while the kernel populates its stack (measured here: 2-5 ms for the default 8 MiB),
        which would delay the Python part of the first ticks by as much."""
        lp = self.cfg.loop
        # no deep C-states while the loop runs (as cyclictest does); a warning if not permitted
        self._dma = CpuDmaLatency(0) if lp.rt_priority else None
        scaling = self.link.boot(boot_timeout)
        log.info("drive %d booted: %d counts/rev, gear %g, rated torque %g N*m",
                 self.ax_cfg.node_id, scaling.counts_per_rev, scaling.gear_ratio,
                 scaling.rated_torque)
        if before_loop is not None:
            before_loop()
        fast = self.link.fastio is not None
        if fast:
            self._prepare_fast(0.0)
        if lp.cpu >= 0:
            # the loop thread gets lp.cpu to itself: this thread and those it starts from now
            # on (the loop thread, which then pins itself; the control server) keep off it
            w = keep_off_cpu(lp.cpu)
            if w:
                log.warning("real-time set-up: %s", w)
        self.loop = LoopThread(self._cycle_fast if fast else self.cycle, period_s=lp.period_s,
                               overrun=lp.overrun,
                               rt=RtSettings(lp.rt_priority, lp.cpu, lp.mlockall),
                               switch_interval_s=lp.switch_interval_s, disable_gc=lp.disable_gc,
                               overrun_fault_after=lp.overrun_fault_after,
                               on_fault=self.on_loop_fault, record=self.record_timing,
                               wait_step=self._fast_step if fast else None)
        self._timing = self.loop.rtloop.timing  # this tick's wake-up latency, for the recording
        if self.record_timing:
            self._extras = TickExtras(self.record_timing, self.loop.rtloop.cdata)
        self.loop.start()
        self.loop.started_loop.wait(5.0)
        for w in self.loop.warnings:
            log.warning("real-time set-up: %s", w)

    def request_shutdown(self, *_: object) -> None:
        self._shutdown.set()

    def wait(self, notifier: SdNotifier | None = None) -> None:
        """Block until SIGTERM/SIGINT (or request_shutdown), petting the watchdog."""
        wd = LoopWatchdog(notifier, lambda: self.loop.ticks if self.loop else 0) \
            if notifier is not None and notifier.enabled else None
        while not self._shutdown.wait(0.1):
            if wd is not None:
                wd.check()
            if self.loop is not None and not self.loop.is_alive():
                log.error("the loop thread ended: %s", self.loop.error)
                break

    def shutdown(self, timeout: float = 10.0) -> None:
        """Controlled stop: a smooth stop if moving, then the drive disabled, then flush."""
        if self.loop is not None and self.loop.is_alive():
            if self.sm.state is State.MOVING:
                log.info("shutdown: stopping the move")
                self.stop(None)
            deadline = time.monotonic() + timeout
            while self.sm.state in (State.MOVING, State.STOPPING) and time.monotonic() < deadline:
                time.sleep(0.005)
            # let the arm settle on the held reference before the torque goes off
            settle_end = time.monotonic() + 1.0
            q_prev = self.meas
            while self.sm.state is State.ENABLED and time.monotonic() < settle_end:
                time.sleep(0.01)
                moved = abs(self.meas - q_prev)
                q_prev = self.meas
                if moved < 1e-3 and abs(self.axis.out.error) < 1e-3:
                    break
            if self.sm.state is not State.FAULT:
                self.disable(None)
            t_end = time.monotonic() + 0.2
            while self.link.drive_state() is DriveState.OPERATION_ENABLED and \
                    time.monotonic() < t_end:
                time.sleep(0.005)
            self.loop.stop()
            self.loop.join(5.0)
        self.link.close()
        if self._dma is not None:
            self._dma.close()
        if self.recorder is not None:
            path = self.recorder.save()
            log.info("telemetry written to %s", path)


def install_signal_handlers(daemon: Daemon) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, daemon.request_shutdown)
