"""The nine path points of the paper's Section 4.1 (P2's jerk printed 0.7850 is pi/4)."""
from __future__ import annotations

import math

from servo_rt.planner.waypoints import Waypoint

_Q = math.pi / 4
#: (q rad, v rad/s, a rad/s^2, j rad/s^3); T = 0.5 s between points
POINTS = [
    (0.0000, 0.0000, 0.0000, 0.0000),
    (0.0041, 0.0327, 0.1963, _Q),
    (0.0573, 0.1963, 0.3927, 0.0000),
    (0.2004, 0.3600, 0.1963, -_Q),
    (0.3927, 0.3927, 0.0000, 0.0000),
    (0.5850, 0.3600, -0.1963, -_Q),
    (0.7281, 0.1963, -0.3927, 0.0000),
    (0.7813, 0.0327, -0.1963, _Q),
    (0.7854, 0.0000, 0.0000, 0.0000),
]
T_SEG = 0.5


def waypoints() -> list[Waypoint]:
    return [Waypoint(q, v, a, j, T_SEG) for q, v, a, j in POINTS]
