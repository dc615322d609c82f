"""Simulation speed as a multiple of real time: the C closed loop (srt_sim_run) vs the
same loop in pure Python/numpy (servo_rt.sim.reference), measured in the same run.

One axis, 0.5 ms control period, harmonic-drive arm with 4 RK4 sub-steps, the paper's
septic + fourth-order FF + PID.  Run:  .venv/bin/python -m pytest bench -s
(add --benchmark-enable for pytest-benchmark's statistics of the C run).
"""
from __future__ import annotations

import time

from servo_rt.core import Axis
from servo_rt.paper.fig9 import model_ff, pid_gains, septic_table
from servo_rt.plant import HdArmParams, Plant
from servo_rt.sim import simulate
from servo_rt.sim.reference import simulate_reference

DT = 0.0005
SUBSTEPS = 4


def run_c(params, pid, table, sim_seconds):
    plant = Plant(params, SUBSTEPS)
    axis = Axis(pid, model_ff(params), ff_enabled=True)
    return simulate(plant, axis, table, sim_seconds, dt=DT)


def best_of(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def test_sim_speed_multiple_of_real_time(benchmark):
    params = HdArmParams()
    pid = pid_gains(params)
    table = septic_table()
    ff = model_ff(params)
    c_sim = 20.0   # s simulated by the C loop per measurement
    py_sim = 0.5   # s simulated by the Python loop (it is ~1000x slower)
    c_wall = best_of(lambda: run_c(params, pid, table, c_sim), 5)
    py_wall = best_of(lambda: simulate_reference(params, pid, table, py_sim, dt=DT,
                                                 substeps=SUBSTEPS, ff=ff.coefficients), 2)
    c_rt = c_sim / c_wall
    py_rt = py_sim / py_wall
    periods = c_sim / DT
    print(f"\nsimulation speed, one axis, {DT * 1e3:g} ms period, {SUBSTEPS} RK4 sub-steps, "
          "harmonic-drive arm, septic + FF + PID")
    print(f"  C (srt_sim_run)      {c_rt:10.0f} x real time  "
          f"({c_wall / periods * 1e9:.0f} ns per period)")
    print(f"  pure Python/numpy    {py_rt:10.2f} x real time  "
          f"({py_wall / (py_sim / DT) * 1e6:.1f} us per period)")
    print(f"  ratio C / Python     {c_rt / py_rt:10.0f}")
    benchmark(run_c, params, pid, table, 2.0)
