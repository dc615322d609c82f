"""Whole waypoint streams: continuity, online == batch, the paper's nine points, errors."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given

from servo_rt.errors import InputError
from servo_rt.planner import OnlinePlanner, Waypoint, plan_septic
from servo_rt.planner.csvio import read_waypoints

from .strategies import streams

NINE = "examples/paper-nine-points.csv"


def knot_jumps(table) -> np.ndarray:
    """|left - right| of q, v, a, j at each interior knot, relative to the stream's scale."""
    ends = np.array([_end(table, i) for i in range(len(table) - 1)])
    starts = table.evaluate(table.t0[1:])[:, :4]
    scale = np.maximum(np.abs(table.evaluate(np.linspace(table.t_start, table.t_end, 400))[:, :4])
                       .max(axis=0), 1.0)
    return np.abs(ends - starts) / scale


def _end(table, i: int) -> np.ndarray:
    from servo_rt.planner.segments import SegmentTable

    return SegmentTable(table.data[i:i + 1]).end_state()[:4]


@given(streams(min_size=3, max_size=12))
def test_q_v_a_j_continuous_at_every_knot(wps: list[Waypoint]) -> None:
    table = plan_septic(wps)
    assert len(table) == len(wps) - 1
    assert table.t_end == pytest.approx(sum(w.T for w in wps[:-1]))
    # knots chain exactly: each segment starts where the previous one ends, to the bit
    assert np.array_equal(table.t0[1:], table.t0[:-1] + table.T[:-1])
    if len(table) > 1:
        assert knot_jumps(table).max() <= 1e-9
    # every waypoint's position is passed through, and regular ones' v, a, j
    knots = table.knots
    for i, w in enumerate(wps[1:-1], start=1):
        st = table.evaluate(np.array([knots[i]]))[0]
        assert st[0] == pytest.approx(w.q, rel=1e-9, abs=1e-9)
        if not w.singular:
            assert st[1:4] == pytest.approx([w.v, w.a, w.j], rel=1e-9, abs=1e-8)


@given(streams(min_size=2, max_size=12))
def test_online_segments_equal_batch(wps: list[Waypoint]) -> None:
    batch = plan_septic(wps)
    planner = OnlinePlanner(wps[0])
    parts = [planner.push(w).data for w in wps[1:]]
    parts.append(planner.finish().data)
    online = np.concatenate(parts)
    assert np.array_equal(online, batch.data)


def test_nine_points_reproduce_the_profile() -> None:
    wps = read_waypoints(NINE)[""]
    table = plan_septic(wps)
    t = table.sample_times(0.0005)
    s = table.evaluate(t)
    # the points are printed to 4 decimals: compare to that precision
    assert s[:, 1].max() == pytest.approx(math.pi / 8, abs=2e-4)
    assert s[:, 2].max() == pytest.approx(math.pi / 8, abs=2e-4)
    assert s[:, 3].max() == pytest.approx(math.pi / 4, abs=2e-4)
    assert s[-1, 0] == pytest.approx(0.7854) and abs(s[-1, 1]) < 1e-12
    # jerk is continuous: the largest step between samples is a slope, not a jump
    assert np.abs(np.diff(s[:, 3])).max() < 0.01


def test_bad_waypoints_name_the_waypoint_and_column() -> None:
    with pytest.raises(InputError, match="waypoint 1, column a: the first waypoint"):
        plan_septic([Waypoint(0, 0, None, 0, 1.0), Waypoint(1, 0, 0, 0)])
    with pytest.raises(InputError, match="waypoint 2, column T: duration must be > 0"):
        plan_septic([Waypoint(0, 0, 0, 0, 1.0), Waypoint(1, 0, 0, 0, 0.0), Waypoint(2, 0, 0, 0)])
    with pytest.raises(InputError, match="waypoint 2, column v: must be finite"):
        plan_septic([Waypoint(0, 0, 0, 0, 1.0), Waypoint(1, math.nan, 0, 0)])
    with pytest.raises(InputError, match="at least two"):
        plan_septic([Waypoint(0, 0, 0, 0, 1.0)])


def test_online_rejects_bad_waypoint_without_losing_state() -> None:
    p = OnlinePlanner(Waypoint(0, 0, 0, 0, 0.5))
    p.push(Waypoint(1, None, None, None, 0.5))
    before = (p.pending, p.t_end, p.state)
    with pytest.raises(InputError, match="column q"):
        p.push(Waypoint(math.inf, 0, 0, 0))
    assert (p.pending, p.t_end, p.state) == before
    p2 = OnlinePlanner(Waypoint(0, 0, 0, 0, 0.5))
    with pytest.raises(InputError, match="waypoint 2, column T: duration must be >= 0"):
        p2.push(Waypoint(1, 0, 0, 0, -1.0))
    p2.push(Waypoint(1, 0, 0, 0, 0.0))  # T = 0: may be the last waypoint
    with pytest.raises(InputError, match="waypoint 2, column T: duration to the next"):
        p2.push(Waypoint(2, 0, 0, 0))
    out = p.push(Waypoint(2, 0, 0, 0))
    assert list(out.degree) == [6, 5]


@given(streams(min_size=2, max_size=10))
def test_push_with_time_to_reach_equals_batch(wps: list[Waypoint]) -> None:
    """Streams that give each waypoint the time to reach it (after=...) plan the same."""
    from dataclasses import replace

    batch = plan_septic(wps)
    p = OnlinePlanner(replace(wps[0], T=None))
    parts = [p.push(replace(w, T=None), after=prev.T).data for prev, w in itertools.pairwise(wps)]
    parts.append(p.finish().data)
    assert np.array_equal(np.concatenate(parts), batch.data)
