"""The C evaluation against the Python reference, and the segment queue's walk."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from servo_rt.core import Axis, PidParams, SegmentQueue, lib, sample
from servo_rt.errors import CoreError
from servo_rt.planner import SEGMENT_DTYPE, SegmentTable, Waypoint, plan_septic

from ..planner.strategies import streams

coef = st.floats(min_value=-1e3, max_value=1e3, allow_nan=False)


@st.composite
def random_tables(draw):
    n = draw(st.integers(1, 6))
    data = np.zeros(n, SEGMENT_DTYPE)
    t = draw(st.floats(-10, 10))
    for i in range(n):
        deg = draw(st.integers(0, 9))
        T = draw(st.floats(1e-3, 5.0))
        data[i]["t0"], data[i]["T"], data[i]["degree"] = t, T, deg
        data[i]["c"][: deg + 1] = draw(st.lists(coef, min_size=deg + 1, max_size=deg + 1))
        t += T
    return SegmentTable(data)


def coef_scale(table: SegmentTable) -> np.ndarray:
    """Round-off scale of q..snap: max over segments of sum_k |c_k| k!/(k-n)! / T^n."""
    k = np.arange(10)
    out = np.zeros(5)
    for n in range(5):
        fall = np.array([np.prod(np.arange(kk - n + 1, kk + 1)) if kk >= n else 0 for kk in k])
        out[n] = (np.abs(table.coef) @ fall / table.T**n).max()
    return out


def assert_rel(a: np.ndarray, b: np.ndarray, rtol: float, table: SegmentTable) -> None:
    """Agreement to rtol relative to each column's magnitude (values and their round-off scale)."""
    scale = np.maximum(np.maximum(np.abs(b).max(axis=0), coef_scale(table)[: b.shape[1]]), 1e-300)
    err = np.abs(a - b).max(axis=0) / scale
    assert np.all(err <= rtol), err


@given(random_tables(), st.integers(0, 2**31))
def test_c_sample_equals_python_reference(table: SegmentTable, seed: int) -> None:
    rng = np.random.default_rng(seed)
    t = rng.uniform(table.t_start, table.t_end, 200)
    t = np.concatenate([t, table.t0, [table.t_end, table.t_end + 1.0]])
    assert_rel(sample(table, t), table.evaluate(t), 1e-12, table)


@given(streams(min_size=2, max_size=8))
def test_axis_tick_walks_segments_without_gap(wps: list[Waypoint]) -> None:
    table = plan_septic(wps)
    ax = Axis(PidParams(kp=0.0), q0=wps[0].q)
    ax.push(table)
    t = np.concatenate([np.linspace(0, table.t_end, 400, endpoint=False), table.t0[1:]])
    t.sort()
    ref = table.evaluate(t)
    got = np.array([ax.tick(float(ti), 0.0).ref for ti in t])
    assert_rel(got, ref, 1e-12, table)
    res = ax.tick(table.t_end + 0.01, 0.0)
    assert abs(res.ref[0] - table.end_state()[0]) <= 1e-12 * coef_scale(table)[0]
    assert res.ref[1:] == (0.0, 0.0, 0.0, 0.0) and res.depth == 0
    end = table.end_state()
    drift = abs(end[1]) * table.T[-1]
    if drift > 1e-6 * max(1.0, abs(end[0]), np.abs(table.coef[-1]).max()):
        assert res.status == "starved"
    elif wps[-1].singular:  # at rest by rule
        assert res.status == "hold"


def test_queue_holds_waits_and_rejects_discontinuity() -> None:
    q = SegmentQueue(t=0.0, q=1.0)
    rc, st0 = q.eval(0.5)
    assert rc == lib.SRT_HOLD and st0 == (1.0, 0, 0, 0, 0)
    seg = plan_septic([Waypoint(1.0, 0, 0, 0, 1.0), Waypoint(2.0, 0, 0, 0)]).shifted(2.0)
    assert q.push(seg) == 1
    rc, st1 = q.eval(1.0)  # before the segment starts: previous state held
    assert rc == lib.SRT_WAITING and st1[0] == 1.0
    rc, st2 = q.eval(2.5)
    assert rc == lib.SRT_OK and st2[0] == pytest.approx(1.5)
    bad = plan_septic([Waypoint(5.0, 0, 0, 0, 1.0), Waypoint(6.0, 0, 0, 0)]).shifted(3.0)
    with pytest.raises(CoreError, match="SRT_E_ORDER"):
        q.push(bad)  # starts at 5 rad, the queue ends at 2 rad
    early = plan_septic([Waypoint(2.0, 0, 0, 0, 1.0), Waypoint(3.0, 0, 0, 0)]).shifted(2.5)
    with pytest.raises(CoreError, match="SRT_E_ORDER"):
        q.push(early)  # starts before the queue's end time


def test_queue_capacity_is_enforced() -> None:
    q = SegmentQueue(0.0, 0.0)
    one = np.zeros(1, SEGMENT_DTYPE)
    one["T"], one["degree"] = 0.001, 0
    rows = np.repeat(one, q.capacity)
    rows["t0"] = np.arange(q.capacity) * 0.001
    q.push(SegmentTable(rows))
    assert q.depth == q.capacity and q.free == 0
    with pytest.raises(OverflowError):
        q.push(SegmentTable(one.copy()))


def test_bad_segment_is_rejected_by_c() -> None:
    q = SegmentQueue(0.0, 0.0)
    row = np.zeros(1, SEGMENT_DTYPE)
    row["T"], row["degree"] = 1.0, 3
    row["c"][0, 5] = 1.0  # coefficient above the degree
    with pytest.raises(CoreError, match="DEGREE"):
        q.push(SegmentTable(row))
    row["c"][0, 5] = 0.0
    row["T"] = 0.0
    with pytest.raises(CoreError, match="E_ARG"):
        q.push(SegmentTable(row))
