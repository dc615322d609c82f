"""The loop thread and the servo cycle, with fakes (no CAN, no timing asserts)."""
from __future__ import annotations

import gc
import itertools
import sys
import time

from servo_rt.daemon.loop import AxisGuard, LoopThread, ServoCycle
from servo_rt.daemon.state import FaultReason


class FakeExchange:
    def __init__(self, n: int = 1) -> None:
        self.feedback: list[float | None] = [0.0] * n
        self.syncs = 0
        self.commands: list[tuple[int, float]] = []
        self.order: list[str] = []

    def send_sync(self) -> None:
        self.syncs += 1
        self.order.append("sync")

    def read_feedback(self, axis: int) -> float | None:
        self.order.append("tpdo")
        return self.feedback[axis]

    def send_command(self, axis: int, value: float) -> None:
        self.order.append("rpdo")
        self.commands.append((axis, value))


class FakeAxis:
    class Out:
        def __init__(self) -> None:
            self.tau = 0.0
            self.error = 0.0
            self.saturated = 0

    def __init__(self, tau: float = 1.5) -> None:
        self.out = self.Out()
        self.tau = tau
        self.seen: list[tuple[float, float]] = []
        self.error = 0.0
        self.saturated = 0
        self.rc = 0

    def tick_raw(self, t: float, measured: float) -> int:
        self.seen.append((t, measured))
        self.out.tau = self.tau
        self.out.error = self.error
        self.out.saturated = self.saturated
        return self.rc


def test_cycle_order_and_feedback_hold():
    ex, ax = FakeExchange(), FakeAxis()
    faults: list[tuple] = []
    cyc = ServoCycle(ex, [ax], feedback_timeout_ticks=3, on_fault=lambda *a: faults.append(a))
    ex.feedback = [0.25]
    cyc(0, 0.0)
    assert ex.order == ["sync", "tpdo", "rpdo"] and ex.commands == [(0, 1.5)]
    ex.feedback = [None]
    cyc(1, 0.0005)
    cyc(2, 0.001)
    assert ax.seen[-1] == (0.001, 0.25)     # the last measurement is held
    assert not faults and ex.commands[-1] == (0, 1.5)
    cyc(3, 0.0015)                          # the third tick without a TPDO
    assert faults == [(0, FaultReason.FEEDBACK_LOST, "no TPDO for 3 ticks")]
    assert ex.commands[-1] == (0, 0.0)      # zero torque in the faulting tick already
    ex.feedback = [0.3]
    cyc(4, 0.002)
    assert ex.commands[-1] == (0, 0.0) and len(faults) == 1   # stays off, reported once
    cyc.clear_fault()
    cyc(5, 0.0025)
    assert ex.commands[-1] == (0, 1.5)


def test_following_error_and_saturation_faults():
    ex, ax = FakeExchange(), FakeAxis()
    faults: list[tuple] = []
    cyc = ServoCycle(ex, [ax], guards=[AxisGuard(following_error_rad=0.1, saturation_ticks=4)],
                     on_fault=lambda *a: faults.append(a))
    ax.error = -0.1
    cyc(0, 0.0)
    assert not faults                       # at the limit is allowed
    ax.error = -0.11
    cyc(1, 0.0)
    assert faults[0][1] is FaultReason.FOLLOWING_ERROR and "0.11" in faults[0][2]
    faults.clear()
    cyc.clear_fault()
    ax.error = 0.0
    ax.saturated = 1
    for k in range(3):
        cyc(k, 0.0)
    assert not faults
    cyc(3, 0.0)
    assert faults[0][1] is FaultReason.TORQUE_SATURATED
    cyc.clear_fault()
    faults.clear()
    ax.saturated = 0
    ax.rc = -1
    cyc(9, 0.0)
    assert faults[0][1] is FaultReason.INTERNAL and ex.commands[-1] == (0, 0.0)


def test_loop_thread_ticks_on_deadline_indices_and_restores_globals():
    seen: list[tuple[int, float]] = []
    gc_before, sw_before = gc.isenabled(), sys.getswitchinterval()
    lt = LoopThread(lambda k, t: seen.append((k, t)), period_s=0.0005, max_ticks=50, record=64,
                    switch_interval_s=3e-5)
    lt.start()
    lt.join(10)
    assert not lt.is_alive() and lt.error is None
    assert len(seen) == 50 and lt.ticks == 50
    ks = [k for k, _ in seen]
    assert all(b > a for a, b in itertools.pairwise(ks))            # strictly increasing
    assert ks[-1] == 49 + lt.rtloop.missed                   # skipped ones are the gaps
    assert all(t == k * 0.0005 for k, t in seen)              # control time on the deadline grid
    assert gc.isenabled() == gc_before and sys.getswitchinterval() == sw_before
    st = lt.snapshot()
    assert st["ticks"] == 50 and st["policy"] == "skip"
    assert lt.rtloop.samples("start").shape == (50,)
    assert (lt.rtloop.samples("start") >= lt.rtloop.samples("wake")).all()


def test_gc_is_off_inside_the_loop():
    states: list[bool] = []
    lt = LoopThread(lambda k, t: states.append(gc.isenabled()), period_s=0.001, max_ticks=5)
    lt.start()
    lt.join(10)
    assert states == [False] * 5


def test_exception_in_cycle_is_reported_not_lost():
    faults: list[tuple] = []

    def bad(k: int, t: float) -> None:
        if k >= 2:
            raise ZeroDivisionError("boom")

    lt = LoopThread(bad, period_s=0.0005, max_ticks=100, on_fault=lambda *a: faults.append(a))
    lt.start()
    lt.join(10)
    assert isinstance(lt.error, ZeroDivisionError)
    assert faults and faults[0][0] == -1 and faults[0][1] is FaultReason.INTERNAL
    assert gc.isenabled()


def test_overruns_in_a_row_raise_a_fault():
    faults: list[tuple] = []
    lt = LoopThread(lambda k, t: time.sleep(0.0015), period_s=0.0005, max_ticks=6,
                    overrun_fault_after=3, on_fault=lambda *a: faults.append(a))
    lt.start()
    lt.join(10)
    assert lt.rtloop.overruns >= 3
    assert [f[1] for f in faults] == [FaultReason.OVERRUN]


def test_stop_ends_the_loop():
    lt = LoopThread(lambda k, t: None, period_s=0.0005)
    lt.start()
    assert lt.started_loop.wait(5)
    lt.stop()
    lt.join(5)
    assert not lt.is_alive() and lt.error is None and lt.ticks >= 0
