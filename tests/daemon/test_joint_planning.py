"""Joint-space planning (daemon/motion.py): every joint of a request is the online planner's
own plan of that joint's waypoints, on the same knot times, and meets its boundary conditions.

Random joint-space streams (hypothesis): 2-4 joints, 2-7 waypoints with shared unequal
durations, each joint singular (q only) or regular (q, v, a, j) at each waypoint on its own.
Checked against two references:

* the single-joint planner (``OnlinePlanner``) run on each joint alone: identical segments;
* the boundary conditions themselves, evaluated from the segments: at every knot the
  waypoint's q (and v, a, j where given), q, v, a and jerk continuous across every segment
  boundary (septic, 6+5 and 5+3 alike), rest at both ends, every joint's knots at the same
  times.
"""
from __future__ import annotations

import math
import sys
import threading

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.motion import MotionControl, MoveOptions, joint_of
from servo_rt.daemon.protocol import Waypoint
from servo_rt.daemon.state import StateMachine
from servo_rt.planner import OnlinePlanner, SegmentTable
from servo_rt.planner import Waypoint as PWaypoint

CFG = load_config(str(example_config_path()))


def _motion(n: int) -> MotionControl:
    from dataclasses import replace

    axes = tuple(replace(CFG.axes[0], name=f"j{i + 1}", node_id=i + 1) for i in range(n))
    joints = [joint_of(a, CFG.loop.period_s) for a in axes]
    for i, j in enumerate(joints):
        j.index = i
    return MotionControl(replace(CFG, axes=axes), joints, StateMachine(), threading.RLock())


@st.composite
def streams(draw: st.DrawFn) -> tuple[list[float], dict[str, list[Waypoint]]]:
    n_j = draw(st.integers(2, 4))
    n_w = draw(st.integers(2, 7))
    Ts = [draw(st.floats(0.05, 0.6)) for _ in range(n_w)]
    out: dict[str, list[Waypoint]] = {}
    for k in range(n_j):
        wps = []
        for i in range(n_w):
            q = draw(st.floats(-20.0, 20.0))
            if draw(st.booleans()) or i == n_w - 1:
                wps.append(Waypoint(q, Ts[i]))                                   # singular
            else:
                wps.append(Waypoint(q, Ts[i], draw(st.floats(-20, 20)), draw(st.floats(-200, 200)),
                                    draw(st.floats(-2000, 2000))))
        out[f"j{k + 1}"] = wps
    return Ts, out


def _alone(wps: list[Waypoint], t0: float) -> SegmentTable:
    p = OnlinePlanner(PWaypoint(0.0, 0.0, 0.0, 0.0, T=None), t0, source="stream waypoint")
    parts = [p.push(PWaypoint(w.q, w.v, w.a, w.j, None), after=w.T) for w in wps]
    return SegmentTable.concat([*parts, p.finish()])


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams())
def test_every_joint_is_its_own_plan_on_the_same_knots(stream) -> None:
    Ts, plan = stream
    mc = _motion(len(plan))
    t0 = 1.25
    opts = MoveOptions()
    try:
        planned = mc.plan(plan, t0, opts)
    except Exception as exc:   # noqa: BLE001 - a path beyond the example's limits is refused
        assert "limit" in str(exc), exc
        return
    knots = t0 + np.concatenate([[0.0], np.cumsum(Ts)])
    for p in planned:
        wps = plan[p.joint.name]
        tab = p.table
        # reference 1: the single-joint planner on this joint alone
        ref = _alone(wps, t0)
        assert np.array_equal(tab.data, ref.data)
        # reference 2: the boundary conditions, from the segments
        assert tab.t_start == t0 and abs(tab.t_end - knots[-1]) < 1e-9
        bounds = np.concatenate([tab.t0, [tab.t_end]])
        for t in knots:
            assert np.min(np.abs(bounds - t)) < 1e-9          # a knot is a segment boundary
        for k in range(len(tab) - 1):
            end = tab.data[k]["t0"] + tab.data[k]["T"]
            left = SegmentTable(tab.data[k:k + 1]).evaluate(np.array([end]), order=3)[0]
            right = SegmentTable(tab.data[k + 1:k + 2]).evaluate(np.array([end]), order=3)[0]
            scale = np.array([1.0, 10.0, 100.0, 1000.0]) + np.abs(left)
            assert np.all(np.abs(left - right) <= 1e-7 * scale), (k, left, right)
        at = tab.evaluate(knots, order=3)
        assert np.allclose(at[0], 0.0, atol=1e-12)                      # from rest at 0
        for i, w in enumerate(wps):
            got = at[i + 1]
            assert abs(got[0] - w.q) <= 1e-7 * (1 + abs(w.q))
            if w.v is not None:
                want = np.array([w.v, w.a, w.j])
                assert np.all(np.abs(got[1:] - want) <= 1e-6 * (1 + np.abs(want))), (i, got)
        assert np.allclose(at[-1][1:], 0.0, atol=1e-6 * (1 + abs(wps[-1].q)))  # at rest


class _Clock:
    """The servo thread as MotionControl sees it: its time, cycles and applied commands."""

    def __init__(self, t: float) -> None:
        self.t, self.cycles, self.cmd_gen, self.running = t, 0, 0, True

    def status(self) -> _Clock:
        return self

    def post(self, kind: str, axis: int, arg_i: int, arg: float) -> int:
        self.cmd_gen += 1
        return self.cmd_gen


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 5.0), st.floats(0.2, 2.0))
def test_a_move_planned_late_starts_later_not_midway(planning_s: float, T: float) -> None:
    """Planning that outlasts the lead time (a slow machine, many joints) puts the whole move
    off, every joint by the same shift, instead of pushing segments that began in the past
    (the servo thread would jump to where the path is at its time: a following-error FAULT
    over CAN in an emulated VM, a violent step on a real arm)."""
    from servo_rt.daemon.motion import LEAD_S

    mc = _motion(3)
    clock = _Clock(10.0)
    mc.servo = clock  # type: ignore[assignment]
    mc.sm.enable()
    slow_plan = mc.plan

    def plan(*args, **kwargs):  # the planning takes planning_s of the servo thread's time
        out = slow_plan(*args, **kwargs)
        clock.t += planning_s
        return out

    mc.plan = plan  # type: ignore[method-assign]
    joints = {f"j{i + 1}": [Waypoint(1.0 + i, T)] for i in range(3)}
    reply = mc.move(None, [], joints=joints)
    # the pushes may wait for the GIL a switch interval per C call (one per segment, joint)
    pushing = sys.getswitchinterval() * (sum(j.axis.depth for j in mc.joints) + 3)
    late = planning_s > LEAD_S * 0.5 - pushing
    if late:        # the next tick of the servo thread's grid after the lead and the pushes
        k = math.ceil((clock.t + LEAD_S + pushing - 10.0) / mc.period - 1e-9)
        expect = 10.0 + k * mc.period
        assert expect - mc.period < clock.t + LEAD_S + pushing <= expect + 1e-9
    else:
        expect = 10.0 + LEAD_S
    assert reply["t_start"] == pytest.approx(expect, abs=1e-9)
    assert reply["t_end"] == pytest.approx(expect + T, abs=1e-9)
    assert mc.counters["late_plans"] == int(late)
    for j in mc.joints:
        t0, q_end = j.axis.queue_end
        assert t0 == pytest.approx(expect + T, abs=1e-9) and q_end == joints[j.name][0].q
        assert j.plan_end is None or j.plan_end[0] == pytest.approx(expect + T, abs=1e-9)
