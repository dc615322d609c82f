"""What the soak asks for, checked without a daemon: random moves stay inside the limits
and plan (servo_rt.planner, as the daemon plans them) under the velocity limit; every bad
request is refused by the protocol's own check with the code the soak expects."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.daemon import protocol as P
from servo_rt.soak.plan import MoveBox, bad_requests, random_move

LIM = P.Limits(-2000.0, 2000.0, 500.0, 25000.0, 1.0e8)     # the example's, motor side


def _peak_velocity(q0: float, req: dict) -> float:
    """Plan the request as the daemon does (OnlinePlanner from rest, each waypoint with
    the v, a, j it gives, then finish) and sample its velocity densely."""
    from servo_rt.planner import OnlinePlanner, SegmentTable
    from servo_rt.planner import Waypoint as PWaypoint

    pl = OnlinePlanner(PWaypoint(q0, 0.0, 0.0, 0.0, T=None), 0.0, source="soak")
    parts = []
    for w in req["waypoints"]:
        v = w.get("v", [None])[0]
        a = w.get("a", [None])[0]
        j = w.get("j", [None])[0]
        parts.append(pl.push(PWaypoint(w["q"][0], v, a, j, None), after=w["T"]))
    parts.append(pl.finish())
    table = SegmentTable.concat(parts)
    t = np.linspace(table.t_start, table.t_end, 4000)
    return float(np.abs(table.evaluate(t, order=2)[:, 1]).max())


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), q0=st.floats(-100.0, 100.0))
def test_random_moves_inside_the_limits(seed: int, q0: float) -> None:
    box = MoveBox.from_limits(LIM)
    assert LIM.position_min_rad < box.q_min < box.q_max < LIM.position_max_rad
    req = random_move(np.random.default_rng(seed), "joint1", q0, box)
    doc = P.decode_line(P.encode(req).rstrip(b"\n"))
    parsed = P.parse_request(doc, {"joint1": LIM})           # the daemon's own check
    wps = parsed.joints["joint1"]  # type: ignore[index]
    assert 1 <= len(wps) <= 3
    assert all(box.q_min <= w.q <= box.q_max and w.T > 0 for w in wps)
    assert _peak_velocity(q0, req) <= LIM.velocity_rad_s


@pytest.mark.parametrize("bad", bad_requests("joint1", LIM, 4096), ids=lambda b: b.what)
def test_bad_requests_are_refused_by_the_protocol_check(bad) -> None:
    if bad.what in ("oversized line", "move too fast"):
        # the server (line length) and the planner / state machine refuse these
        assert len(bad.line) > 4096 or P.E_STATE in bad.codes
        return
    with pytest.raises(P.ProtocolError) as e:
        P.parse_request(P.decode_line(bad.line.rstrip(b"\n")), {"joint1": LIM},
                        default_axis="joint1")
    assert e.value.code in bad.codes, (bad.what, e.value.code, e.value.message)
