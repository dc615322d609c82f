"""A pure-Python/numpy closed-loop simulator: the C simulator's independent reference.

Written from the documented semantics (csrc/control_cdef.h, plant_cdef.h, sim_cdef.h),
not from the C code, and deliberately plain (one Python loop).  Used by the tests
(agreement with the C loop) and by bench/test_sim_speed.py (the baseline).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servo_rt.core.control import PidParams
from servo_rt.planner.segments import SegmentTable
from servo_rt.plant.params import HdArmParams, SpongParams, TwoMassParams


def smooth_sign(x: float) -> float:
    if x >= 3.0:
        return 1.0
    if x <= -3.0:
        return -1.0
    return x * (27.0 + x * x) / (27.0 + 9.0 * x * x)


def hd_torque(p: HdArmParams, phi: float) -> float:
    a = abs(phi)
    phi1 = p.T1 / p.K1
    phi2 = phi1 + (p.T2 - p.T1) / p.K2
    if a <= phi1:
        t = p.K1 * a
    elif a <= phi2:
        t = p.T1 + p.K2 * (a - phi1)
    else:
        t = p.T2 + p.K3 * (a - phi2)
    return -t if phi < 0 else t


def deriv(p: TwoMassParams | SpongParams | HdArmParams, x: np.ndarray, tau: float) -> np.ndarray:
    th1, w1, th2, w2 = x
    if isinstance(p, TwoMassParams):
        ts = p.k * (th1 - th2)
        return np.array([w1, (tau - p.b1 * w1 - ts) / p.J1, w2, (ts - p.b2 * w2) / p.J2])
    if isinstance(p, SpongParams):
        ts = p.k * (th1 - th2)
        return np.array([w1, (tau - ts) / p.J, w2, (ts - p.mgl * math.sin(th2)) / p.D])
    tau = min(max(tau, -p.tau_max), p.tau_max)
    ts = hd_torque(p, th1 / p.N - th2) + p.c_hd * (w1 / p.N - w2)
    fric = p.b_m * w1 + p.tc_m * smooth_sign(w1 / p.w_c)
    return np.array([w1, (tau - fric - ts / p.N) / p.J_m, w2,
                     (ts - p.b_l * w2 - p.mgl * math.sin(th2)) / p.J_l])


def rk4(p: TwoMassParams | SpongParams | HdArmParams, x: np.ndarray, tau: float, dt: float,
        substeps: int) -> np.ndarray:
    h = dt / substeps
    for _ in range(substeps):
        k1 = deriv(p, x, tau)
        k2 = deriv(p, x + 0.5 * h * k1, tau)
        k3 = deriv(p, x + 0.5 * h * k2, tau)
        k4 = deriv(p, x + h * k3, tau)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


@dataclass
class RefPid:
    """PID exactly as documented in csrc/control_cdef.h."""

    p: PidParams
    integ: float = 0.0
    e_prev: float = 0.0
    d_filt: float = 0.0
    primed: bool = False

    def update(self, e: float, ff: float) -> float:
        p = self.p
        de = (e - self.e_prev) / p.dt if self.primed else 0.0
        self.d_filt += p.dt / (p.d_tau + p.dt) * (de - self.d_filt)
        self.e_prev = e
        self.primed = True
        tp = p.kp * e
        td = p.kd * self.d_filt
        if p.i_limit > 0 and p.ki > 0:
            trial = min(max(self.integ + p.ki * e * p.dt, -p.i_limit), p.i_limit)
            u = tp + trial + td + ff
            if not ((u > p.out_limit and e > 0) or (u < -p.out_limit and e < 0)):
                self.integ = trial
        else:
            self.integ = 0.0
        return min(max(tp + self.integ + td + ff, -p.out_limit), p.out_limit)


def reference_state(table: SegmentTable, t: float) -> np.ndarray:
    """q..s at t (queue semantics: later segment at a knot, at rest after the end)."""
    t0 = table.t0
    i = int(np.searchsorted(t0, t, side="right")) - 1
    if t >= table.t_end:
        st = table.end_state().copy()
        if t > table.t_end:
            st[1:] = 0.0
        return st
    i = max(i, 0)
    row = table.data[i]
    T = float(row["T"])
    x = (t - float(row["t0"])) / T
    c = np.asarray(row["c"], dtype=float)
    out = np.empty(5)
    poly = np.polynomial.Polynomial(c)
    for n in range(5):
        out[n] = poly.deriv(n)(x) / T**n if n else poly(x)
    return out


def simulate_reference(params: TwoMassParams | SpongParams | HdArmParams, pid: PidParams,
                       table: SegmentTable, duration: float, *, dt: float = 0.0005,
                       substeps: int = 4, ff: tuple[float, float, float, float, float] | None
                       = None, r: tuple[float, float] = (0.0, 0.0), delay: int = 0,
                       x0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Closed loop with motor feedback; ff = (a4, a3, a2, a1, k) or None; r = (r2, r1) for
    the motor-consistent reference (zeros: load reference)."""
    n = round(duration / dt)
    x = np.zeros(4) if x0 is None else np.asarray(x0, dtype=float).copy()
    ctl = RefPid(pid)
    scale = params.N if isinstance(params, HdArmParams) else 1.0
    counts = params.enc_counts if isinstance(params, HdArmParams) else 0.0
    out = {k: np.zeros(n) for k in ("t", "ref_q", "tau", "motor_q", "link_q", "meas")}
    tau_prev = 0.0
    for i in range(n):
        t = i * dt
        ref = reference_state(table, t)
        meas = x[0]
        if counts > 0:
            quantum = 2.0 * math.pi / counts
            meas = math.floor(x[0] / quantum) * quantum
        q_cmp = ref[0] + r[0] * ref[2] + r[1] * ref[1]
        tff = 0.0
        if ff is not None:
            a4, a3, a2, a1, k = ff
            tff = (a4 * ref[4] + a3 * ref[3] + a2 * ref[2] + a1 * ref[1]) / k
        tau = ctl.update(q_cmp - meas, tff)
        apply = tau_prev if delay else tau
        tau_prev = tau
        out["t"][i] = t
        out["ref_q"][i] = ref[0]
        out["tau"][i] = tau
        out["motor_q"][i] = x[0]
        out["link_q"][i] = x[2] * scale
        out["meas"][i] = meas
        x = rk4(params, x, apply, dt, substeps)
    return out
