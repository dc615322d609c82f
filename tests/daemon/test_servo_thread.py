"""The C servo thread (csrc/servo.c via servo_rt.daemon.servo) without a CAN socket: each bus
is an AF_UNIX SOCK_SEQPACKET socketpair carrying ``struct can_frame`` records, as in
test_canio.py. Cycles are stepped by hand (``srt_servo_cycle``) where the test needs to choose
what the drive answered; the real thread runs where the test is about timing independence
from the GIL. References: the Python CiA 402 walk (servo_rt.cia402.statemachine), the planner's
septic (plan_septic), a separate Axis ticked with the same measurements."""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.cia402.statemachine import State, controlword_for
from servo_rt.core import ffi, lib
from servo_rt.daemon.servo import ServoSettings, ServoThread, fault_name, mode_name
from servo_rt.errors import CoreError
from servo_rt.planner import Waypoint, plan_septic

from .test_canio import (
    PERIOD,
    SCALING,
    SW_FAULT,
    SW_OE,
    SW_RTSO,
    Pair,
    axis,
    exchange,
    tpdo1,
)

DS = {State.NOT_READY_TO_SWITCH_ON: lib.SRT_DS_NOT_READY,
      State.SWITCH_ON_DISABLED: lib.SRT_DS_SWITCH_ON_DISABLED,
      State.READY_TO_SWITCH_ON: lib.SRT_DS_READY_TO_SWITCH_ON,
      State.SWITCHED_ON: lib.SRT_DS_SWITCHED_ON,
      State.OPERATION_ENABLED: lib.SRT_DS_OPERATION_ENABLED,
      State.QUICK_STOP_ACTIVE: lib.SRT_DS_QUICK_STOP_ACTIVE,
      State.FAULT_REACTION_ACTIVE: lib.SRT_DS_FAULT_REACTION, State.FAULT: lib.SRT_DS_FAULT}


# ------------------------------------------------------------------ CiA 402 in C vs Python
@given(st.integers(0, 0xFFFF))
def test_c_statusword_decoding_equals_python(sw: int) -> None:
    from servo_rt.cia402.statemachine import state_from_statusword

    py = state_from_statusword(sw)
    assert lib.srt_cia402_state(sw) == (DS[py] if py is not None else lib.SRT_DS_UNKNOWN)


@pytest.mark.parametrize("goal", [State.OPERATION_ENABLED, State.SWITCHED_ON,
                                  State.READY_TO_SWITCH_ON, State.SWITCH_ON_DISABLED])
@pytest.mark.parametrize("state", [None, *DS])
@pytest.mark.parametrize("prev", [0x0000, 0x0006, 0x000F, 0x0080])
def test_c_controlword_walk_equals_python(state: State | None, goal: State, prev: int) -> None:
    out = ffi.new("uint32_t *")
    code = DS[state] if state is not None else lib.SRT_DS_UNKNOWN
    assert lib.srt_cia402_controlword(code, DS[goal], prev, out) == 0
    assert out[0] == controlword_for(state, goal, prev)


# ------------------------------------------------------------------ the stop planned in C
@settings(max_examples=200, deadline=None)
@given(q=st.floats(-10, 10), v=st.floats(-5, 5), a=st.floats(-50, 50), j=st.floats(-500, 500))
def test_stop_is_the_planners_septic_to_rest(q: float, v: float, a: float, j: float) -> None:
    acc, jerk = 20.0, 2000.0
    seg = ffi.new("srt_segment *")
    frm = ffi.new("srt_state *", {"q": q, "v": v, "a": a, "j": j})
    assert lib.srt_servo_plan_stop(frm, 1.0, acc, jerk, -1e9, 1e9, 0.0, seg) == 0
    T = min(max(0.05, 4.4 * abs(v) / acc, 4 * abs(a) / jerk), 5.0)
    qf = q + v * T / 2 + a * T * T / 10
    assert seg.T == pytest.approx(T, rel=1e-12)
    ref = plan_septic([Waypoint(q, v, a, j, T), Waypoint(qf, 0.0, 0.0, 0.0)], t0=1.0)
    t = np.linspace(1.0, 1.0 + T, 41)
    want = ref.evaluate(t, order=3)
    got = np.zeros((len(t), 4))
    st_ = ffi.new("srt_state *")
    for k, tk in enumerate(t):
        assert lib.srt_segment_eval(seg, tk, st_) == 0
        got[k] = (st_.q, st_.v, st_.a, st_.j)
    scale = 1.0 + np.abs(want).max(axis=0)
    assert np.all(np.abs(got - want) <= 1e-9 * scale)
    assert abs(got[-1, 1]) <= 1e-9 * scale[1] and abs(got[-1, 2]) <= 1e-9 * scale[2]
    # a robot's joints stop together: at least t_min, at most 5 s
    assert lib.srt_servo_plan_stop(frm, 1.0, acc, jerk, -1e9, 1e9, 0.7, seg) == 0
    assert seg.T == pytest.approx(min(max(T, 0.7), 5.0), rel=1e-12)


# ------------------------------------------------------------------ cycles stepped by hand
class Rig:
    """Two axes (node 1 on bus 0, node 2 on bus 1), one fault group."""

    def __init__(self, groups: tuple[int, int] = (0, 0), **lim: float) -> None:
        self.pairs = [Pair(), Pair()]
        self.servo = ServoThread(ServoSettings(period_s=PERIOD))
        self.ex, self.axes = [], []
        for i, p in enumerate(self.pairs):
            ex = exchange(p, **lim)
            if i == 1:  # node 2: its own COB-IDs
                ex = _exchange_node(p, 2, **lim)
            ax = axis()
            b = self.servo.add_bus(p.c.fileno(), sync_overflow=240)
            self.servo.add_axis(ex.io, ax.cdata, b, group=groups[i], stop_acc=20.0)
            self.ex.append(ex)
            self.axes.append(ax)
        self.k = 0
        self.timing = ffi.new("srt_tick_timing *")

    def cycle(self, answers: dict[int, bytes | None]) -> list[list[tuple[int, bytes]]]:
        """Put each axis' TPDO1 (None: none this cycle), run one cycle, return what each bus
        got."""
        for i, data in answers.items():
            if data is not None:
                self.pairs[i].put(0x180 + i + 1, data)
        self.timing.index = self.k
        self.timing.deadline_ns = lib.srt_rt_now_ns()
        assert lib.srt_servo_cycle(self.servo.cdata, self.timing) == 0
        self.k += 1
        return [p.sent() for p in self.pairs]

    def close(self) -> None:
        for p in self.pairs:
            p.close()


def _exchange_node(pair: Pair, node: int, **lim: float):
    from servo_rt.canopen.master import default_plan
    from servo_rt.daemon.exchange import LoopLimits, PdoExchange

    return PdoExchange(pair.c.fileno(), node, default_plan(), SCALING, side="motor",
                        limits=LoopLimits(period_s=PERIOD, **lim),  # type: ignore[arg-type]
                        sync_overflow=240)


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig(following_error_rad=0.5, feedback_timeout_ticks=3)
    yield r
    r.close()


def _rpdo(frames: list[tuple[int, bytes]]) -> tuple[int, int]:
    cob, d = frames[0]
    assert 0x201 <= cob <= 0x27F and frames[-1][0] == 0x080
    return int.from_bytes(d[:2], "little"), int.from_bytes(d[2:4], "little", signed=True)


def test_every_bus_gets_its_rpdos_then_one_sync_per_cycle(rig: Rig) -> None:
    out = rig.cycle({0: tpdo1(SW_RTSO, 0), 1: tpdo1(SW_RTSO, 0)})
    assert [f[0] for f in out[0]] == [0x201, 0x080] and [f[0] for f in out[1]] == [0x202, 0x080]
    assert out[0][1][1] == b"\x01" and out[1][1][1] == b"\x01"   # SYNC counter per bus
    assert _rpdo(out[0]) == (0x0006, 0)                        # OFF: shutdown, no torque


def test_enable_walks_the_drive_then_ticks_like_the_axis_alone(rig: Rig) -> None:
    rig.servo.post("enable")
    out = rig.cycle({0: tpdo1(SW_RTSO, 0), 1: tpdo1(SW_RTSO, 0)})
    assert _rpdo(out[0]) == (0x0007, 0)                        # switch on
    ref = axis()
    rig.cycle({0: tpdo1(SW_OE, 100), 1: tpdo1(SW_OE, 0)})      # engages: holds 100 counts
    q = SCALING.counts_to_motor_rad(100)
    ref.reset(rig.k * PERIOD - PERIOD, q)
    ref.tick_raw(rig.k * PERIOD - PERIOD, q)
    out = rig.cycle({0: tpdo1(SW_OE, 90), 1: tpdo1(SW_OE, 0)})
    ref.tick_raw((rig.k - 1) * PERIOD, SCALING.counts_to_motor_rad(90))
    cw, tq = _rpdo(out[0])
    assert cw == 0x000F and tq == SCALING.torque_to_permille(ref.out.tau) and tq > 0
    st = rig.servo.status()
    assert mode_name(st.ax[0].mode) == "run" and st.ax[0].engaged == 1
    assert st.ax[0].meas == SCALING.counts_to_motor_rad(90)


def test_a_fault_stops_the_whole_group_in_the_same_cycle(rig: Rig) -> None:
    rig.servo.post("enable")
    for _ in range(3):
        rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    # axis 1's drive reports a fault: both axes get zero torque and shutdown in THIS cycle
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_FAULT, 0)})
    assert _rpdo(out[0]) == (0x0006, 0) and _rpdo(out[1]) == (0x0006, 0)
    st = rig.servo.status()
    assert fault_name(st.ax[1].fault) == "drive-fault"
    assert fault_name(st.ax[0].fault) == "group" and st.ax[0].fault_axis == 1
    assert st.ax[0].fault_tick == st.ax[1].fault_tick == st.cycles
    # latched until fault-reset; then OFF (the walk resets the drive's fault)
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_FAULT, 0)})
    assert _rpdo(out[0]) == (0x0006, 0)
    rig.servo.post("fault-reset")
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_FAULT, 0)})
    assert [mode_name(rig.servo.axis_status(i).mode) for i in (0, 1)] == ["off", "off"]
    assert _rpdo(out[1]) == (0x0080, 0)                          # fault reset


def test_separate_fault_groups_do_not_stop_each_other() -> None:
    r = Rig(groups=(0, 1), following_error_rad=0.5)
    try:
        r.servo.post("enable")
        for _ in range(3):
            r.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
        out = r.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_FAULT, 0)})
        assert _rpdo(out[0])[0] == 0x000F and _rpdo(out[1]) == (0x0006, 0)
    finally:
        r.close()


@pytest.mark.parametrize("kind, answer, reason, budget", [
    ("feedback", None, "feedback-lost", 3),
    ("following", tpdo1(SW_OE, 40000), "following-error", 1),
    ("drive-fault", tpdo1(SW_FAULT, 0), "drive-fault", 1),
])
def test_each_guard_trips_within_its_tick_budget(rig: Rig, kind: str, answer: bytes | None,
                                                 reason: str, budget: int) -> None:
    rig.servo.post("enable")
    for _ in range(3):
        rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    for n in range(1, budget + 1):
        out = rig.cycle({0: answer, 1: tpdo1(SW_OE, 0)})
        if n < budget:
            assert _rpdo(out[0])[0] == 0x000F
    assert _rpdo(out[0]) == (0x0006, 0) and _rpdo(out[1]) == (0x0006, 0)
    assert fault_name(rig.servo.axis_status(0).fault) == reason


def test_a_fault_command_latches_in_the_next_cycle(rig: Rig) -> None:
    rig.servo.post("enable")
    for _ in range(3):
        rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    rig.servo.post("fault", axis=0, arg_i=lib.SRT_FAULT_EMCY)
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    assert _rpdo(out[0]) == (0x0006, 0) and _rpdo(out[1]) == (0x0006, 0)
    assert fault_name(rig.servo.axis_status(0).fault) == "emcy"


def test_an_emcy_of_a_drive_faults_its_group_in_the_cycle_that_reads_it(rig: Rig) -> None:
    """CiA 301 EMCY (0x080 + node-ID, 8 bytes): error code != 0 faults the axis in the cycle
    that drains it, before that cycle's RPDOs; code 0 ("error reset") does not."""
    rig.servo.post("enable")
    for _ in range(3):
        rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    rig.pairs[1].put(0x082, bytes(8))                          # error reset / no error
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    assert _rpdo(out[0])[0] == 0x000F and _rpdo(out[1])[0] == 0x000F
    rig.pairs[1].put(0x082, bytes.fromhex("1081110000000000"))  # 0x8110 CAN overrun
    out = rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    assert _rpdo(out[0]) == (0x0006, 0) and _rpdo(out[1]) == (0x0006, 0)
    st = rig.servo.status()
    assert fault_name(st.ax[1].fault) == "emcy" and fault_name(st.ax[0].fault) == "group"
    assert st.ax[0].fault_tick == st.ax[1].fault_tick == st.cycles
    assert [cob for _, cob, _, _ in rig.servo.frames()] == [0x082, 0x082]   # Python sees both


def test_stale_ticks_hold_the_pid_and_are_counted(rig: Rig) -> None:
    rig.servo.post("enable")
    rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    q0 = 0.0
    rig.axes[0].push(plan_septic([Waypoint(q0, 0, 0, 0, 0.2), Waypoint(q0 + 0.2, 0, 0, 0)],
                                 t0=rig.k * PERIOD))
    for _ in range(20):
        rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    pid_terms = rig.axes[0].out.tau_p + rig.axes[0].out.tau_i + rig.axes[0].out.tau_d
    rig.cycle({0: None, 1: tpdo1(SW_OE, 0)})
    out = rig.axes[0].out
    assert out.tau == pytest.approx(pid_terms + out.tau_ff, rel=1e-12, abs=1e-15)
    st = rig.servo.axis_status(0)
    assert st.stale_ticks == 1 and st.fresh == 0 and st.missing == 1 and st.fault == 0


def test_stop_brings_the_reference_to_rest_then_run(rig: Rig) -> None:
    def follow() -> dict[int, bytes | None]:   # a drive that tracks the reference exactly
        q = rig.servo.axis_status(0).ref[0]
        return {0: tpdo1(SW_OE, round(q / SCALING.rad_per_count)), 1: tpdo1(SW_OE, 0)}

    rig.servo.post("enable")
    rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    rig.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})
    move = plan_septic([Waypoint(0, 0, 0, 0, 0.3), Waypoint(1.0, 0, 0, 0)], t0=rig.k * PERIOD)
    a_move = np.abs(move.evaluate(np.linspace(move.t_start, move.t_end, 301), order=2)[:, 2]).max()
    lib.srt_servo_axis_set_stop(rig.servo.cdata, 0, a_move, math.inf, -1e9, 1e9)
    rig.axes[0].push(move)
    for _ in range(150):
        rig.cycle(follow())
    v_at_stop = rig.servo.axis_status(0).ref[1]
    assert v_at_stop > 1.0
    rig.servo.post("stop", axis=0)
    modes, vs = [], []
    for _ in range(2500):     # T = 4.4 * |v| / 20 rad/s^2 < 2 s
        rig.cycle(follow())
        s = rig.servo.axis_status(0)
        modes.append(mode_name(s.mode))
        vs.append(s.ref[1])
    assert modes[0] == "stopping" and modes[-1] == "run"
    # continuous velocity from the stop on, at rest at the end, no harder than the move was
    acc = np.abs(np.diff([v_at_stop, *vs])) / PERIOD
    assert abs(vs[-1]) < 1e-9 and acc.max() <= 1.5 * a_move


def test_non_cyclic_frames_reach_the_frame_ring(rig: Rig) -> None:
    rig.pairs[1].put(0x082, bytes.fromhex("1081000000000000"))  # EMCY of node 2
    rig.pairs[0].put(0x701, b"\x05")                          # heartbeat of node 1
    rig.cycle({0: tpdo1(SW_RTSO, 0), 1: tpdo1(SW_RTSO, 0)})
    frames = sorted(rig.servo.frames())
    assert [(b, cob, d) for b, cob, d, _ in frames] == [
        (0, 0x701, b"\x05"), (1, 0x082, bytes.fromhex("1081000000000000"))]


def test_telemetry_has_one_sample_per_axis_and_cycle(rig: Rig) -> None:
    for _ in range(5):
        rig.cycle({0: tpdo1(SW_RTSO, 0), 1: tpdo1(SW_RTSO, 0)})
    s = rig.servo.samples()
    assert len(s) == 10 and list(s["axis"]) == [0, 1] * 5
    assert list(s["index"][::2]) == [0, 1, 2, 3, 4]


# ------------------------------------------------------------------ the real thread
def test_the_c_thread_keeps_ticking_while_python_holds_the_gil() -> None:
    """A pure-Python busy loop holds the GIL for 100 ms (switch interval 1 s, so no other
    Python thread could run); the servo thread goes on cycling and sending SYNC meanwhile."""
    pairs = [Pair(), Pair()]
    servo = ServoThread(ServoSettings(period_s=0.0005))
    try:
        for i, p in enumerate(pairs):
            ex = exchange(p) if i == 0 else _exchange_node(p, 2)
            b = servo.add_bus(p.c.fileno(), sync_overflow=240)
            servo.add_axis(ex.io, axis().cdata, b)
            p._keep = ex  # type: ignore[attr-defined]
        servo.start()
        t_end = time.monotonic() + 5.0
        while not servo.running and time.monotonic() < t_end:
            time.sleep(0.001)
        time.sleep(0.02)

        def window(hold: bool) -> tuple[int, float]:
            """Cycles of the servo thread in 100 ms, Python holding the GIL or sleeping."""
            before = servo.status()
            t0 = time.perf_counter()
            if hold:
                old = sys.getswitchinterval()
                sys.setswitchinterval(1.0)
                try:
                    x = 0
                    while time.perf_counter() - t0 < 0.1:   # no C call releases the GIL
                        x += 1
                finally:
                    sys.setswitchinterval(old)
            else:
                time.sleep(0.1)                             # the GIL released
            dt = time.perf_counter() - t0
            after = servo.status()
            assert after.index - before.index >= after.cycles - before.cycles
            return int(after.cycles - before.cycles), dt

        free, dt_free = window(False)
        held, dt_held = window(True)
        print(f"\nGIL held {dt_held * 1e3:.1f} ms: {held} cycles ({held / dt_held:.0f}/s), "
              f"GIL free: {free / dt_free:.0f}/s; SYNC-out p99 "
              f"{servo.latency('sync').p99_us:.0f} us")
        # the C thread needs no GIL: it cycles as fast with the GIL held as without (side by
        # side in one run, so a loaded machine slows both windows alike)
        assert held > 0 and held / dt_held >= 0.5 * free / dt_free
    finally:
        servo.stop()
    st = servo.status()
    sent = [int(servo.cdata.bus[b].frames_out) + int(servo.cdata.bus[b].send_errors)
            for b in (0, 1)]
    # every cycle tried one RPDO and one SYNC per bus (+ the final shutdown pair); an RPDO
    # computed ahead for a deadline that was skipped, or that the stop came before, went out
    # too; the test reads nothing back, so the socket buffer may refuse some (send errors)
    extra = sent[0] - 2 * (int(st.cycles) + 1)
    assert sent[0] == sent[1] and 0 <= extra <= int(st.missed) + 1
    # no TPDO is owed: every tick was computed ahead, but the first and those after a skip
    assert st.ahead_ticks >= st.cycles - 1 - st.missed
    for p in pairs:
        p.close()
    assert math.isfinite(servo.latency("wake").p99_us)


def test_the_early_wake_up_reaches_the_loop_and_the_snapshot() -> None:
    servo = ServoThread(ServoSettings(period_s=0.0005, wake_early_s=50e-6))
    assert servo.cdata.loop.wake_early_ns == 50_000
    snap = servo.snapshot()
    assert snap["wake_early_us"] == 50.0 and snap["wake_early_late"] == 0
    assert ServoThread(ServoSettings(period_s=0.0005)).cdata.loop.wake_early_ns == 0
    with pytest.raises(CoreError, match="wake_early"):
        ServoThread(ServoSettings(period_s=0.0005, wake_early_s=250e-6))   # half the period
