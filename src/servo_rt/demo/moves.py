"""The paper's Fig. 9 move both ways: as control-socket requests and as segment tables.

Motor side throughout: 162 rad of motor angle (2.025 rad at the link through 1:80) in 0.82 s,
the residual vibration judged from 0.82 s to 2 s after the move start.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from servo_rt.planner import OnlinePlanner, SegmentTable, trapezoid_from_times
from servo_rt.planner import Waypoint as PWaypoint

DISTANCE = 162.0        # rad, motor side
MOVE_TIME = 0.82        # s
WINDOW_END = 2.0        # s after the move start: the residual window is MOVE_TIME .. WINDOW_END
TRAPEZOID_ACCEL = 20000.0   # rad/s^2, motor side (0.01 s ramps: the paper's trapezoid)


@dataclass(frozen=True)
class MoveSpec:
    """One move from the current position by ``distance`` (rad, motor side) in ``T`` s."""

    key: str                  # trapezoid_pid / septic_ff_pid (the names of servo-rt paper fig9)
    label: str
    short: str                # column heading of the table
    profile: str              # "trapezoid" or "septic"
    distance: float           # rad, motor side
    T: float = MOVE_TIME      # s
    accel: float | None = None        # rad/s^2, trapezoid only
    ramp: float | None = None         # s, trapezoid only: acceleration time (instead of accel)
    feedforward: bool | None = None   # None: as configured (on in axis-sim.toml)

    def request(self, q0: float) -> dict[str, Any]:
        """The control-socket request (docs/control-protocol.md) for a move starting at q0."""
        req: dict[str, Any] = {"cmd": "move", "waypoints": [{"q": q0 + self.distance,
                                                             "T": self.T}]}
        if self.profile != "septic":
            req["profile"] = self.profile
        if self.accel is not None:
            req["accel"] = self.accel
        if self.ramp is not None:
            req["ramp"] = self.ramp
        if self.feedforward is not None:
            req["feedforward"] = self.feedforward
        return req

    def table(self, q0: float, t0: float) -> SegmentTable:
        """The segments the daemon plans for this request (same planner calls), from t0."""
        q1 = q0 + self.distance
        if self.profile == "trapezoid":
            d = q1 - q0
            if self.ramp is not None:
                t_acc = self.ramp
                a = abs(d) / (t_acc * (self.T - t_acc))
            else:
                a = self.accel if self.accel is not None else TRAPEZOID_ACCEL
                t_acc = (self.T - math.sqrt(self.T * self.T - 4 * abs(d) / a)) / 2
            return trapezoid_from_times(q0, math.copysign(a, d), t_acc, self.T - 2 * t_acc,
                                        t_acc, t0)
        planner = OnlinePlanner(PWaypoint(q0, 0.0, 0.0, 0.0, T=None), t0, source="demo")
        parts = [planner.push(PWaypoint(q1, None, None, None, None), after=self.T),
                 planner.finish()]
        return SegmentTable.concat(parts)

    def uses_ff(self, configured: bool) -> bool:
        return configured if self.feedforward is None else self.feedforward


TRAPEZOID = MoveSpec("trapezoid_pid", "trapezoid + PID", "trapezoid + PID", "trapezoid", DISTANCE,
                     accel=TRAPEZOID_ACCEL, feedforward=False)
SEPTIC_BACK = MoveSpec("septic_ff_pid", "septic + 4th-order FF + PID", "septic + FF + PID",
                       "septic", -DISTANCE)

#: the demo's session: the trapezoid out, the jerk-continuous move back
SESSION = (TRAPEZOID, SEPTIC_BACK)
