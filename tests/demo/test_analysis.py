"""The demo's analysis functions on synthetic logs with known answers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.demo.analysis import (
    AlignmentError,
    DriveLog,
    Trace,
    can_trace,
    move_metrics,
    move_start_row,
    residual_ratio,
    state_during,
    sync_offset,
)

DT = 0.0005
Q = 0.318e-3            # N*m: one per mille of 0.318 N*m


def drive_log(n: int, **cols: np.ndarray) -> DriveLog:
    z = np.zeros(n)
    base = {"k": np.arange(n), "t": np.arange(n) * DT, "torque_cmd": z, "motor_q": z,
            "motor_v": z, "link_q": z, "link_tip_acc": z, "position_counts": np.zeros(n, int),
            "state": np.array(["OPERATION_ENABLED"] * n)}
    base.update(cols)
    return DriveLog(**base)


def recording(n: int, **cols: np.ndarray) -> dict[str, np.ndarray]:
    z = np.zeros(n)
    rec = {"k": np.arange(n), "t": np.arange(n) * DT, "q_ref": z, "tau": z, "error": z,
           "fresh": np.ones(n, dtype=np.int8), "state": np.full(n, 2, dtype=np.int32)}
    rec.update(cols)
    return rec


@pytest.mark.parametrize("shift", [0, 3, -2])
def test_sync_offset_finds_the_shift_through_torque_quantisation(shift: int) -> None:
    rng = np.random.default_rng(1)
    n = 3000
    tau = np.zeros(n)
    tau[500:1500] = rng.uniform(-0.9, 0.9, 1000)        # a move among long idle stretches
    applied = np.round(tau / Q) * Q                     # what the drive applies (per mille)
    # drive SYNC k carries recording row k - shift
    k = np.arange(n + 10)
    drive_tau = np.zeros(n + 10)
    rows = k - shift
    ok = (rows >= 0) & (rows < n)
    drive_tau[ok] = applied[rows[ok]]
    off, worst = sync_offset(tau, k, drive_tau, Q)
    assert off == shift
    assert worst <= Q / 2 + 1e-12


def test_sync_offset_prefers_no_shift_when_nothing_moved() -> None:
    off, worst = sync_offset(np.zeros(100), np.arange(100), np.zeros(100), Q)
    assert (off, worst) == (0, 0.0)


def test_sync_offset_empty_log() -> None:
    with pytest.raises(AlignmentError, match="empty"):
        sync_offset(np.zeros(5), np.zeros(0, dtype=int), np.zeros(0), Q)


def test_move_start_row() -> None:
    t = np.array([0.0, 0.0005, 0.0015, 0.002])          # a skipped deadline at 0.001
    assert move_start_row(t, 0.001) == 2
    assert move_start_row(t, 0.0005) == 1
    with pytest.raises(AlignmentError, match="before the move start"):
        move_start_row(t, 0.01)


def test_residual_metrics_of_a_known_sinusoid() -> None:
    # tip acceleration A sin(2 pi f t) from 0.82 s on (an integer number of periods in the
    # 1.18 s window: RMS = A / sqrt 2, peak = A), a constant tracking error of 0.01 rad
    n = 4000
    t = np.arange(n) * DT
    A, f = 3.0, 50.0
    acc = np.where(t >= 0.82, A * np.sin(2 * np.pi * f * (t - 0.82)), 7.0)
    ref = np.linspace(0.0, 162.0, n)
    tr = Trace(dt=DT, t=t, ref=ref, load=ref - 0.01, motor_q=ref, tip_acc=acc,
               torque=np.where(t < 0.1, -0.5, 0.2), target=162.0 + 1e-3)
    m = move_metrics(tr)
    assert m["residual_accel_rms"] == pytest.approx(A / math.sqrt(2), rel=1e-9)
    assert m["residual_accel_peak"] == pytest.approx(A, rel=1e-3)
    assert m["tracking_rms"] == pytest.approx(0.01)
    assert m["tracking_max"] == pytest.approx(0.01)
    assert m["max_abs_torque"] == 0.5
    assert m["final_error"] == pytest.approx(1e-3 + 162.0 - ref[-1])
    assert residual_ratio({"residual_accel_rms": 2.0}, {"residual_accel_rms": 0.5}) == 4.0


def test_can_trace_pairs_recording_rows_with_drive_syncs() -> None:
    n, off, row = 6000, 2, 1000
    # drive: link angle and tip acceleration known functions of the SYNC number k
    k = np.arange(n + off)
    link = 1e-3 * k
    acc = np.sin(0.01 * k)
    drv = drive_log(n + off, link_q=link, link_tip_acc=acc, motor_q=80 * link,
                    torque_cmd=0.1 * np.ones(n + off))
    # recording: two deadlines skipped after row 1500 (control time jumps), one stale tick
    kk = np.arange(n) + np.where(np.arange(n) > 1500, 2, 0)
    fresh = np.ones(n, dtype=np.int8)
    fresh[1200] = 0
    rec = recording(n, k=kk, t=kk * DT, q_ref=np.arange(n) * 0.5, fresh=fresh)
    tr = can_trace(rec, drv, off, row, gear=80.0, dt=DT, target=1.0, span=2.0)
    j = np.arange(4000)
    assert np.allclose(tr.t, j * DT)
    assert np.allclose(tr.ref, (row + j) * 0.5)
    assert np.allclose(tr.load, 80 * 1e-3 * (row + j + off))
    assert np.allclose(tr.tip_acc, np.sin(0.01 * (row + j + off)))
    assert tr.skipped == 2 and tr.skipped_at.tolist() == [501, 501]
    assert tr.stale == 1 and tr.stale_at.tolist() == [200]
    m = move_metrics(tr)
    assert m["skipped_deadlines"] == 2 and m["stale_feedback"] == 1
    assert m["glitches_in_window"] == 0            # both before 0.82 s


def test_can_trace_refuses_a_short_drive_log() -> None:
    drv = drive_log(1500)
    rec = recording(5000)
    with pytest.raises(AlignmentError, match="drive log covers only"):
        can_trace(rec, drv, 0, 1000, gear=80.0, dt=DT, target=0.0)


def test_state_during() -> None:
    st = np.full(100, 2, dtype=np.int32)
    st[10:20] = 1                                      # ENABLED in mid-move
    rec = recording(100, state=st)
    assert state_during(rec, 5, 40 * DT) == {"ENABLED": 10, "MOVING": 25}
