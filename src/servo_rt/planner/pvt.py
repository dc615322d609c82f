"""PVT baseline: cubic Hermite on position and velocity (what most motion controllers do).

Each interval is the cubic matching q and v at both ends; acceleration is
continuous only by chance, jerk is piecewise constant and snap is zero inside
the segments (its impulses at the knots are not representable).

At a singular waypoint (velocity unknown) the velocity is the derivative of the
parabola through that waypoint and its two neighbours, which for unequal
durations is v_i = (T_i * s_{i-1} + T_{i-1} * s_i) / (T_{i-1} + T_i) with the
secant slopes s = dq / T.  A singular last waypoint is at rest (v = 0); the
first waypoint's velocity must be known.  Accelerations and jerks of the
waypoints are ignored.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from servo_rt.planner.segments import SEGMENT_DTYPE, SegmentTable
from servo_rt.planner.waypoints import Waypoint, check_waypoints


def pvt_velocities(waypoints: Sequence[Waypoint]) -> np.ndarray:
    """Velocities at the knots after the singular-waypoint rule (rad/s)."""
    n = len(waypoints)
    q = np.array([w.q for w in waypoints], dtype=float)
    T = np.array([w.T for w in waypoints[:-1]], dtype=float)
    v = np.zeros(n)
    for i, w in enumerate(waypoints):
        if w.v is not None and not (w.singular and i > 0):
            v[i] = w.v
        elif i == n - 1:
            v[i] = 0.0
        else:
            s_prev = (q[i] - q[i - 1]) / T[i - 1]
            s_next = (q[i + 1] - q[i]) / T[i]
            v[i] = (T[i] * s_prev + T[i - 1] * s_next) / (T[i - 1] + T[i])
    return v


def plan_pvt(waypoints: Sequence[Waypoint], t0: float = 0.0,
             source: str = "waypoint") -> SegmentTable:
    check_waypoints(waypoints, source)
    q = np.array([w.q for w in waypoints], dtype=float)
    v = pvt_velocities(waypoints)
    rows = np.zeros(len(waypoints) - 1, SEGMENT_DTYPE)
    t = t0
    for i in range(len(rows)):
        T = float(waypoints[i].T)  # type: ignore[arg-type]
        d = q[i + 1] - q[i]
        V0, V1 = T * v[i], T * v[i + 1]
        c = np.zeros(rows.dtype["c"].shape)
        c[:4] = (q[i], V0, 3 * d - 2 * V0 - V1, -2 * d + V0 + V1)
        rows[i] = (t, T, c, 3, i)
        t += T
    return SegmentTable(rows)
