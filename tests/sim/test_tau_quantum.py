"""simulate(..., tau_quantum=q): the applied torque rounded to multiples of q, as the simulated
CiA 402 drive rounds its target torque (0x6071, per mille of the rated torque 0x6076)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis, PidParams
from servo_rt.errors import InputError
from servo_rt.paper.fig9 import pid_gains, septic_table, trapezoid_table
from servo_rt.plant import HdArmParams, Plant, TwoMassParams
from servo_rt.sim import simulate

RATED = 0.318                                   # N*m, plant-sim.toml 0x6076 = 318 mN*m
DRIVE = Scaling(65536, 80.0, RATED)             # the drive's own conversion (units.py)


def _drive_torque(tau_cmd: float) -> float:
    """What servo_rt.drive.sim applies for a commanded torque: per mille, back to N*m."""
    return DRIVE.permille_to_torque(DRIVE.torque_to_permille(tau_cmd))


@pytest.mark.parametrize("delay", [0, 1])
def test_applied_torque_is_the_drives_per_mille_rounding(delay):
    p = HdArmParams()
    res = simulate(Plant(p, 4), Axis(pid_gains(p)), septic_table(), 0.3, delay=delay,
                   tau_quantum=RATED / 1000)
    cmd = res.tau if delay == 0 else np.concatenate([[0.0], res.tau[:-1]])
    expect = np.clip([_drive_torque(x) for x in cmd], -p.tau_max, p.tau_max)
    assert np.count_nonzero(res.tau_applied) > 100
    np.testing.assert_allclose(res.tau_applied, expect, rtol=1e-15, atol=1e-18)
    assert np.any(res.tau != res.tau_applied)   # the command itself is left unrounded
    steps = res.tau_applied / (RATED / 1000)
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-9)


def test_trajectory_equals_the_plant_stepped_with_the_rounded_torques():
    """Independent of sim.c: the plant stepped by Python with the drive-rounded commands."""
    p = HdArmParams()
    res = simulate(Plant(p, 4), Axis(pid_gains(p)), trapezoid_table(), 0.2, delay=1,
                   tau_quantum=RATED / 1000)
    plant = Plant(p, 4)
    tau_prev = 0.0
    for i in range(len(res.t)):
        m = plant.measure()
        assert m.motor_q == res.meas[i]
        assert m.link_q == pytest.approx(res.link_q[i], abs=1e-15)
        plant.step(_drive_torque(tau_prev), 0.0005)
        tau_prev = res.tau[i]


def test_zero_quantum_is_the_unrounded_simulation():
    p = HdArmParams()
    a = simulate(Plant(p, 4), Axis(pid_gains(p)), septic_table(), 0.2, delay=1)
    b = simulate(Plant(p, 4), Axis(pid_gains(p)), septic_table(), 0.2, delay=1, tau_quantum=0.0)
    for name in ("tau", "tau_applied", "motor_q", "link_q", "meas"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


@pytest.mark.parametrize("q_hold, expect", [(0.125, 0.0), (0.375, 0.5), (0.625, 0.5),
                                            (-0.375, -0.5), (0.3, 0.25), (0.1, 0.0)])
def test_rounding_to_nearest_ties_to_even_like_python_round(q_hold, expect):
    """kp = 1, plant at 0, hold at q: the first command is exactly q N*m; quantum 0.25 N*m
    (exact in binary): 0.5 and 1.5 quanta are ties, rounded to even as round() does."""
    ax = Axis(PidParams(kp=1.0), q0=q_hold)
    res = simulate(Plant(TwoMassParams(), 1), ax, None, 0.0005, delay=0, tau_quantum=0.25)
    assert res.tau[0] == q_hold
    assert res.tau_applied[0] == expect == round(q_hold / 0.25) * 0.25


@pytest.mark.parametrize("bad", [-1e-3, math.nan, math.inf])
def test_bad_quantum_is_refused(bad):
    with pytest.raises(InputError, match="tau_quantum"):
        simulate(Plant(TwoMassParams()), Axis(PidParams(kp=1.0)), None, 0.01, tau_quantum=bad)
