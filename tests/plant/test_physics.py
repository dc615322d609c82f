"""Physics of the C plant models against independent references (closed forms, catalogue
formulae, the equations of motion)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.core import FeedForward
from servo_rt.planner import SegmentTable, from_paper_u, plan_septic
from servo_rt.planner.waypoints import Waypoint
from servo_rt.plant import HdArmParams, Plant, SpongParams, TwoMassParams, hd_spring_torque

UNDAMPED = TwoMassParams(J1=9.21e-6, J2=2.57e-5, b1=0.0, b2=0.0, k=0.734)


def free_run(params, x0, dt, n, substeps=4):
    pl = Plant(params, substeps)
    pl.set_state(x0)
    return pl, pl.run_torque(np.zeros(n), dt)


# ---- energy ----------------------------------------------------------------------------
def test_undamped_two_mass_conserves_energy_to_rk4_accuracy():
    p = UNDAMPED
    drifts = []
    for substeps in (2, 4):
        pl = Plant(p, substeps)
        pl.set_state([0.01, 0.0, -0.005, 0.0])  # all the energy in the mode
        e0 = pl.energy()
        pl.run_torque(np.zeros(2000), 0.0005)  # 1 s, ~52 periods of the 52 Hz mode
        drifts.append(abs(pl.energy() - e0) / e0)
    # RK4 on an oscillator loses (w h)^6 / 72 of its energy per step: relative drift ~ h^5
    w = p.first_mode
    h = 0.0005 / 4
    predicted = 2000 * 4 * (w * h) ** 6 / 72
    assert drifts[1] < 1e-6
    assert drifts[1] == pytest.approx(predicted, rel=0.2)
    assert 24 < drifts[0] / drifts[1] < 40  # 2^5 = 32


def test_hd_arm_without_losses_conserves_energy_across_the_stiffness_kinks():
    p = HdArmParams(b_m=0.0, tc_m=0.0, c_hd=0.0, b_l=0.0, enc_counts=0.0)
    pl = Plant(p, 8)
    # twist of ~3x phi at T2: the oscillation sweeps all three slopes
    phi = 3 * p.twist_at(p.T2)
    pl.set_state([p.N * phi, 0.0, 0.0, 0.0])
    e0 = pl.energy()
    assert e0 == pytest.approx(
        math.fsum(hd_spring_torque(p, s) * phi / 20000 for s in (np.arange(20000) + 0.5)
                  * phi / 20000), rel=1e-6)
    pl.run_torque(np.zeros(1000), 0.0005)
    assert abs(pl.energy() - e0) / e0 < 1e-5


def test_energy_balance_with_torque_and_damping():
    """Work in = energy change + dissipation (independent bookkeeping in Python)."""
    p = TwoMassParams(J1=1e-5, J2=3e-5, b1=2e-5, b2=1e-5, k=0.7)
    pl = Plant(p, 1)
    dt = 2e-6
    tau = 0.01 * np.sin(2 * np.pi * 30 * dt * np.arange(20000))
    xs = pl.run_torque(tau, dt)
    w1, w2 = xs[:, 1], xs[:, 3]
    mid1, mid2 = 0.5 * (w1[1:] + w1[:-1]), 0.5 * (w2[1:] + w2[:-1])
    work = np.sum(tau * mid1 * dt)
    loss = np.sum((p.b1 * mid1**2 + p.b2 * mid2**2) * dt)
    assert pl.energy() == pytest.approx(work - loss, rel=1e-5, abs=1e-12)


# ---- modes ------------------------------------------------------------------------------
def crossing_frequency(t, y):
    """Frequency (Hz) from linearly interpolated zero crossings."""
    idx = np.where(np.signbit(y[:-1]) != np.signbit(y[1:]))[0]
    tc = t[idx] - y[idx] * (t[idx + 1] - t[idx]) / (y[idx + 1] - y[idx])
    return (len(tc) - 1) / 2 / (tc[-1] - tc[0])


def test_two_mass_first_mode_matches_closed_form():
    p = UNDAMPED
    dt = 0.0005
    _, xs = free_run(p, [0.02, 0.0, 0.0, 0.0], dt, 2000)
    t = dt * np.arange(len(xs))
    f = crossing_frequency(t, xs[:, 0] - xs[:, 2])
    assert f == pytest.approx(math.sqrt(p.k * (1 / p.J1 + 1 / p.J2)) / (2 * math.pi), rel=1e-4)
    # the FFT of the twist peaks at the same mode (resolution 0.5 Hz)
    spec = np.abs(np.fft.rfft(xs[:, 0] - xs[:, 2]))
    freqs = np.fft.rfftfreq(len(xs), dt)
    assert abs(freqs[np.argmax(spec)] - f) < 0.5


def test_hd_arm_small_twist_mode_matches_its_two_mass_reduction():
    p = HdArmParams(b_m=0.0, tc_m=0.0, c_hd=0.0, enc_counts=0.0)
    phi = 0.5 * p.T1 / p.K1  # stays in the K1 region
    dt = 0.0005
    _, xs = free_run(p, [p.N * phi, 0.0, 0.0, 0.0], dt, 2000)
    t = dt * np.arange(len(xs))
    f = crossing_frequency(t, xs[:, 0] / p.N - xs[:, 2])
    tm = p.two_mass()
    assert f == pytest.approx(tm.first_mode / (2 * math.pi), rel=1e-4)
    assert 40 < f < 60


def test_spong_small_oscillation_without_gravity():
    p = SpongParams(mgl=0.0)
    dt = 0.0005
    _, xs = free_run(p, [0.01, 0.0, 0.0, 0.0], dt, 4000)
    t = dt * np.arange(len(xs))
    f = crossing_frequency(t, xs[:, 0] - xs[:, 2])
    assert f == pytest.approx(p.first_mode / (2 * math.pi), rel=1e-5)


def test_spong_gravity_pendulum_small_angle():
    """Very stiff joint: the link swings like a pendulum, omega^2 = mgl / (D + J)."""
    p = SpongParams(k=1e4)
    dt = 0.0005
    _, xs = free_run(p, [0.01, 0.0, 0.01, 0.0], dt, 8000, substeps=8)
    t = dt * np.arange(len(xs))
    f = crossing_frequency(t, xs[:, 2])
    assert f == pytest.approx(math.sqrt(p.mgl / (p.D + p.J)) / (2 * math.pi), rel=2e-3)


# ---- stiffness curve -----------------------------------------------------------------------
@pytest.mark.parametrize("link_torque", [0.5, 1.9, 3.0, 6.8, 12.0, 30.0])
def test_static_windup_follows_the_catalogue_curve(link_torque):
    """Link blocked (huge inertia), constant motor torque: the twist settles where the
    catalogue's three-slope formula puts it (theta = T/K1, T1/K1 + (T-T1)/K2, ...)."""
    p = HdArmParams(J_l=1e9, tc_m=0.0, b_m=0.0, c_hd=40.0, enc_counts=0.0)
    pl = Plant(p, 4)
    pl.run_torque(np.full(600, link_torque / p.N), 0.0005)
    m = pl.measure()
    assert abs(m.motor_v / p.N - m.link_v) < 1e-12  # settled: the twist no longer changes
    assert m.twist == pytest.approx(p.twist_at(link_torque), rel=1e-7)
    assert m.shaft_torque == pytest.approx(link_torque, rel=1e-7)


@settings(max_examples=200, deadline=None)
@given(st.floats(-60.0, 60.0))
def test_spring_curve_inverts_the_catalogue_twist(torque):
    p = HdArmParams()
    assert hd_spring_torque(p, p.twist_at(torque)) == pytest.approx(torque, rel=1e-12,
                                                                    abs=1e-12)


def test_torque_limit_is_applied():
    p = HdArmParams()
    pl = Plant(p, 4)
    pl.step(5.0, 0.0005)
    assert pl.cdata.tau == p.tau_max
    pl.step(-5.0, 0.0005)
    assert pl.cdata.tau == -p.tau_max


def test_encoder_quantises_down_to_counts():
    p = HdArmParams(enc_counts=1000.0)
    pl = Plant(p)
    q = 2 * math.pi / 1000
    for x in (0.0, 0.4 * q, 1.0 * q + 1e-12, -0.3 * q, 7.9 * q):
        pl.set_state([x, 0.0, 0.0, 0.0])
        assert pl.measure().motor_q == pytest.approx(math.floor(x / q + 1e-9) * q, abs=1e-15)
        assert pl.measure().motor_q_true == x


def test_tip_accelerometer_is_radius_times_link_acceleration():
    p = HdArmParams()
    pl = Plant(p)
    pl.set_state([p.N * 1e-3, 0.0, 0.0, 0.0])
    m = pl.measure()
    assert m.link_acc == pytest.approx(hd_spring_torque(p, 1e-3) / p.J_l)
    assert m.tip_acc == pytest.approx(p.r_acc * m.link_acc)


# ---- feed-forward drives the load along the reference ------------------------------------
def _ff_open_loop(table, params, dt):
    ff = FeedForward.from_physical(params.J1, params.J2, params.b1, params.b2, params.k)
    pl = Plant(params, 1)
    ref0 = table.evaluate(table.t_start)[0]
    r2, r1 = ff.motor_shift
    # consistent initial state: theta1 = theta2 + r2 a + r1 v, omega1 = v + r2 j + r1 a
    pl.set_state([ref0[0] + r2 * ref0[2] + r1 * ref0[1], ref0[1] + r2 * ref0[3] + r1 * ref0[2],
                  ref0[0], ref0[1]])
    n = round((table.t_end - table.t_start) / dt)
    t_mid = table.t_start + dt * (np.arange(n) + 0.5)
    tau = ff.torque(table.evaluate(t_mid))  # midpoint hold: second order in dt
    xs = pl.run_torque(tau, dt)
    t = table.t_start + dt * np.arange(n + 1)
    return np.max(np.abs(xs[:, 2] - table.evaluate(t)[:, 0]))


def test_feedforward_drives_open_loop_two_mass_along_septic():
    params = TwoMassParams(b1=3e-5, b2=2e-6)  # the HD arm's reduction, some load damping
    sep = SegmentTable.from_rows([(0.0, 0.82, from_paper_u([162, 0, 0, 0, -5670, 13608,
                                                            -11340, 3240]), 7, 0)])
    e1 = _ff_open_loop(sep, params, 2e-5)
    e2 = _ff_open_loop(sep, params, 1e-5)
    assert e1 < 1e-6 * 162
    assert 3.0 < e1 / e2 < 5.0  # second order: the torque hold, RK4 is far below


def test_feedforward_with_papers_wrong_a3_does_not_track():
    """eq. (15) as printed (a3 = J1 b1 + J2 b2) leaves a tracking error the corrected
    a3 = J1 b2 + J2 b1 does not."""
    p = TwoMassParams(J1=1e-5, J2=3e-5, b1=0.0, b2=3e-5, k=0.7)
    sep = SegmentTable.from_rows([(0.0, 0.82, from_paper_u([162, 0, 0, 0, -5670, 13608,
                                                            -11340, 3240]), 7, 0)])
    good = _ff_open_loop(sep, p, 2e-5)
    a4, a3, a2, a1, k = FeedForward.from_physical(p.J1, p.J2, p.b1, p.b2, p.k).coefficients
    assert a3 == pytest.approx(p.J1 * p.b2 + p.J2 * p.b1)
    wrong = FeedForward.from_gains(a4, p.J1 * p.b1 + p.J2 * p.b2, a2, a1, k)
    pl = Plant(p, 1)
    dt = 2e-5
    n = round(0.82 / dt)
    tau = wrong.torque(sep.evaluate(dt * (np.arange(n) + 0.5)))
    xs = pl.run_torque(tau, dt)
    bad = np.max(np.abs(xs[:, 2] - sep.evaluate(dt * np.arange(n + 1))[:, 0]))
    assert bad > 100 * good


def test_feedforward_tracks_nine_point_septic_plan():
    pts = [(0.0, 0.0, 0.0, 0.0), (0.0041, 0.0327, 0.1963, 0.7854), (0.0573, 0.1963, 0.3927, 0.0),
           (0.2004, 0.3600, 0.1963, -0.7854), (0.3927, 0.3927, 0.0, 0.0),
           (0.5850, 0.3600, -0.1963, -0.7854), (0.7281, 0.1963, -0.3927, 0.0),
           (0.7813, 0.0327, -0.1963, 0.7854), (0.7854, 0.0, 0.0, 0.0)]
    wps = [Waypoint(*p, T=0.5) for p in pts]
    table = plan_septic(wps)
    e = _ff_open_loop(table, SpongParams().two_mass(), 2e-5)
    assert e < 1e-7


# ---- convergence order -----------------------------------------------------------------------
def _final_state(params, substeps, x0, tau):
    pl = Plant(params, substeps)
    pl.set_state(x0)
    return pl.run_torque(tau, 0.0005)[-1]


@pytest.mark.parametrize("params,x0,amp", [
    (TwoMassParams(), [0.05, 0.0, 0.0, 0.0], 0.05),
    (SpongParams(), [0.3, 0.0, 0.5, 0.0], 1.0),
    (HdArmParams(tc_m=0.0, enc_counts=0.0), [0.3 * 80 * 2.0 / 4700, 0.0, 0.0, 0.0], 0.003),
])
def test_halving_the_step_divides_the_error_by_16(params, x0, amp):
    t = 0.0005 * np.arange(400)
    tau = amp * np.sin(2 * np.pi * 7 * t) * (t < 0.1)
    ref = _final_state(params, 64, x0, tau)
    errs = [np.max(np.abs(_final_state(params, s, x0, tau) - ref) / (np.abs(ref) + 1e-3))
            for s in (1, 2, 4)]
    r1, r2 = errs[0] / errs[1], errs[1] / errs[2]
    assert 12 < r1 < 20 and 12 < r2 < 20, (errs, r1, r2)
