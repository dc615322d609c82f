"""The motion-control API of the daemon: what the control socket's requests do.

:class:`MotionControl` implements the control server's Controller interface
(:mod:`servo_rt.daemon.controller`). It runs in the control thread: it checks a request
against the state machine and the limits, plans it (the online planner, one or two waypoints
of lookahead), pushes the segments into the axis' lock-free queue (this thread is the queue's
only producer) and posts commands to the C servo thread (:mod:`servo_rt.daemon.servo`). It
never waits inside the servo period and never touches the bus. A request that fails (bad
waypoints, a planned path beyond the limits, a full queue) is refused whole: the planner is
restored and nothing reaches the servo thread.

The events that end a move or a stop, and faults, come from the servo thread's status block
through the supervisor (:mod:`servo_rt.daemon.runtime`), which applies them to the same
:class:`~servo_rt.daemon.state.StateMachine` under the same lock.
"""
from __future__ import annotations

import copy
import math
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

LEAD_S = 0.02               # a new move starts this long after the request (s)
CHECK_BLOCK = 4096          # path samples per numpy call when a request is checked


@dataclass(frozen=True)
class MoveOptions:
    """Per-move options of the protocol's ``move``/``append`` (docs/control-protocol.md)."""

    profile: str = "septic"          # "septic" (jerk-continuous) or "trapezoid"
    feedforward: bool | None = None  # None: as configured
    accel: float | None = None       # rad/s^2, trapezoid only (default: the axis limit)
    more: bool = False               # more waypoints will be appended to this stream


def feedforward_of(ax: AxisSection) -> FeedForward | None:
    f = ax.feedforward
    if f.model == "physical":
        return FeedForward.from_physical(f.J1, f.J2, f.b1, f.b2, f.k)
    if f.model == "gains":
        return FeedForward.from_gains(f.a4, f.a3, f.a2, f.a1, f.k)
    return None


class MotionControl:
    """One axis' requests (the Controller interface); see the module docstring."""

    def __init__(self, cfg: DaemonConfig, ax: AxisSection, axis: Axis, sm: StateMachine,
                 lock: threading.RLock) -> None:
        self.cfg = cfg
        self.ax_cfg = ax
        self.axis = axis
        self.sm = sm
        self.lock = lock                           # shared with the supervisor's events
        self.period = cfg.loop.period_s
        self.ff = feedforward_of(ax)
        self.ff_default = bool(ax.feedforward.enabled and self.ff is not None)
        lim = ax.limits
        self._limits = {ax.name: Limits(lim.position_min_rad, lim.position_max_rad,
                                        lim.velocity_rad_s, lim.acceleration_rad_s2,
                                        lim.jerk_rad_s3)}
        self.servo: ServoThread | None = None      # set by the supervisor before the start
        self.index = 0                             # the axis' index in the servo thread
        self._planner: OnlinePlanner | None = None
        self._plan_end: tuple[float, tuple[float, float, float, float]] | None = None
        self._ff_on: bool | None = None
        self.counters = {"segments_pushed": 0, "refused": 0}
        # what the supervisor needs to tell events from stale status copies
        self.push_cycles = 0                       # status.cycles right after the last push
        self.min_gen = 0                           # status must have applied this command

    # ---- status the supervisor keeps (read here) -------------------------------------------
    def _now(self) -> float:
        assert self.servo is not None
        return float(self.servo.status().t)

    def _cycles(self) -> int:
        assert self.servo is not None
        return int(self.servo.status().cycles)

    def _post(self, kind: str, arg_i: int = 0, *, sync: bool = True) -> int:
        """Post a command for this axis; with ``sync`` the supervisor ignores status copies
        published before the servo thread applied it."""
        assert self.servo is not None
        gen = self.servo.post(kind, self.index, arg_i)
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
        if axis is not None and axis != self.ax_cfg.name:
            raise CommandRefused(f"no axis {axis!r}", code="unknown-axis")

    def reply(self) -> dict[str, Any]:
        return {"state": self.sm.state.value, "queue_depth": self.axis.depth}

    def enable(self, axis: str | None, timeout: float = 2.0) -> dict[str, Any]:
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
            a = self.servo.axis_status(self.index)
            if self.sm.state is State.FAULT:
                raise CommandRefused(f"enable: the drive faulted: {self.sm.snapshot.detail}",
                                     code="state")
            if a.engaged and int(self.servo.status().cmd_gen) >= self.min_gen:
                return self.reply()
            time.sleep(0.002)
        from servo_rt.cia402.statemachine import state_from_statusword

        sw = self.servo.axis_status(self.index).statusword
        raise CommandRefused(f"enable: the drive did not reach Operation Enabled within "
                             f"{timeout:g} s (drive state: {state_from_statusword(sw)})",
                             code="state")

    def disable(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            self.sm.disable()
            self._planner = None
            self._plan_end = None
            self._post("disable")
        return self.reply()

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self.axis_ok(axis)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self.lock:
            if self.sm.state is not State.ENABLED:
                self.sm.move()  # raises with the reason
            t_end, q0 = self.axis.queue_end
            t0 = max(self._now() + LEAD_S, t_end)
            table = self._plan(None, (q0, 0.0, 0.0, 0.0), t0, waypoints, opts)
            self._push(table, opts)
            self.sm.move()
            return {**self.reply(), "t_start": t0, "t_end": self._plan_end[0] if self._plan_end
                    else t0, "segments": len(table)}

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self.axis_ok(axis)
        opts = MoveOptions(**options) if options else MoveOptions()
        with self.lock:
            if self.sm.state not in (State.ENABLED, State.MOVING):
                self.sm.append()  # raises with the reason
            planner = self._planner
            now = self._now()
            if self._plan_end is None or self._plan_end[0] < now + LEAD_S * 0.5:
                # nothing planned ahead (idle, or the queue ran dry): start from where it holds
                planner = None
                t_end, q0 = self.axis.queue_end
                t0 = max(now + LEAD_S, t_end)
                start = (q0, 0.0, 0.0, 0.0)
            else:
                t0, start = self._plan_end
            table = self._plan(planner, start, t0, waypoints, opts)
            self._push(table, opts)
            self.sm.append()
            return {**self.reply(), "segments": len(table),
                    "pending_waypoints": self._planner.pending if self._planner else 0}

    def _push(self, table: SegmentTable, opts: MoveOptions) -> None:
        """Into the C queue (this thread is its producer), after the feed-forward switch."""
        ff = self.ff_default if opts.feedforward is None else (opts.feedforward and
                                                                 self.ff is not None)
        if ff != self._ff_on:
            gen = self._post("feedforward", 1 if ff else 0, sync=False)
            self._wait_applied(gen)
            self._ff_on = ff
        if len(table):
            self.axis.push(table)
            self.counters["segments_pushed"] += len(table)
        self.push_cycles = self._cycles()

    def stop(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            if self.sm.state is State.MOVING:
                self._planner = None
                self._plan_end = None
                self._post("stop")
            self.sm.stop()
        return self.reply()

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        self.axis_ok(axis)
        with self.lock:
            self._planner = None
            self._plan_end = None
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
        """The planned path itself must respect the limits (not only its waypoints); checked in
        blocks so that no single numpy call holds the GIL for long (the control socket's other
        clients wait for it)."""
        if not len(table):
            return
        lim = self._limits[self.ax_cfg.name]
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


__all__ = ["CHECK_BLOCK", "LEAD_S", "MotionControl", "MoveOptions", "feedforward_of"]
