"""Joint-space waypoints and the rules for unknown values.

A waypoint is (q, v, a, j, T): position (rad), velocity (rad/s), acceleration
(rad/s^2), jerk (rad/s^3) and T, the duration (s) from this waypoint to the
next (ignored on the last one).  ``None`` marks an unknown value.

Rules (docs/planner.md):

* The first waypoint is the start state: q, v, a and j must all be known.
* A waypoint with any of v, a, j unknown is *singular*: all three are treated
  as unknown (a value given beside an unknown one is ignored); only q is used.
* The last waypoint, if singular, is at rest: v = a = j = 0.
* T > 0 on every waypoint but the last (whose T is ignored; the paper writes 0
  there).  Every given number is finite.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from servo_rt.errors import InputError


@dataclass(frozen=True, slots=True)
class Waypoint:
    q: float
    v: float | None = None
    a: float | None = None
    j: float | None = None
    T: float | None = None

    @property
    def singular(self) -> bool:
        return self.v is None or self.a is None or self.j is None

    def state(self) -> tuple[float, float, float, float]:
        """(q, v, a, j) of a regular waypoint."""
        if self.singular:
            raise ValueError("a singular waypoint has no state")
        return (self.q, self.v, self.a, self.j)  # type: ignore[return-value]

    def at_rest(self) -> Waypoint:
        return Waypoint(self.q, 0.0, 0.0, 0.0, self.T)


def check_waypoint(wp: Waypoint, where: str, *, first: bool = False, need_T: bool = True) -> None:
    """Raise InputError naming ``where`` (e.g. "waypoint 3" or "file.csv row 3") if wp is bad."""
    for name in ("q", "v", "a", "j", "T"):
        value = getattr(wp, name)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(f"{where}, column {name}: not a number: {value!r}")
        if not math.isfinite(value):
            raise InputError(f"{where}, column {name}: must be finite, got {value!r}")
    if not isinstance(wp.q, (int, float)):
        raise InputError(f"{where}, column q: position is required")
    if first:
        for name in ("v", "a", "j"):
            if getattr(wp, name) is None:
                raise InputError(
                    f"{where}, column {name}: the first waypoint is the start state "
                    "and must be fully known (q, v, a, j)"
                )
    if not need_T and wp.T is not None and wp.T < 0:
        raise InputError(f"{where}, column T: duration must be >= 0 s, got {wp.T!r}")
    if need_T:
        if wp.T is None:
            raise InputError(f"{where}, column T: duration to the next waypoint is required")
        if not wp.T > 0:
            raise InputError(f"{where}, column T: duration must be > 0 s, got {wp.T!r}")


def check_waypoints(wps: Sequence[Waypoint], source: str = "waypoint") -> None:
    """Validate a whole list; messages name ``{source} {i}`` with i counted from 1."""
    if len(wps) < 2:
        raise InputError(f"need at least two waypoints, got {len(wps)}")
    for i, wp in enumerate(wps):
        check_waypoint(wp, f"{source} {i + 1}", first=i == 0, need_T=i < len(wps) - 1)
