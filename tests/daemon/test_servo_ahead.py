"""Computing a tick ahead (srt_servo_prepare, what the servo thread runs right after each
cycle): the tick of deadline k is computed as soon as the TPDOs answering SYNC k-1 are in,
its synchronous RPDOs go out then, and at deadline k the cycle sends SYNC alone.

Reference: the same rig stepped without it (srt_servo_cycle reads, computes and sends at the
deadline, the order of docs/configuration.md), fed the same drive answers and commands. The
drive applies the last RPDO it got before a SYNC (CiA 301, transmission type 0..240), so the
frames before each SYNC must be the same bytes."""
from __future__ import annotations

import dataclasses
import struct
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.canopen.master import default_plan
from servo_rt.core import ffi, lib
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.daemon.servo import ServoSettings, ServoThread, fault_name
from servo_rt.planner import Waypoint, plan_septic

from .test_canio import NODE, PERIOD, SCALING, SW_OE, SW_RTSO, Pair, axis, tpdo1

SYNC = 0x080
TPDO1, TPDO2 = 0x180 + NODE, 0x280 + NODE


def tpdo2(velocity: int, torque: int) -> bytes:
    return struct.pack("<ih", velocity, torque)


class Rig:
    """One axis on one bus (a socketpair), stepped by hand with or without computing ahead."""

    def __init__(self, ahead: bool, *, rpdo_every: int = 1, overrun_fault_after: int = 0,
                 **lim: float) -> None:
        self.ahead = ahead
        self.pair = Pair()
        self.servo = ServoThread(ServoSettings(period_s=PERIOD, compute_ahead=ahead,
                                               overrun_fault_after=overrun_fault_after))
        plan = default_plan(link_every=0)
        plan = dataclasses.replace(plan, rpdos=tuple(dataclasses.replace(p, every=rpdo_every)
                                                     for p in plan.rpdos))
        self.ex = PdoExchange(self.pair.c.fileno(), NODE, plan, SCALING, side="motor",
                              limits=LoopLimits(period_s=PERIOD, **lim),  # type: ignore[arg-type]
                              sync_overflow=240)
        self.axis = axis()
        b = self.servo.add_bus(self.pair.c.fileno(), sync_overflow=240)
        self.servo.add_axis(self.ex.io, self.axis.cdata, b, stop_acc=20.0)
        self.k = 0
        self.timing = ffi.new("srt_tick_timing *")
        self.prepared: list[int] = []

    def answer(self, sw: int | None, counts: int = 0, velocity: int = 0) -> None:
        """The drive's TPDOs to the last SYNC (sw None: TPDO1 lost)."""
        if sw is not None:
            self.pair.put(TPDO1, tpdo1(sw, counts))
        self.pair.put(TPDO2, tpdo2(velocity, 0))

    def prepare(self, index: int | None = None, deadline_s: float = PERIOD
                ) -> list[tuple[int, bytes]]:
        """srt_servo_prepare for a deadline ``deadline_s`` from now (it waits for the
        answers until half a period before it)."""
        k = self.k if index is None else index
        rc = lib.srt_servo_prepare(self.servo.cdata, k,
                                   lib.srt_rt_now_ns() + round(deadline_s * 1e9))
        assert rc in (0, 1)
        self.prepared.append(rc)
        return self.pair.sent()

    def cycle(self, index: int | None = None, overrun: int = 0) -> list[tuple[int, bytes]]:
        self.timing.index = self.k if index is None else index
        self.timing.deadline_ns = lib.srt_rt_now_ns()
        self.timing.overrun = overrun
        assert lib.srt_servo_cycle(self.servo.cdata, self.timing) == 0
        self.k = int(self.timing.index) + 1
        return self.pair.sent()

    def tick(self) -> tuple[list[tuple[int, bytes]], list[tuple[int, bytes]]]:
        """Tick k as the thread runs it: (frames sent ahead, frames sent at the deadline)."""
        early = self.prepare() if self.ahead else []
        return early, self.cycle()

    def enable(self) -> None:
        """Enable, three ticks to OPERATION ENABLED."""
        self.servo.post("enable")
        for sw in (SW_RTSO, SW_OE, SW_OE):
            self.answer(sw)
            self.tick()

    def close(self) -> None:
        self.pair.close()


def _run(rig: Rig, answers: list[tuple[int | None, int]], stop_at: int | None
         ) -> tuple[list[list[tuple[int, bytes]]], list[tuple[float, float, int]]]:
    """Enable, hold, then a septic move while the drive answers ``answers``; every tick's
    frames (ahead + at the deadline) and (reference, torque, fresh) of every tick."""
    rig.servo.post("enable")
    frames, out = [], []
    for k, (sw, counts) in enumerate([(SW_RTSO, 0), (SW_OE, 0), *answers]):
        if k == 3:
            rig.axis.push(plan_septic([Waypoint(0.0, 0, 0, 0, 0.03), Waypoint(0.3, 0, 0, 0)],
                                      t0=rig.k * PERIOD + 2 * PERIOD))
        if stop_at is not None and k == stop_at:
            rig.servo.post("stop", arg=0.01)
        if k:
            rig.answer(sw, counts, velocity=counts)
        early, late = rig.tick()
        frames.append(early + late)
        if rig.ahead and rig.prepared[-1]:
            # ahead: the RPDO went out before the deadline, the SYNC alone at it
            assert [c for c, _ in early] == [0x200 + NODE] and [c for c, _ in late] == [SYNC]
        else:
            assert [c for c, _ in early] == [] and [c for c, _ in late] == [0x200 + NODE, SYNC]
        a = rig.servo.status().ax[0]
        out.append((float(a.ref.q), float(a.tau), int(a.fresh)))
    return frames, out


@settings(max_examples=25, deadline=None)
@given(counts=st.lists(st.integers(-3000, 3000), min_size=5, max_size=40),
       lost=st.sets(st.integers(0, 39), max_size=6),
       stop_at=st.none() | st.integers(4, 30))
def test_a_tick_computed_ahead_sends_the_bytes_the_cycle_at_its_deadline_sends(
        counts: list[int], lost: set[int], stop_at: int | None) -> None:
    answers = [(None if i in lost else SW_OE, c) for i, c in enumerate(counts)]
    ref, new = Rig(ahead=False, feedback_timeout_ticks=3), Rig(ahead=True,
                                                                feedback_timeout_ticks=3)
    try:
        f_ref, o_ref = _run(ref, answers, stop_at)
        f_new, o_new = _run(new, answers, stop_at)
        assert f_new == f_ref
        assert o_new == o_ref
        st_ = new.servo.status()
        # with every TPDO1 in, every tick was computed ahead; a lost one leaves the tick to
        # its deadline until the answers are counted in step again (srt_canio_step: up to
        # two more ticks while the lost one is still owed)
        n_lost = sum(1 for i in range(len(answers)) if i in lost)
        assert sum(new.prepared) >= len(new.prepared) - 3 * n_lost
        assert n_lost or all(new.prepared)
        assert int(st_.ahead_ticks) == sum(new.prepared)
        assert int(ref.servo.status().ahead_ticks) == 0
    finally:
        ref.close()
        new.close()


def test_an_event_driven_rpdo_goes_out_with_the_sync() -> None:
    rig = Rig(ahead=True, rpdo_every=255)
    try:
        rig.servo.post("enable")
        for sw in (SW_RTSO, SW_OE, SW_OE):
            rig.answer(sw)
            early, late = rig.tick()
            assert early == [] and [c for c, _ in late] == [0x200 + NODE, SYNC]
        assert rig.prepared[-1] == 1          # computed ahead all the same
    finally:
        rig.close()


def test_a_tpdo1_that_comes_after_the_wait_is_read_at_the_deadline() -> None:
    """The TPDO1 is not in by deadline - period/2: the tick is left to the cycle, which reads
    the answer that came meanwhile as fresh (no stale tick)."""
    rig = Rig(ahead=True)
    try:
        rig.enable()
        rig.pair.put(TPDO2, tpdo2(0, 0))                # TPDO1 late
        assert rig.prepare() == [] and rig.prepared[-1] == 0
        rig.pair.put(TPDO1, tpdo1(SW_OE, 25))
        late = rig.cycle()
        assert [c for c, _ in late] == [0x200 + NODE, SYNC]
        a = rig.servo.status().ax[0]
        assert a.fresh == 1 and a.stale_ticks == 0
        assert a.meas == SCALING.counts_to_motor_rad(25)
    finally:
        rig.close()


def test_a_skipped_deadline_is_computed_again_on_the_same_fresh_answer() -> None:
    rig = Rig(ahead=True)
    try:
        rig.enable()
        rig.answer(SW_OE, 40)
        early = rig.prepare()                           # for deadline k ...
        assert [c for c, _ in early] == [0x200 + NODE]
        k = rig.k
        late = rig.cycle(index=k + 1)                   # ... which was skipped
        assert [c for c, _ in late] == [0x200 + NODE, SYNC]     # k+1's RPDO, then SYNC
        a = rig.servo.status().ax[0]
        assert a.fresh == 1 and a.stale_ticks == 0 and a.missing == 0
        st_ = rig.servo.status()
        assert st_.index == k + 1 and st_.ahead_ticks == 3      # the three before it only
    finally:
        rig.close()


def test_an_overrun_fault_on_a_tick_computed_ahead_sends_no_torque_before_the_sync() -> None:
    rig = Rig(ahead=True, overrun_fault_after=1, following_error_rad=1.0)
    try:
        rig.enable()
        rig.answer(SW_OE, 2000)                         # off the hold: a torque to send
        early = rig.prepare()
        tq = int.from_bytes(early[0][1][2:4], "little", signed=True)
        assert tq != 0
        late = rig.cycle(overrun=1)
        assert [c for c, _ in late] == [0x200 + NODE, SYNC]
        assert late[0][1][:4] == bytes([0x06, 0x00, 0x00, 0x00])   # shutdown, no torque
        assert fault_name(rig.servo.axis_status(0).fault) == "overrun"
    finally:
        rig.close()


@pytest.mark.parametrize("bad", [-1, round(PERIOD * 1e9)])
def test_the_ahead_time_is_checked(bad: int) -> None:
    s = ffi.new("srt_servo *")
    assert lib.srt_servo_init(s, PERIOD, lib.SRT_OVERRUN_SKIP) == 0
    assert s.ahead_ns == round(PERIOD * 1e9) // 2
    assert lib.srt_servo_set_ahead(s, bad) == lib.SRT_E_ARG
    assert lib.srt_servo_set_ahead(s, 0) == 0 and s.ahead_ns == 0


def _echo_drive(pair: Pair, stop: Any, late: set[int], delay_s: float, log: list[int]) -> None:
    """Answer SYNC n with TPDO1 (operation enabled, position n counts) and TPDO2; the answers
    to the SYNCs in ``late`` come ``delay_s`` later, after the next ones."""
    import heapq
    import select
    import time as _t

    from .test_canio import unrec

    n = 0
    pending: list[tuple[float, int]] = []
    pair.peer.setblocking(False)
    while not stop.is_set():
        timeout = max(0.0, pending[0][0] - _t.monotonic()) if pending else 0.05
        r, _, _ = select.select([pair.peer], [], [], timeout)
        now = _t.monotonic()
        while pending and pending[0][0] <= now:
            _, m = heapq.heappop(pending)
            pair.put(TPDO1, tpdo1(SW_OE, m))
            pair.put(TPDO2, tpdo2(0, 0))
        if not r:
            continue
        try:
            while True:
                cob, _ = unrec(pair.peer.recv(64))
                if cob != SYNC:
                    continue
                log.append(n)
                if n in late:
                    heapq.heappush(pending, (now + delay_s, n))
                else:
                    pair.put(TPDO1, tpdo1(SW_OE, n))
                    pair.put(TPDO2, tpdo2(0, 0))
                n += 1
        except BlockingIOError:
            pass


@pytest.mark.parametrize("delay", [2.5, 3.75])
@pytest.mark.parametrize("ahead", [True, False])
def test_the_thread_feeds_tick_k_the_answer_to_sync_k_minus_1(ahead: bool, delay: float) -> None:
    """The real servo thread at 2 ms against a drive that answers SYNC n with position n
    (a Python thread on the socketpair), some answers ``delay`` periods late: every fresh tick
    k holds n = k - 1, or (the late answer, which carries no counter) an older n; a late answer
    never shifts the ticks after it to older answers for good. At 3.75 periods the late one
    comes after its SYNC was given up as unanswered, while the thread sleeps with the next
    tick computed: only its arrival time (SO_TIMESTAMPNS) tells it from the next answer."""
    import threading
    import time as _t

    period = 0.002
    pair = Pair()
    servo = ServoThread(ServoSettings(period_s=period, compute_ahead=ahead, overrun="catch-up",
                                      tpdo_wait_s=0.9 * period))
    ex = PdoExchange(pair.c.fileno(), NODE, default_plan(link_every=0), SCALING, side="motor",
                     limits=LoopLimits(period_s=period), sync_overflow=0)
    ax = axis()
    servo.add_axis(ex.io, ax.cdata, servo.add_bus(pair.c.fileno()), stop_acc=20.0)
    stop = threading.Event()
    log: list[int] = []
    late = set(range(40, 400, 25))
    drv = threading.Thread(target=_echo_drive, args=(pair, stop, late, delay * period, log))
    drv.start()
    try:
        servo.start()
        t_end = _t.monotonic() + 10.0
        while int(servo.status().cycles) < 450 and _t.monotonic() < t_end:
            _t.sleep(0.02)
    finally:
        servo.stop()
        stop.set()
        drv.join()
        pair.close()
    s = servo.samples()
    k = s["index"].astype(int)
    n = np.round(s["meas"] / SCALING.counts_to_motor_rad(1)).astype(int)
    fresh = s["fresh"].astype(bool)
    # a cycle that woke late (this test's thread is SCHED_OTHER) may read an answer that was
    # not in lockstep: those and the 3 after them are left out, and counted
    slow = k[s["latency_ns"] > 0.5 * period * 1e9]
    near = lambda ticks: np.isin(k, [m + d for m in ticks for d in range(1, 7)])
    sel = (k >= 5) & (k < len(log) - 1) & ~near(slow) & ~np.isin(k, slow)
    behind = (k - 1 - n)[sel & fresh]
    near_late = near(late)[sel & fresh]
    print(f"\nahead {ahead}: {int((sel & fresh).sum())} fresh ticks checked, {len(slow)} late "
          f"wake-ups left out; answers 1+ periods old away from a late one: "
          f"{int((behind[~near_late] > 0).sum())}")
    if sel.sum() < 300:
        pytest.skip(f"{len(slow)} late wake-ups on this machine: too few ticks in lockstep")
    assert np.all(behind[~near_late] == 0)
    assert np.all((behind >= 0) & (behind <= 4))


def test_an_answer_that_came_before_its_sync_went_out_is_not_taken_for_its_answer() -> None:
    """A stray TPDO1 (a repeat: UDP, a gateway) is read as the answer to SYNC k; the real
    answer then comes while the thread sleeps with tick k+2 computed, before SYNC k+1 goes
    out. Read after that SYNC, by its arrival time it answers SYNC k, so tick k+2 waits for
    the answer to SYNC k+1 (which comes a moment later) instead of taking the one before for
    it, and the ticks after it stay in step."""
    import threading

    rig = Rig(ahead=True)
    try:
        rig.servo.post("enable")
        for sw in (SW_RTSO, SW_OE, SW_OE, SW_OE):
            rig.answer(sw, 10)
            rig.tick()
        rig.answer(SW_OE, 999)                       # the stray one, after SYNC k
        rig.prepare()                                # tick k+1: takes it (nothing tells)
        rig.answer(SW_OE, 20)                        # SYNC k's real answer, before SYNC k+1
        rig.cycle()                                  # SYNC k+1 (the tick computed ahead)
        later = threading.Timer(0.0003, rig.answer, (SW_OE, 30))   # SYNC k+1's answer
        later.start()
        rig.prepare(deadline_s=0.1)                  # tick k+2 (a slow timer thread: 0.1 s)
        later.join()
        assert rig.prepared[-1] == 1
        rig.cycle()
        a = rig.servo.status().ax[0]
        assert a.fresh == 1 and a.meas == SCALING.counts_to_motor_rad(30)
        for c in (40, 50, 60):                       # in step after it
            rig.answer(SW_OE, c)
            rig.tick()
            a = rig.servo.status().ax[0]
            assert a.fresh == 1 and a.meas == SCALING.counts_to_motor_rad(c)
    finally:
        rig.close()
