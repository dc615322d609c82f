"""The C closed loop against the pure-Python reference simulator and closed forms."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.core import Axis, FeedForward, PidParams
from servo_rt.errors import InputError
from servo_rt.paper.fig9 import pid_gains, septic_table, trapezoid_table
from servo_rt.planner import SegmentTable
from servo_rt.plant import HdArmParams, Plant, SpongParams, TwoMassParams
from servo_rt.sim import GravityFF, simulate
from servo_rt.sim.reference import simulate_reference


@pytest.mark.parametrize("delay", [0, 1])
def test_hd_arm_trapezoid_matches_python_reference(delay):
    p = HdArmParams()
    pid = pid_gains(p)
    tab = trapezoid_table()
    res = simulate(Plant(p, 4), Axis(pid), tab, 0.15, delay=delay)
    ref = simulate_reference(p, pid, tab, 0.15, delay=delay)
    np.testing.assert_allclose(res.tau, ref["tau"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.motor_q, ref["motor_q"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.load_q, ref["link_q"], rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(res.meas, ref["meas"])


def test_two_mass_ff_motor_reference_matches_python_reference():
    p = TwoMassParams(b2=1e-6)
    pid = PidParams(kp=0.5, ki=5.0, kd=0.005, d_tau=0.0005, i_limit=0.2, out_limit=0.3)
    ff = FeedForward.from_physical(p.J1, p.J2, p.b1, p.b2, p.k)
    tab = septic_table()
    res = simulate(Plant(p, 4), Axis(pid, ff, ref_mode="motor"), tab, 0.3)
    ref = simulate_reference(p, pid, tab, 0.3, ff=ff.coefficients, r=ff.motor_shift)
    np.testing.assert_allclose(res.tau, ref["tau"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(res.link_q, ref["link_q"], rtol=1e-9, atol=1e-12)


def test_delay_shifts_the_applied_torque_by_one_period():
    p = HdArmParams()
    res = simulate(Plant(p), Axis(pid_gains(p)), trapezoid_table(), 0.05, delay=1)
    assert res.tau_applied[0] == 0.0
    np.testing.assert_array_equal(res.tau_applied[1:], np.clip(res.tau[:-1], -p.tau_max,
                                                               p.tau_max))


def test_chunked_feeding_of_long_tables_equals_one_segment():
    """1500 linear pieces (more than the queue holds) vs the same ramp in one piece."""
    n, T, v = 1500, 0.001, 2.0
    rows = [(i * T, T, [v * i * T, v * T], 1, i) for i in range(n)]
    many = SegmentTable.from_rows(rows)
    one = SegmentTable.from_rows([(0.0, n * T, [0.0, v * n * T], 1, 0)])
    p = TwoMassParams()
    pid = PidParams(kp=0.5, kd=0.005, out_limit=1.0)
    a = simulate(Plant(p), Axis(pid), many, 1.6, delay=1)
    b = simulate(Plant(p), Axis(pid), one, 1.6, delay=1)
    np.testing.assert_allclose(a.ref[:, 0], b.ref[:, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-9)
    assert (a.status[:3000] == 0).all()


def test_spong_gravity_ff_holds_link_exactly_and_pid_alone_sags_by_mgl_sin_over_k():
    p = SpongParams()
    tm = p.two_mass()
    ff = FeedForward.from_physical(tm.J1, tm.J2, tm.b1, tm.b2, tm.k)
    pid = PidParams(kp=20.0, ki=50.0, kd=1.0, d_tau=0.001, i_limit=2.0, out_limit=20.0)
    q1 = 0.7854
    c = np.zeros(8)
    from servo_rt.planner import hermite

    c = hermite(2.0, np.zeros(4), np.array([q1, 0.0, 0.0, 0.0]))
    tab = SegmentTable.from_rows([(0.0, 2.0, c, 7, 0)])
    plant = Plant(p)
    good = simulate(plant, Axis(pid, ff, ref_mode="motor"), tab, 6.0,
                    gravity=GravityFF.for_plant(plant))
    assert abs(good.tracking_error[-1]) < 1e-6
    assert np.max(np.abs(good.tracking_error)) < 1e-4
    bare = simulate(Plant(p), Axis(pid), tab, 6.0)
    # the integrator puts the motor on q1; the link hangs k*(qr - ql) = mgl sin(ql) lower
    ql = bare.link_q[-1]
    assert q1 - ql == pytest.approx(p.mgl * math.sin(ql) / p.k, rel=1e-3)


def test_simulate_rejects_bad_arguments():
    p = TwoMassParams()
    ax = Axis(PidParams(kp=1.0))
    with pytest.raises(InputError, match="duration"):
        simulate(Plant(p), ax, None, -1.0)
    with pytest.raises(InputError, match="delay"):
        simulate(Plant(p), ax, None, 1.0, delay=2)
    with pytest.raises(InputError, match="feedback"):
        simulate(Plant(p), ax, None, 1.0, feedback="tip")
