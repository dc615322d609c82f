"""PVT and trapezoid baselines, and the paper's u-coefficients."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from scipy.interpolate import CubicHermiteSpline

from servo_rt.errors import InputError
from servo_rt.planner import (
    Waypoint,
    from_paper_u,
    plan_pvt,
    septic,
    trapezoid_from_limits,
    trapezoid_from_times,
)
from servo_rt.planner.pvt import pvt_velocities

from .strategies import streams


@given(streams(min_size=3, max_size=10))
def test_pvt_is_scipy_cubic_hermite(wps: list[Waypoint]) -> None:
    table = plan_pvt(wps)
    v = pvt_velocities(wps)
    knots = table.knots
    spline = CubicHermiteSpline(knots, [w.q for w in wps], v)
    t = np.linspace(knots[0], knots[-1] * (1 - 1e-12), 301)
    got = table.evaluate(t)
    for n in range(3):
        ref = spline(t, nu=n)
        assert np.allclose(got[:, n], ref, rtol=1e-9, atol=1e-9 * max(1, np.abs(ref).max()))


def test_pvt_singular_velocity_is_the_parabola_slope() -> None:
    wps = [Waypoint(0, 0, 0, 0, 0.3), Waypoint(1.0, None, None, None, 0.9), Waypoint(1.5, 0, 0, 0)]
    v = pvt_velocities(wps)
    coeffs = np.polyfit([0.0, 0.3, 1.2], [0.0, 1.0, 1.5], 2)
    assert v[1] == pytest.approx(np.polyval(np.polyder(coeffs), 0.3), rel=1e-12)


def test_paper_trapezoid_moves_162_rad_in_0_82_s() -> None:
    tab = trapezoid_from_times(0.0, 20000.0, 0.01, 0.8, 0.01)
    assert tab.t_end == pytest.approx(0.82)
    end = tab.end_state()
    assert end[0] == pytest.approx(162.0, rel=1e-12) and abs(end[1]) < 1e-9
    t = tab.sample_times(0.0005)
    st = tab.evaluate(t)
    assert st[:, 1].max() == pytest.approx(200.0)
    assert np.abs(st[:, 2]).max() == pytest.approx(20000.0)
    assert np.all(np.diff(st[:, 0]) >= -1e-12)


def test_trapezoid_from_limits_triangle_and_cruise() -> None:
    tri = trapezoid_from_limits(0.0, 1.0, v_max=100.0, a_max=4.0)
    assert len(tri) == 2 and tri.t_end == pytest.approx(1.0)  # 2*sqrt(1/4)
    trap = trapezoid_from_limits(1.0, -9.0, v_max=2.0, a_max=4.0)
    assert trap.end_state()[0] == pytest.approx(-9.0)
    assert trap.t_end == pytest.approx(10.0 / 2.0 + 2.0 / 4.0)
    with pytest.raises(InputError, match="a_max"):
        trapezoid_from_limits(0, 1, 1.0, 0.0)


def test_paper_septic_coefficients_are_the_rest_to_rest_septic() -> None:
    cu = [162, 0, 0, 0, -5670, 13608, -11340, 3240]
    cx = from_paper_u(cu)
    assert np.allclose(cx, septic(0.82, 0, 0, 0, 0, 162, 0, 0, 0), atol=1e-9)
