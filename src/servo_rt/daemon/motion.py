"""The motion-control API of the daemon: what the control socket's requests do.

:class:`MotionControl` implements the control server's Controller interface
(:mod:`servo_rt.daemon.controller`) for a robot of one or more joints. It runs in the control
thread: it checks a request against the state machine and each joint's limits, plans it (the
online planner per joint, one or two waypoints of lookahead), pushes the segments into each
joint's lock-free queue (this thread is the queues' only producer) and posts commands to the
C servo thread (:mod:`servo_rt.daemon.servo`). It never waits inside the servo period and
never touches the bus. A request that fails (bad waypoints, a planned path beyond a joint's
limits, a full queue) is refused whole: no joint's planner or queue changes.

A joint-space move (``joints``) plans every joint named with the same start time and the
same durations, so they all start on the same tick and arrive on the same tick; the others
hold. enable, disable, stop, quick-stop and fault-reset are for the whole robot; a stop
brings every joint to rest over the same time.

The events that end a move or a stop, and faults, come from the servo thread's status block
through the supervisor (:mod:`servo_rt.daemon.runtime`), which applies them to the same
:class:`~servo_rt.daemon.state.StateMachine` under the same lock.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import math
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from servo_rt.core import Axis, FeedForward
from servo_rt.daemon.config import AxisSection, DaemonConfig
from servo_rt.daemon.protocol import Limits, Waypoint
from servo_rt.daemon.state import CommandRefused, State, StateMachine
from servo_rt.errors import InputError
from servo_rt.planner import OnlinePlanner, SegmentTable, trapezoid_from_times
from servo_rt.planner import Waypoint as PWaypoint

if TYPE_CHECKING:
    from servo_rt.daemon.servo import ServoThread

log = logging.getLogger("servo_rt.daemon")

LEAD_S = 0.02               # a new move starts this long after the request (s)
CHECK_BLOCK = 4096          # path samples per numpy call when a request is checked


@dataclass(frozen=True)
class MoveOptions:
    """Per-move options of the protocol's ``move``/``append`` (docs/control-protocol.md)."""

    profile: str = "septic"          # "septic" (jerk-continuous) or "trapezoid"
    feedforward: bool | None = None  # None: as configured
    accel: float | None = None       # rad/s^2, trapezoid only (default: the axis limit)
    ramp: float | None = None        # s, trapezoid only: acceleration time, every joint the same
    time_scale: bool = False         # stretch the request's durations to fit every joint's limits
    more: bool = False               # more waypoints will be appended to this stream


def feedforward_of(ax: AxisSection) -> FeedForward | None:
    f = ax.feedforward
    if f.model == "physical":
        return FeedForward.from_physical(f.J1, f.J2, f.b1, f.b2, f.k)
    if f.model == "gains":
        return FeedForward.from_gains(f.a4, f.a3, f.a2, f.a1, f.k)
    return None


@dataclass
class Joint:
    """One axis of the robot as the control thread plans it."""

    cfg: AxisSection
    axis: Axis
    limits: Limits
    ff: FeedForward | None
    ff_default: bool
    index: int = 0                                      # in the servo thread
    planner: OnlinePlanner | None = None
    plan_end: tuple[float, tuple[float, float, float, float]] | None = None
    ff_on: bool | None = None

    @property
    def name(self) -> str:
        return self.cfg.name


def joint_of(cfg: AxisSection, period: float) -> Joint:
    ff = feedforward_of(cfg)
    ff_default = bool(cfg.feedforward.enabled and ff is not None)
    axis = Axis(cfg.pid_params(period), ff, ff_enabled=ff_default,
                ref_mode="motor" if cfg.feedforward.reference == "motor" else "load",
                friction=cfg.friction_ff())
    lim = cfg.limits
    return Joint(cfg, axis, Limits(lim.position_min_rad, lim.position_max_rad,
                                   lim.velocity_rad_s, lim.acceleration_rad_s2,
                                   lim.jerk_rad_s3), ff, ff_default)


@dataclass
class _Planned:
    joint: Joint
    table: SegmentTable
    planner: OnlinePlanner | None
    plan_end: tuple[float, tuple[float, float, float, float]]


class MotionControl:
    """The robot's requests (the Controller interface); see the module docstring."""

    def __init__(self, cfg: DaemonConfig, joints: Sequence[Joint], sm: StateMachine,
                 lock: threading.RLock) -> None:
        self.cfg = cfg
        self.joints = list(joints)
        self.by_name = {j.name: j for j in self.joints}
        self.sm = sm
        self.lock = lock                           # shared with the supervisor's events
        self.period = cfg.loop.period_s
        self._limits = {j.name: j.limits for j in self.joints}
        self.servo: ServoThread | None = None      # set by the supervisor before the start
        self.counters = {"segments_pushed": 0, "refused": 0, "late_plans": 0}
        # what the supervisor needs to tell events from stale status copies
        self.push_cycles = 0                       # status.cycles right after the last push
        self.min_gen = 0                           # status must have applied this command

    # ---- the servo thread --------------------------------------------------------------------
    def _now(self) -> float:
        assert self.servo is not None
        return float(self.servo.status().t)

    def _cycles(self) -> int:
        assert self.servo is not None
        return int(self.servo.status().cycles)

    def _post(self, kind: str, axis: int = -1, arg_i: int = 0, arg: float = 0.0, *,
              sync: bool = True) -> int:
        """Post a command (axis -1: all); with ``sync`` the supervisor ignores status copies
        published before the servo thread applied it."""
        assert self.servo is not None
        gen = self.servo.post(kind, axis, arg_i, arg)
        if sync:
            self.min_gen = gen
        return gen

    def _wait_applied(self, gen: int, timeout: float = 1.0) -> None:
        """Until the servo thread applied command ``gen`` (a few periods)."""
        assert self.servo is not None
        end = time.monotonic() + timeout
        while int(self.servo.status().cmd_gen) < gen:
            if time.monotonic() > end or not self.servo.running:
                raise CommandRefused("the servo thread did not take the command within "
                                     f"{timeout:g} s", code="state")
            time.sleep(self.period)

    # ---- Controller --------------------------------------------------------------------------
    def limits(self) -> Mapping[str, Limits]:
        return self._limits

    def axis_ok(self, axis: str | None) -> None:
        if axis is not None and axis not in self.by_name:
            raise CommandRefused(f"no axis {axis!r} (axes: {', '.join(self.by_name)})",
                                 code="unknown-axis")

    def reply(self) -> dict[str, Any]:
        return {"state": self.sm.state.value,
                "queue_depth": max(j.axis.depth for j in self.joints)}

    def _forget_plans(self) -> None:
        for j in self.joints:
            j.planner = None
            j.plan_end = None

    def enable(self, axis: str | None, timeout: float = 2.0) -> dict[str, Any]:
        """The whole robot (every drive to Operation enabled)."""
        self.axis_ok(axis)
        assert self.servo is not None
        with self.lock:
            if self.sm.state is State.FAULT:
                self.sm.enable()  # raises: send fault-reset first
            if self.sm.state is State.IDLE:
                self._post("enable")
                self.sm.enable()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.sm.state is State.FAULT:
                raise CommandRefused(f"enable: the drive faulted: {self.sm.snapshot.detail}",
                                     code="state")
            st = self.servo.status()
            if int(st.cmd_gen) >= self.min_gen and all(st.ax[j.index].engaged
                                                        for j in self.joints):
                return self.reply()
            time.sleep(0.002)
        from servo_rt.cia402.statemachine import state_from_statusword

        st = self.servo.status()
        late = [f"{j.name}: {state_from_statusword(st.ax[j.index].statusword)}"
                for j in self.joints if not st.ax[j.index].engaged]
        raise CommandRefused(f"enable: not every drive reached Operation Enabled within "
                             f"{timeout:g} s ({'; '.join(late)})", code="state")

    def disable(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            self.sm.disable()
            self._forget_plans()
            self._post("disable")
        return self.reply()

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None,
             joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        plan = self._request(axis, waypoints, joints)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self.lock:
            if self.sm.state is not State.ENABLED:
                self.sm.move()  # raises with the reason
            now = self._now()
            subset = [self.by_name[n] for n in plan]
            t0 = max([now + LEAD_S] + [j.axis.queue_end[0] for j in subset])
            scale = self._time_scale(subset, t0, plan, opts) if opts.time_scale else 1.0
            if scale != 1.0:
                plan = {n: scaled_waypoints(w, scale) for n, w in plan.items()}
                if opts.accel is not None:
                    opts = dataclasses.replace(opts, accel=opts.accel / scale**2)
                if opts.ramp is not None:
                    opts = dataclasses.replace(opts, ramp=opts.ramp * scale)
            planned = self.plan(plan, t0, opts)
            t0 += self._commit(planned, opts, t0)
            self.sm.move()
            t_end = max(p.plan_end[0] for p in planned)
            extra = {"time_scale": scale} if opts.time_scale else {}
            return {**self.reply(), "t_start": t0, "t_end": t_end,
                    "segments": sum(len(p.table) for p in planned),
                    "joints": [j.name for j in subset], **extra}

    def plan(self, plan: Mapping[str, Sequence[Waypoint]], t0: float, opts: MoveOptions
             ) -> list[_Planned]:
        """Each named joint's move from rest where its queue ends, all from ``t0`` with the
        same durations: planned and checked against the joint's limits, nothing committed
        (CommandRefused naming the joint if one does not fit)."""
        return [self._plan(j, None, (j.axis.queue_end[1], 0.0, 0.0, 0.0), t0, plan[j.name],
                           opts) for j in (self.by_name[n] for n in plan)]

    def _time_scale(self, subset: Sequence[Joint], t0: float,
                    plan: Mapping[str, Sequence[Waypoint]], opts: MoveOptions) -> float:
        """The factor (>= 1) by which every duration of the request is stretched so that no
        joint exceeds its velocity, acceleration or jerk limit: a path planned from rest with
        durations s*T and waypoint derivatives scaled by s^-n is the same path at 1/s the
        speed, so its peaks scale by s^-1, s^-2, s^-3. Position limits are not a matter of
        time: a path outside them is refused as it is."""
        scale = 1.0
        for j in subset:
            p = self._plan(j, None, (j.axis.queue_end[1], 0.0, 0.0, 0.0), t0, plan[j.name],
                           opts, check=False)
            if not len(p.table):
                continue
            t = np.linspace(p.table.t_start, p.table.t_end, 40 * len(p.table) + 1)
            peak = np.max(np.abs(p.table.evaluate(t, order=3)[:, 1:4]), axis=0)
            lim = j.limits
            scale = max(scale, float(peak[0]) / lim.velocity_rad_s,
                        math.sqrt(float(peak[1]) / lim.acceleration_rad_s2),
                        (float(peak[2]) / lim.jerk_rad_s3) ** (1.0 / 3.0))
        # the sampled peaks can miss the true ones by a hair: a little headroom
        return scale * 1.001 if scale > 1.0 else 1.0

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None,
               joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        plan = self._request(axis, waypoints, joints)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self.lock:
            if self.sm.state not in (State.ENABLED, State.MOVING):
                self.sm.append()  # raises with the reason
            now = self._now()
            subset = [self.by_name[n] for n in plan]
            ahead = [j.plan_end is not None and j.plan_end[0] >= now + LEAD_S * 0.5
                     for j in subset]
            start: float | None = None      # a move from rest: re-timed if planned late
            if all(ahead):
                ends = {j.plan_end[0] for j in subset if j.plan_end is not None}
                if len(ends) > 1:
                    raise CommandRefused("append: the joints named are at different points of "
                                         "their streams; append to the joints a stream "
                                         "started together", code="state")
                t0 = ends.pop()
                planned = [self._plan(j, j.planner, j.plan_end[1], t0, plan[j.name], opts)
                           for j in subset if j.plan_end is not None]
            else:
                # nothing planned ahead (idle, or the queue ran dry): start from where they hold
                t0 = max([now + LEAD_S] + [j.axis.queue_end[0] for j in subset])
                planned = [self._plan(j, None, (j.axis.queue_end[1], 0.0, 0.0, 0.0), t0,
                                      plan[j.name], opts) for j in subset]
                start = t0
            self._commit(planned, opts, start)
            self.sm.append()
            return {**self.reply(), "segments": sum(len(p.table) for p in planned),
                    "pending_waypoints": max((p.planner.pending for p in planned
                                              if p.planner is not None), default=0)}

    def _request(self, axis: str | None, waypoints: Sequence[Waypoint],
                 joints: Mapping[str, Sequence[Waypoint]] | None
                 ) -> dict[str, Sequence[Waypoint]]:
        """joint -> waypoints of a request: a joint-space one, or one axis' (named, or the
        only one)."""
        if joints:
            for n in joints:
                self.axis_ok(n)
            return dict(joints)
        self.axis_ok(axis)
        if axis is None:
            if len(self.joints) != 1:
                raise CommandRefused(f"name the axis, or give joints (axes: "
                                     f"{', '.join(self.by_name)})", code="bad-request")
            axis = self.joints[0].name
        return {axis: waypoints}

    def _commit(self, planned: Sequence[_Planned], opts: MoveOptions,
                t0: float | None = None) -> float:
        """Every joint's plan fits: the feed-forward switch, the segments, the planner states.
        ``t0``: the start of a move from rest; returns the s by which it was put off."""
        for p in planned:
            j = p.joint
            ff = j.ff_default if opts.feedforward is None else (opts.feedforward and
                                                                  j.ff is not None)
            if ff != j.ff_on:
                self._wait_applied(self._post("feedforward", j.index, 1 if ff else 0,
                                              sync=False))
                j.ff_on = ff
        delay = self._retime(planned, t0) if t0 is not None else 0.0
        for p in planned:
            if len(p.table):
                p.joint.axis.push(p.table)
                self.counters["segments_pushed"] += len(p.table)
            p.joint.planner = p.planner
            p.joint.plan_end = p.plan_end
        self.push_cycles = self._cycles()
        return delay

    def _retime(self, planned: Sequence[_Planned], t0: float) -> float:
        """A move from rest planned for ``t0`` that is no longer ahead of the servo thread by
        the time its segments are in the queues (planning took longer than LEAD_S: a slow or
        loaded machine, many joints) starts later instead, every joint by the same shift, a
        whole number of periods: pushed as planned, the reference of a joint pushed late
        would jump to where the path is at the servo thread's time. The pushes' own time
        counts: each segment is one C call that lets other Python threads take the GIL for
        up to a switch interval (5 ms by default: a CI run's sixth joint came a tick late)."""
        now = self._now()
        pushing = sys.getswitchinterval() * (sum(len(p.table) for p in planned) + len(planned))
        if t0 >= now + LEAD_S * 0.5 + pushing:
            return 0.0
        dt = math.ceil((now + LEAD_S + pushing - t0) / self.period - 1e-9) * self.period
        for p in planned:
            p.table = p.table.shifted(dt)
            p.plan_end = (p.plan_end[0] + dt, p.plan_end[1])
            if p.planner is not None:
                p.planner.shift(dt)
        self.counters["late_plans"] += 1
        log.info("move planned late: started %.3f s after the request's start time", dt)
        return dt

    def stop(self, axis: str | None) -> dict[str, Any]:
        """Every joint to rest along its path over the same time (the longest any joint's
        budget asks for)."""
        self.axis_ok(axis)
        with self.lock:
            if self.sm.state is State.MOVING:
                self._forget_plans()
                self._post("stop", arg=self._common_stop_time())
            self.sm.stop()
        return self.reply()

    def _common_stop_time(self) -> float:
        """The stop time of the slowest joint from the current references (the servo thread
        plans each joint's stop over at least this long: srt_servo_plan_stop)."""
        assert self.servo is not None
        st = self.servo.status()
        T = 0.0
        for j in self.joints:
            r = st.ax[j.index].ref
            lim = j.limits
            t = max(0.05, 4.4 * abs(r.v) / lim.acceleration_rad_s2,
                    4 * abs(r.a) / lim.jerk_rad_s3 if math.isfinite(lim.jerk_rad_s3) else 0.0)
            T = max(T, min(t, 5.0))
        return T

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            self._forget_plans()
            if self.sm.state in (State.MOVING, State.ENABLED, State.STOPPING):
                self._post("quick-stop")
            self.sm.quick_stop()
        return self.reply()

    def fault_reset(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            if self.sm.state is State.FAULT:
                self._post("fault-reset")
            self.sm.fault_reset()
        return self.reply()

    # ---- planning (all or nothing) -----------------------------------------------------------
    def _plan(self, j: Joint, planner: OnlinePlanner | None,
              start: tuple[float, float, float, float], t0: float, wps: Sequence[Waypoint],
              opts: MoveOptions, check: bool = True) -> _Planned:
        """Plan ``wps`` of joint ``j`` (all or nothing); changes nothing of the joint.
        ``check``: the path against the joint's limits (off only to measure its peaks)."""
        where = f"{j.name}: " if len(self.joints) > 1 else ""
        try:
            if opts.profile == "trapezoid":
                return self._plan_trapezoid(j, start, t0, wps, opts, check)
            return self._plan_septic(j, planner, start, t0, wps, opts, check)
        except CommandRefused as exc:
            if not where:
                raise
            raise CommandRefused(f"{where}{exc}", code=exc.code) from None

    def _plan_septic(self, j: Joint, planner: OnlinePlanner | None,
                     start: tuple[float, float, float, float], t0: float,
                     wps: Sequence[Waypoint], opts: MoveOptions, check: bool = True
                     ) -> _Planned:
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
        if check:
            self._check_path(table, wps, j.limits)
        if len(table) > j.axis.free:
            raise CommandRefused(f"queue full: {len(table)} segments do not fit "
                                 f"({j.axis.free} free)", code="busy")
        return _Planned(j, table, trial if opts.more else None, (trial.t_end, trial.state))

    def _plan_trapezoid(self, j: Joint, start: tuple[float, float, float, float], t0: float,
                        wps: Sequence[Waypoint], opts: MoveOptions, check: bool = True
                        ) -> _Planned:
        if len(wps) != 1:
            raise CommandRefused("trapezoid: give exactly one waypoint (target q, T = move "
                                 "time)", code="bad-waypoint")
        if any(abs(x) > 0 for x in start[1:]):
            raise CommandRefused("trapezoid: starts only from rest", code="state")
        d = wps[0].q - start[0]
        T = wps[0].T
        if d == 0:
            raise CommandRefused("trapezoid: already at the target", code="bad-waypoint")
        if opts.ramp is not None:
            t_acc = opts.ramp
            if t_acc > T / 2:
                raise CommandRefused(f"trapezoid: ramp {t_acc:g} s is longer than half the "
                                     f"move ({T:g} s)", code="bad-waypoint")
            a = abs(d) / (t_acc * (T - t_acc))
        else:
            a = opts.accel if opts.accel is not None else j.limits.acceleration_rad_s2
            disc = T * T - 4 * abs(d) / a
            if not (math.isfinite(a) and a > 0) or disc < 0:
                raise CommandRefused(f"trapezoid: {abs(d):g} rad in {T:g} s needs an "
                                     f"acceleration >= {4 * abs(d) / T**2:g} rad/s^2, got "
                                     f"{a:g}", code="bad-waypoint")
            t_acc = (T - math.sqrt(disc)) / 2
        table = trapezoid_from_times(start[0], math.copysign(a, d), t_acc, T - 2 * t_acc, t_acc,
                                     t0)
        if check:
            self._check_path(table, wps, j.limits)
        return _Planned(j, table, None, (table.t_end, (wps[0].q, 0.0, 0.0, 0.0)))

    def _check_path(self, table: SegmentTable, wps: Sequence[Waypoint], lim: Limits) -> None:
        """The planned path itself must respect the limits (not only its waypoints); checked in
        blocks so that no single numpy call holds the GIL for long (the control socket's other
        clients wait for it)."""
        if not len(table):
            return
        t_all = np.linspace(table.t_start, table.t_end, 40 * len(table) + 1)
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


def scaled_waypoints(wps: Sequence[Waypoint], scale: float) -> list[Waypoint]:
    """The waypoints of the same path at 1/scale the speed: durations times ``scale``, the
    given v, a, j divided by scale, scale^2, scale^3 (singular values stay singular)."""
    def div(x: float | None, n: int) -> float | None:
        return None if x is None else x / scale**n

    return [dataclasses.replace(w, v=div(w.v, 1), a=div(w.a, 2), j=div(w.j, 3), T=w.T * scale)
            for w in wps]


__all__ = ["CHECK_BLOCK", "LEAD_S", "Joint", "MotionControl", "MoveOptions", "feedforward_of",
           "joint_of", "scaled_waypoints"]
