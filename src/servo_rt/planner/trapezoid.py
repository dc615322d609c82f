"""Trapezoidal velocity profile baseline: constant acceleration, cruise, constant deceleration.

Jerk is infinite at the phase changes (not representable; the segments carry
zero jerk and snap), which is exactly why it excites a flexible joint.
"""
from __future__ import annotations

import math

import numpy as np

from servo_rt.errors import InputError
from servo_rt.planner.segments import SEGMENT_DTYPE, SegmentTable


def trapezoid_from_times(q0: float, accel: float, t_acc: float, t_cruise: float,
                         t_dec: float, t0: float = 0.0) -> SegmentTable:
    """Accelerate at ``accel`` (rad/s^2) for t_acc, cruise for t_cruise, decelerate for t_dec.

    The deceleration is accel * t_acc / t_dec so that the move ends at rest.
    Example (the paper's Section 4.2, motor side): accel=20000, t_acc=0.01,
    t_cruise=0.8, t_dec=0.01 moves 162 rad in 0.82 s.
    """
    for name, val in (("t_acc", t_acc), ("t_cruise", t_cruise), ("t_dec", t_dec)):
        if not (math.isfinite(val) and val >= 0):
            raise InputError(f"trapezoid: {name} must be >= 0 s, got {val!r}")
    if not (t_acc > 0 and t_dec > 0):
        raise InputError("trapezoid: t_acc and t_dec must be > 0 s")
    if not math.isfinite(accel) or accel == 0:
        raise InputError(f"trapezoid: accel must be a non-zero finite rad/s^2, got {accel!r}")
    vmax = accel * t_acc
    dec = vmax / t_dec
    phases = []
    q, t = q0, t0
    # (duration, v at start, acceleration)
    for T, v, a in ((t_acc, 0.0, accel), (t_cruise, vmax, 0.0), (t_dec, vmax, -dec)):
        if T <= 0:
            continue
        phases.append((t, T, (q, v * T, a * T * T / 2)))
        q += v * T + a * T * T / 2
        t += T
    rows = np.zeros(len(phases), SEGMENT_DTYPE)
    for i, (ts, T, c) in enumerate(phases):
        coef = np.zeros(rows.dtype["c"].shape)
        coef[:3] = c
        rows[i] = (ts, T, coef, 2, i)
    return SegmentTable(rows)


def trapezoid_from_limits(q0: float, q1: float, v_max: float, a_max: float,
                          t0: float = 0.0) -> SegmentTable:
    """Fastest trapezoid (or triangle) from q0 to q1 under |v| <= v_max, |a| <= a_max."""
    if not (math.isfinite(v_max) and v_max > 0):
        raise InputError(f"trapezoid: v_max must be > 0 rad/s, got {v_max!r}")
    if not (math.isfinite(a_max) and a_max > 0):
        raise InputError(f"trapezoid: a_max must be > 0 rad/s^2, got {a_max!r}")
    d = q1 - q0
    if d == 0:
        raise InputError("trapezoid: q0 and q1 are equal; nothing to move")
    sign = 1.0 if d > 0 else -1.0
    dist = abs(d)
    t_acc = v_max / a_max
    if a_max * t_acc * t_acc >= dist:  # triangle: never reaches v_max
        t_acc = math.sqrt(dist / a_max)
        t_cruise = 0.0
    else:
        t_cruise = (dist - a_max * t_acc * t_acc) / v_max
    return trapezoid_from_times(q0, sign * a_max, t_acc, t_cruise, t_acc, t0)
