"""Whole waypoint streams: continuity, online == batch, the paper's nine points, errors."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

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


# ---- long runs of singular waypoints (only q known): Case III is not chained ----------------
A, W = 20.0, 2 * math.pi * 0.25     # rad, rad/s: q = A (1 - cos W t), a smooth joint motion


def _f(t: np.ndarray, n: int = 0) -> np.ndarray:
    """d^n/dt^n of A (1 - cos W t)."""
    c = [lambda x: A * (1 - np.cos(W * x)), lambda x: A * W * np.sin(W * x),
         lambda x: A * W**2 * np.cos(W * x), lambda x: -A * W**3 * np.sin(W * x)]
    return c[n](t)


@given(st.lists(st.floats(0.01, 0.1), min_size=20, max_size=300))
def test_a_stream_of_positions_only_follows_the_motion_it_samples(durations: list[float]) -> None:
    """Every waypoint after the first is singular: the plan must stay on the sampled smooth
    motion between the first and the last groups (the last waypoint is at rest by rule).
    Chained Case III groups diverged here (x3 per waypoint) before the chain was broken."""
    ts = np.concatenate([[0.0], np.cumsum(durations)])
    first = Waypoint(0.0, 0.0, float(_f(0.0, 2)), 0.0, durations[0])
    wps = [first] + [Waypoint(float(_f(t)), None, None, None, T)
                     for t, T in zip(ts[1:], [*durations[1:], None], strict=True)]
    table = plan_septic(wps)
    assert np.isfinite(table.coef).all()
    t = np.linspace(ts[1], ts[-4], 4000)
    got = table.evaluate(t, order=3)
    assert np.abs(got[:, 0] - _f(t)).max() <= 1e-3 * A
    assert np.abs(got[:, 1] - _f(t, 1)).max() <= 0.01 * A * W
    assert np.abs(got[:, 2] - _f(t, 2)).max() <= 0.1 * A * W**2


def _walk(steps: list[float], durations: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """A random walk of positions only (rad) from rest: the waypoints and the planned path."""
    q = np.cumsum(steps)
    wps = [Waypoint(0.0, 0.0, 0.0, 0.0, durations[0])]
    wps += [Waypoint(float(x), None, None, None, T)
            for x, T in zip(q, [*durations[1:len(steps)], None], strict=True)]
    table = plan_septic(wps)
    assert np.isfinite(table.coef).all()
    return q, table.evaluate(np.linspace(table.t_start, table.t_end, 40 * len(table) + 1), 0)[:, 0]


@given(st.lists(st.floats(-3.0, 3.0), min_size=10, max_size=300))
def test_a_stream_of_positions_only_stays_bounded(steps: list[float]) -> None:
    """Arbitrary positions at a steady rate (50 ms): the path may overshoot a waypoint but
    never runs away (3000 random walks: at most 1.6 steps beyond the farthest waypoint; with
    Case III chained: 1e29)."""
    q, path = _walk(steps, [0.05] * len(steps))
    assert np.abs(path).max() <= np.abs(q).max() + 3.0 * max(max(map(abs, steps)), 1e-3)


@given(st.lists(st.tuples(st.floats(-3.0, 3.0), st.floats(0.02, 0.1)), min_size=10,
                max_size=300))
def test_unequal_durations_overshoot_but_do_not_run_away(steps: list[tuple[float, float]]
                                                         ) -> None:
    """Durations 20-100 ms mixed at random. The paper's Case III has a free end state, which
    a 20 ms segment next to a 100 ms one makes large: the next septic overshoots by up to
    32 steps (3000 random walks); the bound is that, not growth with the run's length."""
    q, path = _walk([s for s, _ in steps], [T for _, T in steps])
    big = max(max(abs(s) for s, _ in steps), 1e-3)
    assert np.abs(path).max() <= np.abs(q).max() + 50.0 * big


def test_runs_of_two_singular_waypoints_are_still_case_iii() -> None:
    """The paper's rule where it applies: regular, singular, singular, regular ... plans
    quintic + cubic for each pair; a longer run plans Case III once, then septics to
    estimated states."""
    reg = [Waypoint(float(_f(t)), float(_f(t, 1)), float(_f(t, 2)), float(_f(t, 3)), 0.05)
           for t in np.arange(0, 1.2, 0.05)]
    pattern = [w if i % 3 == 0 else Waypoint(w.q, None, None, None, 0.05)
               for i, w in enumerate(reg)]
    pattern[-1] = reg[-1]
    assert list(plan_septic(pattern).degree[:6]) == [5, 3, 7, 5, 3, 7]
    run = [reg[0]] + [Waypoint(w.q, None, None, None, 0.05) for w in reg[1:-1]] + [reg[-1]]
    deg = list(plan_septic(run).degree)
    assert deg[:2] == [5, 3] and set(deg[2:-2]) == {7}
