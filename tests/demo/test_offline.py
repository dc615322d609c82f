"""The offline session against servo_rt.sim.simulate (independent chunking and indexing)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from servo_rt.core import Axis
from servo_rt.daemon.runtime import feedforward_of
from servo_rt.demo.analysis import move_metrics
from servo_rt.demo.moves import SEPTIC_BACK, TRAPEZOID
from servo_rt.demo.offline import setup_from_files, simulate_session
from servo_rt.demo.session import data_file
from servo_rt.drive.config import DriveConfig
from servo_rt.drive.process import make_plant
from servo_rt.sim import simulate


def setup(quantum: bool = True):
    s = setup_from_files(data_file("axis-sim.toml"), data_file("plant-sim.toml"))
    return s if quantum else dataclasses.replace(s, tau_quantum=0.0)


def test_one_move_equals_simulate_with_delay_and_reference_one_period_ahead() -> None:
    s = setup(quantum=False)
    dt = s.period
    start = 0.02
    (ours,) = simulate_session(s, [TRAPEZOID], [start], 2.0)
    # reference: the library simulator, delay 1, the table moved one period earlier (the
    # daemon's tick i sees the reference at its own time and the state one period old)
    plant = make_plant(DriveConfig.load(data_file("plant-sim.toml"))).plant
    ax = s.axis
    axis = Axis(ax.pid_params(dt), feedforward_of(ax), ff_enabled=False, ref_mode="load")
    res = simulate(plant, axis, TRAPEZOID.table(0.0, start - dt), start + 2.0 + dt, delay=1)
    r = round(start / dt)
    j = np.arange(r, r + 4000)
    assert np.allclose(ours.ref, res.ref[j - 1, 0], atol=1e-12)
    assert np.allclose(ours.load, res.load_q[j], atol=1e-12)
    assert np.allclose(ours.tip_acc, res.tip_acc[j], atol=1e-9)
    assert np.allclose(ours.torque, res.tau_applied[j], atol=1e-12)


def test_session_residual_ratio_like_the_paper() -> None:
    tr, se = simulate_session(setup(), [TRAPEZOID, SEPTIC_BACK], [0.02, 2.07], 2.0)
    mt, ms = move_metrics(tr), move_metrics(se)
    assert mt["residual_accel_rms"] / ms["residual_accel_rms"] > 100
    assert abs(mt["final_link_error"]) < 1e-3 and abs(ms["final_link_error"]) < 1e-3
    assert se.ref[0] == pytest.approx(162.0) and se.target == 0.0
    # per mille of 0.318 N*m: every applied torque is on the grid
    q = s_quantum = setup().tau_quantum
    assert np.allclose(np.round(tr.torque / q) * q, tr.torque, atol=1e-12) and s_quantum > 0
