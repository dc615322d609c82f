"""Input shapers against their definition."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.errors import InputError
from servo_rt.planner import trapezoid_from_times
from servo_rt.shaping import residual_amplitude, shape, zv, zvd


def test_shaped_table_is_the_weighted_sum_of_delayed_moves():
    trap = trapezoid_from_times(0.0, 20000.0, 0.01, 0.8, 0.01)
    s = zvd(2 * math.pi * 20, 0.2)
    shaped = shape(trap, s)
    t = np.random.default_rng(1).uniform(0, shaped.t_end + 0.1, 2000)

    def q(tt):  # plain closed form of the trapezoid, not the segment evaluator
        a, ta, tc = 20000.0, 0.01, 0.8
        vm = a * ta
        tt = np.clip(tt, 0, 2 * ta + tc)
        return np.where(tt < ta, 0.5 * a * tt**2,
                        np.where(tt < ta + tc, 0.5 * a * ta**2 + vm * (tt - ta),
                                 162.0 - 0.5 * a * (2 * ta + tc - tt) ** 2))

    want = sum(a * q(t - d) for a, d in zip(s.amplitudes, s.times))
    np.testing.assert_allclose(shaped.evaluate(t)[:, 0], want, atol=1e-9)
    assert shaped.t_end == pytest.approx(trap.t_end + s.duration)


@pytest.mark.parametrize("zeta", [0.0, 0.05, 0.4])
def test_zv_cancels_its_mode_and_zvd_is_robust(zeta):
    wn = 2 * math.pi * 20
    assert residual_amplitude(zv(wn, zeta), wn, zeta) < 1e-12
    assert residual_amplitude(zvd(wn, zeta), wn, zeta) < 1e-12
    for err in (0.9, 1.1):
        assert residual_amplitude(zvd(wn, zeta), err * wn, zeta) < \
            0.35 * residual_amplitude(zv(wn, zeta), err * wn, zeta)
    wd = wn * math.sqrt(1 - zeta**2)
    assert zv(wn, zeta).duration == pytest.approx(math.pi / wd)
    assert zvd(wn, zeta).duration == pytest.approx(2 * math.pi / wd)
    assert sum(zvd(wn, zeta).amplitudes) == pytest.approx(1.0)


def test_shaper_rejects_bad_mode():
    with pytest.raises(InputError, match="damping"):
        zv(10.0, 1.5)
    with pytest.raises(InputError, match="frequency"):
        zvd(-1.0)
