"""The loop thread: one cycle every period on absolute deadlines.

Per tick (:class:`ServoCycle`): SYNC, read the newest TPDO of each axis, the C axis tick
(queue evaluation, feed-forward, PID), send the RPDO. The thread sleeps inside C
(``clock_nanosleep(TIMER_ABSTIME)``, GIL released) and runs the cycle as soon as it has the GIL
back.

Why the loop does not wait long for the GIL behind other threads (docs/control-protocol.md and
``servo-rt bench loop`` measure it):

* The sleep is in C with the GIL released, so other threads run meanwhile.
* On waking, the thread must re-acquire the GIL. CPython makes a waiter wait up to
  ``sys.getswitchinterval()`` (5 ms by default: ten periods) before the holder is forced to drop
  it. While the loop runs, the switch interval is lowered (``switch_interval_s``,
  20 us by default), which bounds that wait for pure-Python work in other threads.
* Every cffi call releases and re-acquires the GIL, so each C call in the cycle is a point
  where a busy thread can slip in: the cycle makes one C call per axis (the whole tick) and
  the timing call; the CAN I/O should likewise be one call per direction.
* The start of the tick is taken with ``time.monotonic_ns()`` (no GIL release) and handed to
  the next wait, so the statistics show the latency the cycle really had, GIL included
  (``start`` beside ``wake``).
* SCHED_FIFO on the loop thread makes the kernel run it the moment the GIL is free.
* Automatic garbage collection is off while the loop runs (``gc.freeze()`` then
  ``gc.disable()``, process-wide: a collection triggered by another thread would stall the
  loop for as long as it takes); it is restored when the loop stops.
"""
from __future__ import annotations

import gc
import logging
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

from servo_rt.daemon.rt import RtLoop, RtSettings, apply_thread_rt
from servo_rt.daemon.state import FaultReason

log = logging.getLogger("servo_rt.daemon")

Cycle = Callable[[int, float], None]
"""One tick of work: ``cycle(k, t)`` with deadline index k and control time t = k*period (s)."""

WaitStep = Callable[[object, int, object], int]
"""``wait_step(rtloop_cdata, prev_start_ns, timing)``: what the loop calls instead of
``srt_rtloop_wait`` when the time-critical part of the tick runs in C right after the wake-up
(the C CAN fast path: ``srt_can_wait_cycle``). It returns ``srt_rtloop_wait``'s code (or
raises); the tick then counts as started at its wake-up, and ``cycle(k, t)`` does the rest."""


class CyclicExchange(Protocol):
    """The cyclic CAN traffic of one bus (the CAN layer, issue 4, implements it).

    Every method must return at once (no blocking I/O); axis indices are config order."""

    def send_sync(self) -> None: ...

    def read_feedback(self, axis: int) -> float | None:
        """Newest measured position (rad, axis side) received since the last call, or None."""

    def send_command(self, axis: int, value: float) -> None:
        """Torque (N*m, axis side) in CST; in CSP the CAN layer sends position + torque offset."""


class AxisTick(Protocol):
    """What ServoCycle needs of an axis: servo_rt.core.Axis has it (tick_raw + out)."""

    out: object

    def tick_raw(self, t: float, measured: float) -> int: ...


@dataclass(frozen=True)
class AxisGuard:
    """Per-axis fault limits checked every tick (axis side units)."""

    following_error_rad: float = float("inf")
    saturation_ticks: int = 0          # ticks saturated in a row before FAULT (0: never)


class ServoCycle:
    """SYNC -> TPDO -> axis tick -> RPDO, with the per-tick fault checks.

    Faults (no TPDO for ``feedback_timeout_ticks``, following error over the limit, torque
    saturated for too long, an error code from the C tick) call ``on_fault(axis, reason,
    detail)`` once and command zero torque on every axis from then on, until
    :meth:`clear_fault`. ``on_sample(k, t, axis, out)`` (optional) sees every tick's output.
    """

    def __init__(self, exchange: CyclicExchange, axes: Sequence[AxisTick], *,
                 guards: Sequence[AxisGuard] | None = None, feedback_timeout_ticks: int = 3,
                 on_fault: Callable[[int, FaultReason, str], None] | None = None,
                 on_sample: Callable[[int, float, int, object], None] | None = None,
                 initial_positions: Sequence[float] | None = None) -> None:
        self.exchange = exchange
        self.axes = list(axes)
        n = len(self.axes)
        self.guards = list(guards) if guards is not None else [AxisGuard()] * n
        if len(self.guards) != n:
            raise ValueError("one AxisGuard per axis")
        self.timeout = int(feedback_timeout_ticks)
        self.on_fault = on_fault
        self.on_sample = on_sample
        self.last = list(initial_positions) if initial_positions is not None else [0.0] * n
        self.missing = [0] * n
        self.saturated = [0] * n
        self.faulted = False

    def clear_fault(self) -> None:
        self.faulted = False
        self.missing = [0] * len(self.axes)
        self.saturated = [0] * len(self.axes)

    def _fault(self, i: int, reason: FaultReason, detail: str) -> None:
        if not self.faulted:
            self.faulted = True
            if self.on_fault is not None:
                self.on_fault(i, reason, detail)

    def __call__(self, k: int, t: float) -> None:
        ex = self.exchange
        ex.send_sync()
        for i, ax in enumerate(self.axes):
            fb = ex.read_feedback(i)
            if fb is None:
                self.missing[i] += 1
                if self.missing[i] >= self.timeout:
                    self._fault(i, FaultReason.FEEDBACK_LOST,
                                f"no TPDO for {self.missing[i]} ticks")
                fb = self.last[i]
            else:
                self.missing[i] = 0
                self.last[i] = fb
            rc = ax.tick_raw(t, fb)
            out = ax.out
            if rc < 0:
                self._fault(i, FaultReason.INTERNAL, f"axis tick returned {rc}")
            else:
                g = self.guards[i]
                err = out.error  # type: ignore[attr-defined]
                if abs(err) > g.following_error_rad:
                    self._fault(i, FaultReason.FOLLOWING_ERROR,
                                f"|{err:.6g}| rad > {g.following_error_rad:g} rad")
                if out.saturated:  # type: ignore[attr-defined]
                    self.saturated[i] += 1
                    if g.saturation_ticks and self.saturated[i] >= g.saturation_ticks:
                        self._fault(i, FaultReason.TORQUE_SATURATED,
                                    f"saturated for {self.saturated[i]} ticks")
                else:
                    self.saturated[i] = 0
            ex.send_command(i, 0.0 if self.faulted else out.tau)  # type: ignore[attr-defined]
            if self.on_sample is not None:
                self.on_sample(k, t, i, out)


class LoopThread(threading.Thread):
    """Runs ``cycle(k, t)`` every ``period_s`` on absolute deadlines until :meth:`stop`.

    ``wait_step`` replaces the C wait by one that also runs the time-critical part of the tick
    (see :data:`WaitStep`). ``max_ticks`` ends the loop after that many ticks (benchmarks).
    ``record`` keeps per-tick timing samples (see :class:`RtLoop`). ``overrun_fault_after`` consecutive overruns call
    ``on_fault(-1, FaultReason.OVERRUN, ...)``. An exception in the cycle ends the loop: it is
    kept in :attr:`error` and reported through ``on_fault(-1, FaultReason.INTERNAL, ...)``
    (the drive then sees SYNC stop and takes its own fault reaction).
    """

    def __init__(self, cycle: Cycle, *, period_s: float = 0.0005, overrun: str = "skip",
                 rt: RtSettings | None = None, record: int = 0, switch_interval_s: float = 2e-5,
                 disable_gc: bool = True, max_ticks: int | None = None,
                 overrun_fault_after: int = 0,
                 on_fault: Callable[[int, FaultReason, str], None] | None = None,
                 wait_step: WaitStep | None = None, name: str = "servo-rt-loop") -> None:
        super().__init__(name=name, daemon=True)
        self.cycle = cycle
        self.wait_step = wait_step
        self.rtloop = RtLoop(period_s, overrun, record=record)
        self.period_s = self.rtloop.period_s
        self.rt = rt or RtSettings()
        self.switch_interval_s = float(switch_interval_s)
        self.disable_gc = bool(disable_gc)
        self.max_ticks = max_ticks
        self.overrun_fault_after = int(overrun_fault_after)
        self.on_fault = on_fault
        self.warnings: list[str] = []
        self.error: BaseException | None = None
        self.started_loop = threading.Event()
        self._stop_requested = False

    def stop(self) -> None:
        """Ask the loop to end after the current tick (returns at once; join() to wait)."""
        self._stop_requested = True

    @property
    def ticks(self) -> int:
        return self.rtloop.ticks

    def snapshot(self) -> dict[str, object]:
        return self.rtloop.snapshot()

    def run(self) -> None:
        self.warnings = apply_thread_rt(self.rt)
        gc_was_enabled = gc.isenabled()
        old_switch = sys.getswitchinterval()
        if self.disable_gc:
            gc.collect()
            gc.freeze()
            gc.disable()
        if self.switch_interval_s > 0:
            sys.setswitchinterval(self.switch_interval_s)
        L = self.rtloop
        c = L.cdata
        timing = L.timing
        from servo_rt.daemon.rt import lib  # local names: faster in the loop

        wait: WaitStep = self.wait_step if self.wait_step is not None else lib.srt_rtloop_wait
        fused = self.wait_step is not None
        mono = time.monotonic_ns
        cycle = self.cycle
        period = self.period_s
        limit = self.max_ticks if self.max_ticks is not None else -1
        fault_after = self.overrun_fault_after
        in_a_row = 0
        start = 0
        n = 0
        try:
            L.start()
            self.started_loop.set()
            while not self._stop_requested and n != limit:
                rc = wait(c, start, timing)
                # fused: the tick began in C at the wake-up (0 tells the next wait so)
                start = 0 if fused else mono()
                if rc < 0:
                    raise OSError(f"srt_rtloop_wait failed ({rc})")
                if timing.overrun:
                    in_a_row += 1
                    if fault_after and in_a_row == fault_after and self.on_fault is not None:
                        self.on_fault(-1, FaultReason.OVERRUN, f"{in_a_row} overruns in a row")
                else:
                    in_a_row = 0
                k = timing.index
                cycle(k, k * period)
                n += 1
        except BaseException as exc:
            self.error = exc
            log.exception("loop thread stopped by an exception")
            if self.on_fault is not None:
                try:
                    self.on_fault(-1, FaultReason.INTERNAL, f"loop: {exc!r}")
                except Exception:
                    log.exception("on_fault failed")
        finally:
            L.finish(start)
            sys.setswitchinterval(old_switch)
            if self.disable_gc:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
            self.started_loop.set()
