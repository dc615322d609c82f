"""Trajectory planning: waypoints in, polynomial segments out.

* :class:`OnlinePlanner`, :func:`plan_septic` - the jerk-continuous planner (septic
  between regular waypoints; sextic + quintic and quintic + cubic at singular ones).
* :func:`plan_pvt` - the PVT baseline (cubic Hermite on q, v).
* :func:`trapezoid_from_times`, :func:`trapezoid_from_limits` - the trapezoid baseline.
* :class:`SegmentTable` - the segment representation shared with the C core.
"""
from servo_rt.planner.hermite import hermite, septic
from servo_rt.planner.online import OnlinePlanner, plan_septic
from servo_rt.planner.pvt import plan_pvt
from servo_rt.planner.segments import SEGMENT_DTYPE, SegmentTable, from_paper_u
from servo_rt.planner.trapezoid import trapezoid_from_limits, trapezoid_from_times
from servo_rt.planner.waypoints import Waypoint, check_waypoints

__all__ = [
    "SEGMENT_DTYPE", "OnlinePlanner", "SegmentTable", "Waypoint", "check_waypoints",
    "from_paper_u", "hermite", "plan_pvt", "plan_septic", "septic", "trapezoid_from_limits",
    "trapezoid_from_times",
]
