"""CPU of one servo-thread cycle (csrc/servo.c) for 1 and 6 axes, measured inside C.

The cycle is stepped by hand (``srt_servo_cycle``, the function the servo thread runs after
each wait) on socketpairs, 2 axes per bus, every axis engaged and following a move; the test
plays the drives between cycles (TPDO1 = the reference position). Two figures per cycle, from
the C clock: **compute** (commands, the decisions of every axis: queue -> feed-forward -> PID
-> guards, the fault groups; no system call inside) and **work** (the whole cycle: receive,
compute, RPDOs + SYNC, telemetry and status; the system calls included). Beside them, the
baseline: N times the bare axis tick measured in C (``srt_axis_bench``).

    .venv/bin/python -m pytest bench/test_servo_cpu.py -s --benchmark-enable
"""
from __future__ import annotations

import socket
import struct

import numpy as np

from servo_rt.canopen.master import default_plan
from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis, PidParams, ffi, lib
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.daemon.servo import ServoSettings, ServoThread
from servo_rt.planner import Waypoint, plan_septic

PERIOD = 0.0005
SCALING = Scaling(65536, 80.0, 0.318)
PID = PidParams(kp=0.3, ki=3.0, kd=0.003, d_tau=0.001, i_limit=0.5, out_limit=0.955, dt=PERIOD)
CYCLES = 4000


def _cycle_costs(n_axes: int) -> tuple[np.ndarray, np.ndarray]:
    """(compute ns, work ns) per cycle for n_axes axes."""
    n_bus = (n_axes + 1) // 2
    pairs = [socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET) for _ in range(n_bus)]
    servo = ServoThread(ServoSettings(period_s=PERIOD))
    keep = []
    try:
        for b, (c_end, _) in enumerate(pairs):
            servo.add_bus(c_end.fileno(), sync_overflow=240)
        for i in range(n_axes):
            ex = PdoExchange(pairs[i // 2][0].fileno(), i + 1, default_plan(), SCALING,
                             side="motor", limits=LoopLimits(period_s=PERIOD))
            ax = Axis(PID)
            servo.add_axis(ex.io, ax.cdata, i // 2)
            keep.append((ex, ax))
        timing = ffi.new("srt_tick_timing *")
        servo.post("enable")
        compute, work = [], []
        st = servo.status()
        for k in range(CYCLES + 10):
            for i in range(n_axes):
                q = float(st.ax[i].ref.q)
                pairs[i // 2][1].send(struct.pack("<IB3x8s", 0x181 + i, 6, struct.pack(
                    "<Hi", 0x0237, round(q / SCALING.rad_per_count)).ljust(8, b"\0")))
            before = int(servo.cdata.compute_hist.sum_ns)
            timing.index = k
            timing.deadline_ns = lib.srt_rt_now_ns()
            assert lib.srt_servo_cycle(servo.cdata, timing) == 0
            st = servo.status()
            if k == 5:
                for i, (_, ax) in enumerate(keep):
                    q0 = float(st.ax[i].meas)
                    ax.push(plan_septic([Waypoint(q0, 0, 0, 0, 1.0),
                                         Waypoint(q0 + 10.0, 0, 0, 0)], t0=(k + 2) * PERIOD))
            for _, peer in pairs:
                peer.setblocking(False)
                try:
                    while True:
                        peer.recv(64)
                except BlockingIOError:
                    pass
            if k >= 10:
                assert all(st.ax[i].engaged for i in range(n_axes))
                compute.append(int(servo.cdata.compute_hist.sum_ns) - before)
                work.append(int(st.work_ns))
        return np.array(compute), np.array(work)
    finally:
        for a, b_ in pairs:
            a.close()
            b_.close()


def test_servo_cycle_cpu_for_1_and_6_axes(benchmark, report) -> None:
    ax = Axis(PID)
    ax.push(plan_septic([Waypoint(0, 0, 0, 0, 1.0), Waypoint(1.0, 0, 0, 0)], t0=0.0))
    tick_ns = ax.bench(0.0, PERIOD, 200_000)
    rows = []
    per = {}
    for n in (1, 6):
        comp, work = benchmark.pedantic(_cycle_costs, args=(n,), rounds=1, iterations=1) \
            if n == 6 else _cycle_costs(n)
        per[n] = (np.median(comp), np.percentile(comp, 99), np.median(work),
                  np.percentile(work, 99))
        rows += [(f"{n} axis: compute p50 (no system call)", per[n][0], "ns"),
                 (f"{n} axis: compute p99", per[n][1], "ns"),
                 (f"{n} axis: work p50 (syscalls included)", per[n][2], "ns"),
                 (f"{n} axis: work p99", per[n][3], "ns"),
                 (f"{n} axis: baseline {n} x srt_axis_tick in C", n * tick_ns, "ns")]
    rows.append(("6 / 1 axes, work p50", per[6][2] / per[1][2], "x"))
    report("servo_cycle_cpu", rows,
           notes=f"{CYCLES} cycles each, 2 axes per socketpair bus, every axis engaged and "
                 "following a move; the C clock (srt_rt_now_ns) inside srt_servo_cycle; the "
                 "period is 500000 ns")
    assert per[6][0] > per[1][0] > 0
