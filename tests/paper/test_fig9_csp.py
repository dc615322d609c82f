"""fig9 with the position/velocity loops in the simulated drive (mode CSP, feed-forward
through 0x60B2 / 0x60B1): the offline drive (servo_rt.drive.loops) IS the C drive cycle's
loop, checked bit for bit against the drive cycle on a socket; the paper's claims hold."""
from __future__ import annotations

import struct
from typing import Any

import numpy as np
import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive.config import DriveConfig, example_plant_config_path
from servo_rt.drive.loops import DriveLoopGains, DriveScaling, run_drive_loops
from servo_rt.paper import fig9

from ..drive.test_drivecycle import CRig, N, _hd_plant, start_and_enable


def test_offline_drive_loops_equal_the_c_drive_cycle() -> None:
    pytest.importorskip("servo_rt.plant")
    from servo_rt.plant import HdArmParams, Plant

    base = DriveConfig.load(example_plant_config_path())
    cfg = DriveConfig(**{**{k: getattr(base, k) for k in (
        "period_us", "rated_torque_mNm", "max_torque_permille", "encoder_counts",
        "gear_motor_revs", "gear_shaft_revs")}, "csp_kp": 0.55, "csp_kd": 0.0061,
        "csp_tn": 0.08, "sync_timeout_us": 0, "plant": base.plant})
    n = 600
    dt = cfg.period_us * 1e-6
    rpc = 2 * np.pi / cfg.encoder_counts
    t = np.arange(n) * dt
    q = 40.0 * (1 - np.cos(np.pi * np.minimum(t / 0.2, 1.0)))      # rad, motor side
    v = np.gradient(q, dt)
    tau_ff = 0.05 * np.sin(2 * np.pi * 5 * t)                        # N*m
    r = CRig(cfg, _hd_plant(cfg))
    try:
        r.rx(0x600 + N, f.sdo_initiate_download(0x6060, 0, b"\x08"))
        start_and_enable(r)                  # the enabling SYNC steps with the targets at 0
        for k in range(1, n):
            r.rx(0x600 + N, f.sdo_initiate_download(0x60B1, 0, struct.pack(
                "<i", round(v[k] / rpc))))
            r.rx(0x201, struct.pack("<Hh", 0x0F, 0))
            r.rx(0x301, struct.pack("<ih", round(q[k] / rpc),
                                    round(tau_ff[k] * 1000 / (cfg.rated_torque_mNm / 1000))))
            r.sync()
        r.finish()
    finally:
        r.close()
    c_tau = np.array([x.torque_cmd for x in r.records if x.state == "OPERATION_ENABLED"])
    plant = Plant(HdArmParams(**{**HdArmParams().as_dict(), "N": 80.0, "enc_counts": 65536}),
                  int(base.plant.get("substeps", 4)))
    q0, v0, f0 = (np.concatenate([[0.0], x[1:]]) for x in (q, v, tau_ff))
    run = run_drive_loops(plant, 8, DriveLoopGains(0.55, 0.0061, 0.08),
                          DriveScaling(cfg.encoder_counts, cfg.rated_torque_mNm / 1000,
                                       cfg.max_torque_permille), dt, q0, v0, f0)
    assert len(c_tau) == n
    assert np.array_equal(c_tau, run.tau)               # bit for bit
    # at rest 0.1 s after the move: within twice the Coulomb friction over the stiffness
    assert run.motor_q[-1] == pytest.approx(q[-1], abs=2 * plant.params.tc_m / 0.55)


@pytest.fixture(scope="module")
def data(tmp_path_factory: Any) -> dict[str, Any]:
    return fig9.run(None, plots=False)


def test_csp_rows_reproduce_the_paper_claim_with_the_loops_in_the_drive(data: Any) -> None:
    trap = data["csp_trapezoid_vff"]["residual_accel_rms"]
    assert trap / data["csp_septic_ff"]["residual_accel_rms"] > 20
    # the feed-forward through 0x60B2 cuts the tracking error as it does in CST
    assert data["csp_septic_ff"]["tracking_rms"] < data["csp_septic_vff"]["tracking_rms"] / 3
    # without the reference velocity in 0x60B1 the cascade lags by kd / kp * v
    g = data["setup"]["drive_loops"]
    t = np.linspace(0.0, fig9.MOVE_TIME, 2001)
    v_peak = float(np.max(fig9.septic_table().evaluate(t)[:, 1]))     # rad/s, motor side
    assert data["csp_septic"]["tracking_max"] == pytest.approx(g["kd"] / g["kp"] * v_peak,
                                                                rel=0.25)


def test_same_loop_rule_in_the_drive_and_in_servo_rt_gives_the_same_arm(data: Any) -> None:
    """The drive's cascade with 0x60B1 is fig9's PID (same kp, kd, integral) moved into the
    drive: the same tracking and residual vibration within a few per cent."""
    for csp, cst in fig9.CSP_VERSUS.items():
        if csp in ("csp_trapezoid", "csp_septic"):
            continue
        a, b = data[csp], data[cst]
        assert a["tracking_rms"] == pytest.approx(b["tracking_rms"], rel=0.1), csp
        assert a["residual_accel_rms"] == pytest.approx(b["residual_accel_rms"], rel=0.1), csp
