"""data/robot6-sim.toml: the daemon configuration of the 6-joint arm, derived from its plant
file. Checked against the physics of each joint, not against copied numbers: the
feed-forward is eq. (13) of the joint's harmonic-drive arm, the PID keeps the sampled loop
stable with the margins it claims on the joint's linear model, and the buses fit."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.bus.plan import check_buses
from servo_rt.daemon.config import load_config
from servo_rt.demo.robot_config import config_text, robot_joints, shipped_paths
from servo_rt.drive.config import PlantFile
from servo_rt.tune.design import closed_loop_poles, margins

PLANT, SHIPPED = shipped_paths()


def test_the_shipped_file_is_the_derivation_of_the_plant_file() -> None:
    assert SHIPPED.read_text() == config_text(PlantFile.load(PLANT)), (
        "regenerate: python -m servo_rt.demo.robot_config > src/servo_rt/data/robot6-sim.toml")


def test_each_joint_is_its_plant_node_seen_from_the_motor() -> None:
    pf = PlantFile.load(PLANT)
    cfg = load_config(SHIPPED)
    joints = {j.name: j for j in robot_joints(pf)}
    assert [a.name for a in cfg.axes] == [n.name for n in pf.nodes]
    for ax in cfg.axes:
        j = joints[ax.name]
        p, d = j.params, j.drive
        n = d.gear_motor_revs / d.gear_shaft_revs
        assert ax.node_id == j.node_id and ax.bus == f"can{j.bus}"
        assert ax.gear_ratio == n and ax.encoder.counts_per_rev == d.encoder_counts
        assert ax.rated_torque_nm == pytest.approx(d.rated_torque_mNm / 1000)
        ff = ax.feedforward
        # eq. (13) in motor coordinates: theta2 = N * link angle
        assert (ff.J1, ff.J2, ff.k, ff.b1, ff.b2) == pytest.approx(
            (p.J_m, p.J_l / n**2, p.K1 / n**2, p.b_m, p.b_l / n**2), rel=1e-12)
        assert ax.limits.torque_nm == p.tau_max
        assert ax.limits.position_max_rad == pytest.approx(math.pi * n)
        # the integrator can hold the joint's largest gravity moment
        assert ax.pid is not None and ax.pid.i_limit >= p.mgl / n


def test_every_pid_is_stable_with_its_margins_on_the_joint_model() -> None:
    cfg = load_config(SHIPPED)
    joints = {j.name: j for j in robot_joints(PlantFile.load(PLANT))}
    for ax in cfg.axes:
        model = joints[ax.name].model
        pid = ax.pid_params(cfg.loop.period_s)
        m = margins(model, pid, delay=1)
        poles = closed_loop_poles(model, pid, delay=1)
        print(f"\n{ax.name}: PM {m.phase_margin_deg:.1f} deg, GM {m.gain_margin_db:.1f} dB, "
              f"largest closed-loop pole |z| {np.max(np.abs(poles)):.5f}")
        assert np.max(np.abs(poles)) < 1.0
        assert m.phase_margin_deg >= 45.0 and m.gain_margin_db >= 6.0


def test_two_joints_per_bus_fit_the_period() -> None:
    cfg = load_config(SHIPPED)
    assert len(cfg.buses) == 3
    assert {b.name: sum(a.bus == b.name for a in cfg.axes) for b in cfg.buses} == \
        {"can0": 2, "can1": 2, "can2": 2}
    check_buses(cfg)        # raises InputError naming the bus that does not fit


def test_settle_time_of_a_trace() -> None:
    """The first instant from which the link stays within SETTLE_TOL of the distance around
    the target: 0 if it always is, inf if it still is not at the window's end (one VM run's
    joint was 0.07 % off at its last sample: an IndexError before)."""
    import math
    from types import SimpleNamespace

    import numpy as np

    from servo_rt.demo.robot import SETTLE_TOL, _settle_time

    t = np.arange(10) * 0.1
    tol = SETTLE_TOL * 50.0
    def trace(err):
        return SimpleNamespace(t=t, load=50.0 + np.asarray(err, float), target=50.0)
    assert _settle_time(trace(np.zeros(10)), 50.0) == 0.0
    assert _settle_time(trace([3 * tol] * 4 + [0.5 * tol] * 6), 50.0) == t[4]
    assert _settle_time(trace([0.0] * 9 + [2 * tol]), 50.0) == math.inf
    assert _settle_time(trace([2 * tol] * 10), 50.0) == math.inf
