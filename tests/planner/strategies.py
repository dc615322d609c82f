"""Hypothesis strategies for waypoint streams."""
from __future__ import annotations

from hypothesis import strategies as st

from servo_rt.planner import Waypoint

finite = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False, allow_infinity=False)
durations = st.floats(min_value=0.05, max_value=2.0, allow_nan=False)


@st.composite
def regular(draw, T=True):
    return Waypoint(draw(finite), draw(finite), draw(finite), draw(finite),
                    draw(durations) if T else None)


@st.composite
def singular(draw, T=True):
    return Waypoint(draw(finite), None, None, None, draw(durations) if T else None)


@st.composite
def streams(draw, min_size=2, max_size=10, p_singular=0.5):
    n = draw(st.integers(min_size, max_size))
    wps = [draw(regular())]
    for i in range(1, n):
        last = i == n - 1
        if draw(st.floats(0, 1)) < p_singular:
            wps.append(draw(singular(T=not last)))
        else:
            wps.append(draw(regular(T=not last)))
    return wps
