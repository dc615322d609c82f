"""The jerk-continuous online planner (the paper's Section 2, for unequal durations).

Waypoints arrive one at a time; finished segments are handed out as soon as the
lookahead allows:

* Case I   (next waypoint P2 regular): one septic P1->P2, when P2 arrives.
* Case II  (P2 singular, P3 regular): sextic P1->P2 + quintic P2->P3, when P3 arrives.
* Case III (P2 and P3 singular): quintic P1->P2 + cubic P2->P3, when P3 is known
  not to be the last waypoint (the next push, or ``push(..., last=False)`` semantics
  below); the state the cubic reaches at P3 starts the next group.

Case III is not chained. In a run of more than two singular waypoints, a Case III group
that started from the state another Case III computed would feed that state forward again,
and the recurrence is unstable: the coefficients grew about 3x per waypoint (1e3 after 10
waypoints of a smooth 20 rad stream, overflow after 600). So when the start state is the end
of a Case III cubic (or an estimate like this one) and P2 and P3 are singular, P2 gets the
velocity, acceleration and jerk of the cubic through the positions of the waypoint before
P1, P1, P2 and P3, and the group is Case I. Only given positions enter the estimate, so no
error is carried from group to group; runs of one or two singular waypoints are planned as
before.

The data of at most two waypoints beyond the current start enter any group.  A
singular waypoint that might still be the end of the stream is held until the
next waypoint arrives or ``finish()`` is called, because a singular last
waypoint is at rest (then the group is Case II with P3 at rest, or Case I).

The batch planner :func:`plan_septic` is this planner run over a list, so both
give identical segments.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace

import numpy as np

from servo_rt.errors import InputError
from servo_rt.planner.hermite import septic
from servo_rt.planner.knots import case2_knot, case3_knot
from servo_rt.planner.segments import SEGMENT_DTYPE, SegmentTable
from servo_rt.planner.waypoints import Waypoint, check_waypoint, check_waypoints

State = tuple[float, float, float, float]


class OnlinePlanner:
    """Online septic planner.  ``push`` and ``finish`` return the new segments."""

    def __init__(self, start: Waypoint, t0: float = 0.0, *, index: int = 0,
                 source: str = "waypoint") -> None:
        check_waypoint(start, f"{source} {index + 1}", first=True, need_T=False)
        self._source = source
        self._state: State = start.state()
        self._T: float | None = start.T
        self._index = index  # index of the current start waypoint
        self._t = float(t0)
        self._pending: list[Waypoint] = []
        self._finished = False
        self._derived = False      # the start state was computed (Case III) or estimated
        self._back: tuple[float, float] | None = None  # (q, T) of the waypoint before the start

    # -- public -----------------------------------------------------------
    @property
    def t_end(self) -> float:
        """Time (s) at which the segments handed out so far end."""
        return self._t

    @property
    def state(self) -> State:
        """(q, v, a, j) at ``t_end``."""
        return self._state

    @property
    def pending(self) -> int:
        """Waypoints received but not yet planned."""
        return len(self._pending)

    def shift(self, dt: float) -> None:
        """Move the planner's clock by ``dt`` s (the segments it emitted were shifted by the
        same: SegmentTable.shifted)."""
        self._t += float(dt)

    def push(self, wp: Waypoint, after: float | None = None) -> SegmentTable:
        """Add the next waypoint; returns the segments that became final (maybe none).

        ``after``: the duration (s) from the previous waypoint to this one, for streams that
        give each waypoint the time to reach it; it replaces the previous waypoint's T.
        A bad waypoint raises InputError and leaves the planner as it was.
        """
        if self._finished:
            raise InputError("the stream is finished; start a new planner")
        n = self._index + len(self._pending) + 1
        check_waypoint(wp, f"{self._source} {n + 1}", need_T=False)
        prev_T = self._pending[-1].T if self._pending else self._T
        if after is not None:
            prev_T = after
        if prev_T is None or not prev_T > 0:
            raise InputError(
                f"{self._source} {n}, column T: duration to the next waypoint must be > 0 s, "
                f"got {prev_T!r}"
            )
        if after is not None:
            if self._pending:
                self._pending[-1] = replace(self._pending[-1], T=after)
            else:
                self._T = after
        self._pending.append(wp)
        return self._drain(final=False)

    def finish(self) -> SegmentTable:
        """End of the stream: the last waypoint, if singular, is at rest."""
        if self._finished:
            return SegmentTable.empty()
        self._finished = True
        if self._pending and self._pending[-1].singular:
            self._pending[-1] = self._pending[-1].at_rest()
        return self._drain(final=True)

    # -- internals -----------------------------------------------------------
    def _drain(self, final: bool) -> SegmentTable:
        out: list[np.ndarray] = []
        while self._pending:
            p2 = self._pending[0]
            if not p2.singular:
                out.append(self._case1(p2))
                continue
            if len(self._pending) < 2:
                break
            p3 = self._pending[1]
            if not p3.singular:
                out.append(self._case2(p2, p3))
            elif len(self._pending) >= 3:
                if self._derived:                      # a longer run: do not chain Case III
                    out.append(self._case1(self._estimate(p2, p3), derived=True))
                else:
                    out.append(self._case3(p2, p3))
            else:
                break  # P3 may be the last waypoint (then at rest): wait
        return SegmentTable(np.concatenate(out)) if out else SegmentTable.empty()

    def _rows(self, n: int) -> np.ndarray:
        return np.zeros(n, SEGMENT_DTYPE)

    def _advance(self, wp: Waypoint, state: State, steps: int, *, derived: bool = False
                 ) -> None:
        before = self._pending[steps - 2] if steps >= 2 else None
        self._back = ((before.q, float(before.T)) if before is not None  # type: ignore[arg-type]
                      else (self._state[0], float(self._T)))  # type: ignore[arg-type]
        self._state = state
        self._T = wp.T
        self._index += steps
        self._derived = derived
        del self._pending[:steps]

    def _estimate(self, p2: Waypoint, p3: Waypoint) -> Waypoint:
        """P2 with v, a, j of the cubic through the positions of P0 (the waypoint before the
        start), P1, P2 and P3. Only called when the start state is derived, i.e. after a
        group, so P0 is known."""
        assert self._back is not None
        T1, T2 = float(self._T), float(p2.T)  # type: ignore[arg-type]
        q1 = self._state[0]
        q0, T0 = self._back
        # Newton form on the nodes x0 = -(T0 + T1), x1 = -T1, x2 = 0 (P2), x3 = T2
        x0, x1, x3 = -(T0 + T1), -T1, T2
        f01, f12, f23 = (q1 - q0) / T0, (p2.q - q1) / T1, (p3.q - p2.q) / T2
        f012, f123 = (f12 - f01) / (0.0 - x0), (f23 - f12) / (x3 - x1)
        f0123 = (f123 - f012) / (x3 - x0)
        v = f01 + f012 * (-x0 - x1) + f0123 * (x0 * x1)
        a = 2.0 * f012 - 2.0 * f0123 * (x0 + x1)
        return replace(p2, v=v, a=a, j=6.0 * f0123)

    def _case1(self, p2: Waypoint, derived: bool = False) -> np.ndarray:
        T1 = float(self._T)  # type: ignore[arg-type]
        rows = self._rows(1)
        rows[0] = (self._t, T1, septic(T1, *self._state, *p2.state()), 7, self._index)
        self._t += T1
        self._advance(p2, p2.state(), 1, derived=derived)
        return rows

    def _case2(self, p2: Waypoint, p3: Waypoint) -> np.ndarray:
        T1 = float(self._T)  # type: ignore[arg-type]
        T2 = float(p2.T)  # type: ignore[arg-type]
        q1, v1, a1, j1 = self._state
        s3 = p3.state()
        v2, a2, j2 = case2_knot(q1, v1, a1, j1, p2.q, *s3, T1, T2)
        knot = (p2.q, v2, a2, j2)
        c1 = septic(T1, *self._state, *knot)
        c1[7] = 0.0  # sextic: c7 vanishes up to round-off
        c2 = septic(T2, *knot, *s3)
        c2[6:] = 0.0  # quintic
        rows = self._rows(2)
        rows[0] = (self._t, T1, c1, 6, self._index)
        rows[1] = (self._t + T1, T2, c2, 5, self._index + 1)
        # chain start times exactly as the C queue does (t1 = t0 + T), so knots agree to the bit
        self._t = (self._t + T1) + T2
        self._advance(p3, s3, 2)
        return rows

    def _case3(self, p2: Waypoint, p3: Waypoint) -> np.ndarray:
        T1 = float(self._T)  # type: ignore[arg-type]
        T2 = float(p2.T)  # type: ignore[arg-type]
        q1, v1, a1, j1 = self._state
        v2, a2, j2 = case3_knot(q1, v1, a1, j1, p2.q, p3.q, T1, T2)
        c1 = septic(T1, *self._state, p2.q, v2, a2, j2)
        c1[6:] = 0.0  # quintic
        c2 = np.zeros_like(c1)
        c2[:4] = (p2.q, T2 * v2, T2 * T2 * a2 / 2, T2**3 * j2 / 6)  # cubic: Taylor at P2
        s3 = (p3.q, v2 + a2 * T2 + j2 * T2 * T2 / 2, a2 + j2 * T2, j2)
        rows = self._rows(2)
        rows[0] = (self._t, T1, c1, 5, self._index)
        rows[1] = (self._t + T1, T2, c2, 3, self._index + 1)
        # chain start times exactly as the C queue does (t1 = t0 + T), so knots agree to the bit
        self._t = (self._t + T1) + T2
        self._advance(p3, s3, 2, derived=True)
        return rows


def plan_septic(waypoints: Sequence[Waypoint], t0: float = 0.0,
                source: str = "waypoint") -> SegmentTable:
    """Batch planner: the online planner run over the whole list."""
    check_waypoints(waypoints, source)
    planner = OnlinePlanner(waypoints[0], t0, source=source)
    parts = [planner.push(wp) for wp in waypoints[1:]]
    parts.append(planner.finish())
    return SegmentTable.concat(parts)


def stream(planner: OnlinePlanner, waypoints: Iterable[Waypoint]) -> Iterable[SegmentTable]:
    """Feed waypoints one by one, yielding each non-empty batch of finished segments."""
    for wp in waypoints:
        out = planner.push(wp)
        if len(out):
            yield out
    out = planner.finish()
    if len(out):
        yield out
