"""The C tick (evaluate + feed-forward + PID): inside C, through cffi, and in pure Python.

Goals (issue 2): <= 100 ns per tick inside C over >= 10^6 calls, <= 1.5 us through
cffi from Python, and C at least 100x faster than the same tick in pure Python/numpy.
"""
from __future__ import annotations

import time

import numpy as np

from servo_rt.core import Axis, FeedForward, PidParams
from servo_rt.planner import SegmentTable, Waypoint, plan_septic

DT = 0.0005
PID = PidParams(kp=50.0, ki=5.0, kd=0.5, d_tau=0.001, i_limit=1.0, out_limit=10.0, dt=DT)
FF = (0.001, 0.01, 0.001, 0.002, 50.0)


def long_table(seconds: float, T: float = 2.5) -> SegmentTable:
    """Back-and-forth moves (regular and singular waypoints) covering ``seconds``."""
    wps = [Waypoint(0.0, 0.0, 0.0, 0.0, T)]
    i = 0
    while T * (len(wps) - 1) < seconds:
        i += 1
        q = 1.0 if i % 2 else 0.0
        wps.append(Waypoint(q, None, None, None, T) if i % 3 == 0 else Waypoint(q, 0.5, 0, 0, T))
    return plan_septic(wps)


class PythonTick:
    """The same tick in pure Python (+ numpy arrays for the segments): the baseline."""

    def __init__(self, table: SegmentTable, pid: PidParams, ff: FeedForward) -> None:
        self.t0 = table.t0.tolist()
        self.T = table.T.tolist()
        self.c = table.coef.tolist()
        self.deg = table.degree.tolist()
        self.i = 0
        self.pid = pid
        self.a4, self.a3, self.a2, self.a1, self.k = ff.coefficients
        self.integ = self.e_prev = self.d_filt = 0.0
        self.primed = False
        self.alpha = pid.dt / (pid.d_tau + pid.dt)

    def tick(self, t: float, measured: float) -> float:
        while self.i + 1 < len(self.t0) and t >= self.t0[self.i] + self.T[self.i]:
            self.i += 1
        T = self.T[self.i]
        x = (t - self.t0[self.i]) / T
        c = self.c[self.i]
        p0 = p1 = p2 = p3 = p4 = 0.0
        for k in range(self.deg[self.i], -1, -1):
            p4 = p4 * x + p3
            p3 = p3 * x + p2
            p2 = p2 * x + p1
            p1 = p1 * x + p0
            p0 = p0 * x + c[k]
        inv = 1.0 / T
        v, a, j, s = p1 * inv, 2 * p2 * inv**2, 6 * p3 * inv**3, 24 * p4 * inv**4
        ff = (self.a4 * s + self.a3 * j + self.a2 * a + self.a1 * v) / self.k
        return self.pid_step(p0 - measured, ff)

    def pid_step(self, e: float, ff: float) -> float:
        p = self.pid
        de = (e - self.e_prev) / p.dt if self.primed else 0.0
        self.primed = True
        self.d_filt += self.alpha * (de - self.d_filt)
        self.e_prev = e
        tp, td = p.kp * e, p.kd * self.d_filt
        trial = max(-p.i_limit, min(p.i_limit, self.integ + p.ki * e * p.dt))
        u_trial = tp + trial + td + ff
        if not ((u_trial > p.out_limit and e > 0) or (u_trial < -p.out_limit and e < 0)):
            self.integ = trial
        u = tp + self.integ + td + ff
        return max(-p.out_limit, min(p.out_limit, u))


class NumpyTick(PythonTick):
    """The same tick with the evaluation vectorised in numpy (derivative matrix @ powers of x)."""

    def __init__(self, table: SegmentTable, pid: PidParams, ff: FeedForward) -> None:
        super().__init__(table, pid, ff)
        k = np.arange(10)
        self.D = []
        for row, T in zip(table.coef, table.T, strict=True):
            D = np.zeros((5, 10))
            for n in range(5):
                fall = np.array([np.prod(np.arange(kk - n + 1, kk + 1)) if kk >= n else 0
                                 for kk in k], dtype=float)
                # coefficient of x^(k-n) in d^n/dx^n, divided by T^n
                D[n, : 10 - n] = (row * fall)[n:] / T**n
            self.D.append(D)
        self.k = np.arange(10)
        self.ffv = np.array([0.0, self.a1, self.a2, self.a3, self.a4]) / ff.coefficients[4]

    def tick(self, t: float, measured: float) -> float:
        while self.i + 1 < len(self.t0) and t >= self.t0[self.i] + self.T[self.i]:
            self.i += 1
        x = (t - self.t0[self.i]) / self.T[self.i]
        st = self.D[self.i] @ (x ** self.k)
        return self.pid_step(float(st[0]) - measured, float(self.ffv @ st))


def make_axis(table: SegmentTable) -> Axis:
    ax = Axis(PID, FeedForward.from_physical(*FF), q0=float(table.coef[0, 0]))
    ax.push(table)
    return ax


def test_tick_c_vs_cffi_vs_python(benchmark, report) -> None:
    n_c = 2_000_000
    table = long_table(n_c * DT)
    assert len(table) <= 1024
    ns_c = min(make_axis(table).bench(0.0, DT, n_c) for _ in range(3))

    n_py = 200_000
    ax = make_axis(table)
    tick = ax.tick_raw
    t = np.arange(n_py) * DT

    def cffi_loop() -> None:
        for ti in t.tolist():
            tick(ti, 0.0)

    best_cffi = float("inf")
    for _ in range(3):
        ax = make_axis(table)
        tick = ax.tick_raw
        t0 = time.perf_counter()
        cffi_loop()
        best_cffi = min(best_cffi, (time.perf_counter() - t0) / n_py * 1e9)

    def per_tick(cls: type[PythonTick], n: int) -> float:
        best = float("inf")
        for _ in range(3):
            pt = cls(table, PID, FeedForward.from_physical(*FF))
            ts = (np.arange(n) * DT).tolist()
            t0 = time.perf_counter()
            for ti in ts:
                pt.tick(ti, 0.0)
            best = min(best, (time.perf_counter() - t0) / n * 1e9)
        return best

    # the baselines compute the same torques as the C tick
    ref_ax, pt = make_axis(table), PythonTick(table, PID, FeedForward.from_physical(*FF))
    nt = NumpyTick(table, PID, FeedForward.from_physical(*FF))
    for ti in (np.arange(2000) * DT * 7.3).tolist():
        meas = 0.3 * np.sin(ti)
        tau_c = ref_ax.tick(ti, meas).tau
        assert abs(pt.tick(ti, meas) - tau_c) <= 1e-9 * max(1.0, abs(tau_c))
        assert abs(nt.tick(ti, meas) - tau_c) <= 1e-9 * max(1.0, abs(tau_c))
    best_py = per_tick(PythonTick, 100_000)
    best_np = per_tick(NumpyTick, 30_000)

    # pytest-benchmark records the cffi call itself
    ax = make_axis(table)
    benchmark(ax.tick_raw, 1.0, 0.0)
    report("tick", [
        ("C tick, measured inside C (2e6 calls)", ns_c, "ns"),
        ("C tick through cffi from Python", best_cffi, "ns"),
        ("same tick in pure Python (floats)", best_py, "ns"),
        ("same tick in Python + numpy", best_np, "ns"),
        ("speed-up C / pure Python", best_py / ns_c, "x"),
        ("speed-up C / Python + numpy", best_np / ns_c, "x"),
        ("speed-up cffi / pure Python", best_py / best_cffi, "x"),
    ], notes="goals: C <= 100 ns, cffi <= 1500 ns, C >= 100x the Python tick")
    assert ns_c > 0 and best_cffi > 0
