"""The simulated drive's own loops (csrc/dloop.c) in CSP, CSV and IP with the offsets 0x60B1 /
0x60B2, and when 0x6061 confirms a mode: physics against closed forms and an independent
numpy recursion of the rigid inertia; the C cycle equals the Python drive bit for bit."""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np
import pytest

from servo_rt.canopen import frames as f
from servo_rt.drive import DriveConfig, RigidInertia

from .test_drivecycle import DT, J, N, assert_same, both, rpdo, start_and_enable

RPC = 2 * math.pi / 16384            # rad per count, the bare drive (motor side)


def loop_cfg(**kw: Any) -> DriveConfig:
    """The bare drive without the wall-time SYNC watchdog (these runs are judged in SYNCs;
    a slow machine must not fault them)."""
    return DriveConfig(sync_timeout_us=0, **kw)


def sdo(r: Any, index: int, sub: int, fmt: str, value: float) -> None:
    r.rx(0x600 + N, f.sdo_initiate_download(index, sub, struct.pack("<" + fmt, value)))


def read(r: Any, index: int, sub: int = 0) -> bytes:
    r.rx(0x600 + N, f.sdo_initiate_upload(index, sub))
    return [d for c, d in r.sent if c == 0x580 + N][-1]


def cycles(r: Any, n: int, cw: int = 0x0F, each: Any = None) -> None:
    for k in range(n):
        if each is not None:
            each(r, k)
        rpdo(r, cw, 0)
        r.sync()


def enable_in(r: Any, mode: int) -> None:
    sdo(r, 0x6060, 0, "b", mode)
    start_and_enable(r)


def rigid_reference(kp: float, kd: float, n: int, q_t: np.ndarray, v_ff: np.ndarray,
                    tau_ff: float, b: float = 0.0) -> np.ndarray:
    """q after each period of J q'' = tau - b q' (exact ZOH, b = 0 here) under the PD law
    tau_k = kp (q_t,k - q_k) + kd (v_ff,k - v_k) + tau_ff, written from the equations."""
    assert b == 0.0
    q = v = 0.0
    out = np.zeros(n)
    for k in range(n):
        tau = kp * (q_t[k] - q) + kd * (v_ff[k] - v) + tau_ff
        q, v = q + v * DT + 0.5 * tau / J * DT * DT, v + tau / J * DT
        out[k] = q
    return out


def test_csp_with_offsets_follows_the_independent_recursion() -> None:
    kp, kd, n = 0.5, 0.01, 600
    w = 20.0                                      # rad/s ramp, motor side
    steps = np.arange(n)
    q_t = np.round(w * DT * (steps + 1) / RPC) * RPC
    tau_ff = 0.05                                 # N*m = 50 per mille of 1 N*m

    def script(r: Any) -> None:
        sdo(r, 0x60B1, 0, "i", round(w / RPC))
        sdo(r, 0x60B2, 0, "h", 50)
        enable_in(r, 8)                   # the enabling SYNC steps once with target 0
        cycles(r, n, each=lambda rr, k: rr.rx(0x301, struct.pack(
            "<ih", round(q_t[k] / RPC), 50)))

    a, b = both(script, loop_cfg(csp_kp=kp, csp_kd=kd))
    assert_same(a, b)
    got = np.array([x.motor_q for x in a.records[-n:]])   # the state each step started from
    v_ff = np.full(n + 1, round(w / RPC) * RPC)
    ref = rigid_reference(kp, kd, n + 1, np.concatenate([[0.0], q_t]), v_ff, tau_ff)
    assert got == pytest.approx(ref[:-1], rel=1e-9, abs=1e-12)
    # closed forms of the steady ramp: the velocity offset removes the kd w / kp lag, the
    # torque offset leaves tau_ff / kp ahead of the target
    assert q_t[-1] - got[-1] == pytest.approx(-tau_ff / kp, rel=0.02)
    assert abs(q_t[-1] - got[-1] + tau_ff / kp) < 0.01 * kd * w / kp


def test_csp_ramp_lag_without_velocity_offset_is_kd_w_over_kp() -> None:
    kp, kd, w, n = 0.5, 0.01, 20.0, 800

    def script(r: Any) -> None:
        enable_in(r, 8)
        cycles(r, n, each=lambda rr, k: rr.rx(0x301, struct.pack(
            "<ih", round(w * DT * (k + 1) / RPC), 0)))

    a, b = both(script, loop_cfg(csp_kp=kp, csp_kd=kd))
    assert_same(a, b)
    last = a.records[-1]
    lag = w * DT * n - last.motor_q
    assert lag == pytest.approx(kd * w / kp, rel=0.03)


@pytest.mark.parametrize("tn", [0.0, 0.02])
def test_csv_velocity_loop_against_closed_form(tn: float) -> None:
    """J v' = tau - b v, tau = kd (v_t - v) (+ integral): P alone settles at
    kd v_t / (kd + b); the integral (Tn) removes that error."""
    kd, bv, v_t, n = 0.01, 0.004, 30.0, 3000

    def script(r: Any) -> None:
        enable_in(r, 9)
        sdo(r, 0x60FF, 0, "i", round(v_t / RPC))
        cycles(r, n)

    cfg = loop_cfg(csp_kp=0.5, csp_kd=kd, csp_tn=tn)
    a, b = both(script, cfg, plant=lambda c: RigidInertia(J=J, b=bv))
    assert_same(a, b)
    v_cmd = round(v_t / RPC) * RPC
    want = v_cmd if tn else kd * v_cmd / (kd + bv)
    assert a.records[-1].motor_v == pytest.approx(want, rel=1e-3)
    assert all(x.mode == 9 for x in a.records if x.state == "OPERATION_ENABLED")


def test_ip_interpolates_over_0x60c2_and_needs_controlword_bit_4() -> None:
    target = 8192                                   # counts: half a motor revolution

    def script(r: Any) -> None:
        enable_in(r, 7)
        sdo(r, 0x60C2, 1, "B", 2)                   # 2 * 10^-3 s = 4 SYNC periods
        sdo(r, 0x60C2, 2, "b", -3)
        sdo(r, 0x60C1, 1, "i", target)
        cycles(r, 50)                               # bit 4 clear: the setpoint stands
        r.hold_q = r.records[-1].motor_q
        r.sw_off = struct.unpack("<H", read(r, 0x6041)[4:6])[0]
        cycles(r, 1500, cw=0x1F)                    # enable ip mode
        r.sw_on = struct.unpack("<H", read(r, 0x6041)[4:6])[0]

    a, b = both(script, loop_cfg(csp_kp=0.5, csp_kd=0.01))
    assert_same(a, b)
    assert a.hold_q == 0.0
    assert not a.sw_off & 0x1000 and a.sw_on & 0x1000          # bit 12: ip mode active
    assert a.records[-1].motor_q == pytest.approx(target * RPC, abs=1e-6)
    ip = [x for x in a.records if x.controlword & 0x10]
    # the first interpolation segment lasts 4 periods: the drive starts moving at once, with
    # the setpoint's slope (target / 2 ms) as velocity feed-forward
    assert ip[1].motor_v > 0 and ip[0].torque_cmd > 0


def test_mode_display_confirms_only_once_the_drive_applied_it() -> None:
    def script(r: Any) -> None:
        r.disabled = read(r, 0x6061)
        sdo(r, 0x6060, 0, "b", 8)                   # power stage off: applied at once
        r.at_once = read(r, 0x6061)
        sdo(r, 0x6060, 0, "b", 10)
        start_and_enable(r)
        sdo(r, 0x6060, 0, "b", 9)                   # loops running: at the next SYNC
        r.before_sync = read(r, 0x6061)
        cycles(r, 1)
        r.after_sync = read(r, 0x6061)
        r.rx(0x600 + N, f.sdo_initiate_download(0x6060, 0, b"\x03"))   # PV: not run here
        r.refused = [d for c, d in r.sent if c == 0x580 + N][-1]

    a, b = both(script, loop_cfg())
    assert_same(a, b)
    assert a.disabled[4] == 10 and a.at_once[4] == 8
    assert a.before_sync[4] == 10 and a.after_sync[4] == 9
    assert struct.unpack("<I", a.refused[4:8])[0] == 0x06090030
