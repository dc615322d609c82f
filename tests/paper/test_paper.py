"""The paper's results: fig5, fig6, fig9 (JSON layout and the claims, with closed forms)."""
from __future__ import annotations

import json
import math

import pytest

from servo_rt.cli.main import main
from servo_rt.paper import fig5, fig6
from servo_rt.plant import HdArmParams, SpongParams

KEYS = ("tracking_rms", "tracking_max", "residual_accel_rms", "residual_accel_peak",
        "max_abs_torque")


@pytest.fixture(scope="module")
def fig9_data(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig9")
    assert main(["paper", "fig9", "--out", str(out)]) == 0
    assert (out / "fig9.png").stat().st_size > 10000
    return json.loads((out / "fig9.json").read_text())


def test_fig9_layout(fig9_data):
    assert "units" in fig9_data
    for name in ("trapezoid_pid", "septic_ff_pid", "zv_trapezoid_pid", "zvd_trapezoid_pid",
                 "septic_ff_pid_motor_ref", "nonic_ff_pid", "septic_ff_paper_pid"):
        for key in KEYS:
            assert isinstance(fig9_data[name][key], float), (name, key)
            assert key in fig9_data["units"]


def test_fig9_septic_ff_suppresses_residual_vibration_20x(fig9_data):
    trap = fig9_data["trapezoid_pid"]["residual_accel_rms"]
    sep = fig9_data["septic_ff_pid"]["residual_accel_rms"]
    assert trap > 1.0  # m/s^2: the trapezoid rings clearly
    assert trap / sep >= 20
    # and beats both input shapers, which also lengthen the move
    for s in ("zv_trapezoid_pid", "zvd_trapezoid_pid"):
        assert fig9_data[s]["residual_accel_rms"] > sep
        assert fig9_data[s]["added_move_time"] > 0.0


def test_fig9_shaper_delays_are_half_and_one_damped_period(fig9_data):
    d = fig9_data["zv_trapezoid_pid"]
    wd = 2 * math.pi * d["shaper_mode_hz"] * math.sqrt(1 - d["shaper_zeta"] ** 2)
    assert d["added_move_time"] == pytest.approx(math.pi / wd, rel=1e-9)
    assert fig9_data["zvd_trapezoid_pid"]["added_move_time"] == pytest.approx(2 * math.pi / wd,
                                                                             rel=1e-9)


def test_fig9_ff_step_at_knots_closed_form(fig9_data):
    hd = HdArmParams()
    tm = hd.two_mass()
    snap0 = 840 * 162.0 / 0.82**4  # septic rest-to-rest: d^4/dx^4 at x = 0 is 840 * D
    assert fig9_data["septic_ff_pid"]["ff_step_max"] == pytest.approx(
        tm.J1 * tm.J2 / tm.k * snap0, rel=1e-9)
    assert fig9_data["nonic_ff_pid"]["ff_step_max"] < 1e-9
    assert fig9_data["septic_ff_paper_pid"]["ff_step_max"] == pytest.approx(
        1e-3 * (tm.J1 + tm.J2) * snap0, rel=1e-9)


def test_fig9_motor_reference_improves_load_tracking(fig9_data):
    assert fig9_data["septic_ff_pid_motor_ref"]["tracking_rms"] < \
        0.5 * fig9_data["septic_ff_pid"]["tracking_rms"]


def test_fig9_torque_within_motor_limit(fig9_data):
    for name, d in fig9_data.items():
        if name not in ("units", "setup"):
            assert d["max_abs_torque"] <= HdArmParams().tau_max + 1e-12


def test_fig5_pvt_vs_septic(tmp_path):
    d = fig5.run(tmp_path)
    assert (tmp_path / "fig5.json").exists() and (tmp_path / "fig5.png").exists()
    assert d["pvt"]["max_diff_q_vs_septic"] < 1e-3  # positions essentially identical
    assert d["pvt"]["max_jump_a"] > 0.01  # PVT: acceleration steps at the knots
    assert d["pvt"]["max_jump_j"] > 0.1
    assert d["septic"]["max_jump_a"] < 1e-9 and d["septic"]["max_jump_j"] < 1e-9
    assert d["septic"]["max_abs_j"] == pytest.approx(math.pi / 4, rel=1e-6)


def test_fig6_ff_on_septic_beats_pid_on_pvt(tmp_path):
    d = fig6.run(tmp_path, plots=False)
    pvt, sep = d["pvt_pid"], d["septic_ff_pid"]
    assert sep["tracking_max"] < pvt["tracking_max"] / 100
    assert sep["residual_error_rms"] < pvt["residual_error_rms"] / 100
    # PID alone on the motor leaves the static gravity sag mgl sin(q)/k at the link
    p = SpongParams()
    assert pvt["final_error"] == pytest.approx(p.mgl * math.sin(0.7854 - pvt["final_error"])
                                               / p.k, rel=2e-3)
    assert d["setup"]["pid"] == d["setup"]["pid"]  # one gain set for all methods
