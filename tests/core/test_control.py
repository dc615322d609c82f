"""Feed-forward against the physics of the two-mass model, and the PID's documented behaviour."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from servo_rt.core import Axis, FeedForward, PidParams
from servo_rt.errors import InputError
from servo_rt.planner import Waypoint, plan_septic
from servo_rt.planner.csvio import read_waypoints

pos = st.floats(min_value=1e-3, max_value=1.0)
damp = st.floats(min_value=0.0, max_value=0.5)


def drive_open_loop(J1, J2, b1, b2, k, tau_of_t, table):
    """Integrate eq. (13) with tau(t) from a consistent initial state (scipy, tight tolerances)."""
    r0 = table.evaluate(np.array([table.t_start]))[0]
    th2, w2 = r0[0], r0[1]
    th1 = th2 + (J2 * r0[2] + b2 * r0[1]) / k
    w1 = w2 + (J2 * r0[3] + b2 * r0[2]) / k

    def f(t, y):
        x1, v1, x2, v2 = y
        tau = tau_of_t(t)
        return [v1, (tau - b1 * v1 - k * (x1 - x2)) / J1, v2, (-b2 * v2 + k * (x1 - x2)) / J2]

    t_eval = np.linspace(table.t_start, table.t_end, 801)
    sol = solve_ivp(f, (table.t_start, table.t_end), [th1, w1, th2, w2], method="DOP853",
                    t_eval=t_eval, rtol=1e-11, atol=1e-13, max_step=table.T.min() / 20)
    return t_eval, sol.y[2]


def c_feedforward(ff: FeedForward, table, q0: float):
    """tau_ff(t) computed by the C tick (PID gains zero, so tau == tau_ff)."""
    def tau(t: float) -> float:
        ax = Axis(PidParams(kp=0.0), ff, q0=q0)
        ax.push(table)
        return ax.tick(t, 0.0).tau_ff
    return tau


@settings(max_examples=8)
@given(pos, pos, damp, damp, st.floats(5.0, 500.0))
def test_feedforward_makes_the_load_follow_the_trajectory(J1, J2, b1, b2, k) -> None:
    table = plan_septic(read_waypoints("examples/paper-nine-points.csv")[""][:5])
    ff = FeedForward.from_physical(J1, J2, b1, b2, k)
    t, theta2 = drive_open_loop(J1, J2, b1, b2, k, lambda t: float(ff.torque(
        table.evaluate(np.array([t]))[0])), table)
    ref = table.evaluate(t)[:, 0]
    assert np.abs(theta2 - ref).max() <= 1e-6 * np.abs(ref).max()


def test_feedforward_torque_from_c_equals_numpy_and_follows() -> None:
    J1, J2, b1, b2, k = 0.02, 0.1, 0.05, 0.2, 40.0
    table = plan_septic([Waypoint(0, 0, 0, 0, 0.7), Waypoint(1.0, None, None, None, 0.4),
                         Waypoint(1.5, 0, 0, 0)])
    ff = FeedForward.from_physical(J1, J2, b1, b2, k)
    tau_c = c_feedforward(ff, table, 0.0)
    for t in np.linspace(0, table.t_end * 0.999, 17):
        want = float(ff.torque(table.evaluate(np.array([t]))[0]))
        assert tau_c(float(t)) == pytest.approx(want, rel=1e-12, abs=1e-15)
    t, theta2 = drive_open_loop(J1, J2, b1, b2, k, lambda t: float(ff.torque(
        table.evaluate(np.array([t]))[0])), table)
    assert np.abs(theta2 - table.evaluate(t)[:, 0]).max() <= 1e-6


def test_the_papers_printed_a3_does_not_make_the_load_follow() -> None:
    """Eq. (15) prints a3 = J1*b1 + J2*b2; with b1 != b2 the load then misses the trajectory."""
    J1, J2, b1, b2, k = 0.05, 0.2, 0.0, 0.4, 30.0
    table = plan_septic(read_waypoints("examples/paper-nine-points.csv")[""])
    ours = FeedForward.from_physical(J1, J2, b1, b2, k)
    a4, _, a2, a1, _ = ours.coefficients
    printed = FeedForward.from_gains(a4, J1 * b1 + J2 * b2, a2, a1, k)
    errs = []
    for ff in (ours, printed):
        t, th2 = drive_open_loop(J1, J2, b1, b2, k, lambda t, ff=ff: float(ff.torque(
            table.evaluate(np.array([t]))[0])), table)
        errs.append(np.abs(th2 - table.evaluate(t)[:, 0]).max())
    assert errs[0] < 1e-7 and errs[1] > 1e-4


def test_feedforward_rejects_bad_parameters() -> None:
    with pytest.raises(InputError, match="J2"):
        FeedForward.from_physical(1.0, 0.0, 0.0, 0.0, 1.0)
    with pytest.raises(InputError, match="b1"):
        FeedForward.from_physical(1.0, 1.0, -1.0, 0.0, 1.0)
    with pytest.raises(InputError, match="k"):
        FeedForward.from_physical(1.0, 1.0, 0.0, 0.0, math.nan)


def hold_axis(pid: PidParams) -> Axis:
    return Axis(pid, q0=0.0)  # empty queue: reference 0 rad held


def test_pid_proportional_and_derivative_filter_closed_form() -> None:
    dt, d_tau, kd = 0.0005, 0.002, 0.3
    ax = hold_axis(PidParams(kp=2.0, kd=kd, d_tau=d_tau, dt=dt))
    first = ax.tick(0.0, 0.0)
    assert first.tau == 0.0
    r = ax.tick(dt, -0.01)  # error steps from 0 to +0.01 rad
    alpha = dt / (d_tau + dt)
    assert r.tau_p == pytest.approx(0.02)
    assert r.tau_d == pytest.approx(kd * alpha * 0.01 / dt, rel=1e-12)
    for n in range(2, 20):  # constant error afterwards: geometric decay of the filtered rate
        r = ax.tick(n * dt, -0.01)
        assert r.tau_d == pytest.approx(kd * alpha * (1 - alpha) ** (n - 1) * 0.01 / dt, rel=1e-9)


def test_pid_integrator_clamp_and_anti_windup() -> None:
    dt = 0.001
    ax = hold_axis(PidParams(kp=0.0, ki=10.0, i_limit=0.5, out_limit=10.0, dt=dt))
    integ = 0.0
    for n in range(300):
        r = ax.tick(n * dt, -0.2)
        integ = min(integ + 10.0 * 0.2 * dt, 0.5)
        assert r.tau_i == pytest.approx(integ, rel=1e-12)
    assert r.tau_i == pytest.approx(0.5)  # clamped
    # saturated output: the integrator stops growing in the direction of the error
    ax = hold_axis(PidParams(kp=100.0, ki=10.0, i_limit=5.0, out_limit=1.0, dt=dt))
    for n in range(50):
        r = ax.tick(n * dt, -0.2)  # P alone asks for 20 N*m
        assert r.saturated and r.tau == 1.0
    assert r.tau_i == 0.0
    r = ax.tick(0.05, -0.001)  # small error, output inside the limit: integrating again
    assert not r.saturated
    assert r.tau_i == pytest.approx(10.0 * 0.001 * dt, rel=1e-12)
    assert r.tau == pytest.approx(100.0 * 0.001 + 10.0 * 0.001 * dt, rel=1e-12)


def test_pid_rejects_bad_parameters() -> None:
    with pytest.raises(InputError, match="pid.kp"):
        PidParams(kp=-1.0)
    with pytest.raises(InputError, match="pid.dt"):
        PidParams(kp=1.0, dt=0.0)
    with pytest.raises(InputError, match="pid.out_limit"):
        PidParams(kp=1.0, out_limit=0.0)
