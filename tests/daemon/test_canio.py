"""One axis' cyclic CAN exchange in C (csrc/canio.c via servo_rt.daemon.exchange)
without a CAN socket: an AF_UNIX SOCK_SEQPACKET socketpair carries ``struct can_frame`` records
(16 bytes: can_id u32, len u8, 3 pad, data[8]), which is all the C cycle sees of a CAN_RAW
socket (recv/send/ppoll on an fd). Frames are checked against hand-computed bytes; the unit
conversions against servo_rt.cia402.units.Scaling (the Python path's one place for them)."""
from __future__ import annotations

import math
import socket
import struct
import threading
import time
from collections.abc import Iterator

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.canopen.master import default_plan
from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis, ffi, lib
from servo_rt.core.control import PidParams
from servo_rt.daemon import exchange as exch
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.errors import InputError

from .peer import PeerEnds

NODE = 1
CPR = 65536
SCALING = Scaling(counts_per_rev=CPR, gear_ratio=50.0, rated_torque=0.318)
PERIOD = 0.001
REC = struct.Struct("<IB3x8s")          # struct can_frame
CAN_ERR_FLAG = 0x2000_0000
CAN_EFF_FLAG = 0x8000_0000
SW_OE = 0x0237          # operation enabled (0x27) + voltage enabled + remote
SW_RTSO = 0x0231        # ready to switch on
SW_FAULT = 0x0208


def rec(can_id: int, data: bytes = b"") -> bytes:
    return REC.pack(can_id, len(data), data.ljust(8, b"\0"))


def unrec(b: bytes) -> tuple[int, bytes]:
    assert len(b) == 16
    cid, n, data = REC.unpack(b)
    return cid, data[:n]


class Pair(PeerEnds):
    """The C side's fd and the test's 'bus' end."""

    def __init__(self) -> None:
        self.c, self.peer = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.peer.settimeout(5.0)

    def put(self, can_id: int, data: bytes = b"") -> None:
        self.peer.send(rec(can_id, data))

    def sent(self) -> list[tuple[int, bytes]]:
        return self._read_all(unrec, 64)


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair()
    yield p
    p.close()


def exchange(pair: Pair, *, side: str = "motor", sync_overflow: int = 240, sync_index: int = 0,
             link_every: int = 1, **lim: float) -> PdoExchange:
    limits = LoopLimits(period_s=PERIOD, **lim)  # type: ignore[arg-type]
    return PdoExchange(pair.c.fileno(), NODE, default_plan(link_every=link_every), SCALING,
                        side=side, limits=limits, sync_overflow=sync_overflow,
                        sync_index=sync_index)


def axis(kp: float = 2.0, out_limit: float = 1e9) -> Axis:
    return Axis(PidParams(kp=kp, ki=0.5, kd=0.01, d_tau=0.002, i_limit=1.0, out_limit=out_limit,
                          dt=PERIOD))


def tpdo1(sw: int, counts: int) -> bytes:
    return struct.pack("<Hi", sw, counts)


# --------------------------------------------------------------------------- the stand-in
def test_a_seqpacket_socketpair_carries_can_frame_records(pair: Pair) -> None:
    """Record boundaries are kept: two 16-byte records are two recv()s on the other end."""
    pair.peer.send(rec(0x181, b"\x01\x02"))
    pair.peer.send(rec(0x281, b"\x03"))
    assert unrec(pair.c.recv(72)) == (0x181, b"\x01\x02")   # 72: a canfd_frame buffer
    assert unrec(pair.c.recv(72)) == (0x281, b"\x03")
    assert ffi.sizeof("srt_can_rx") >= 16


# --------------------------------------------------------------------------- frames out
def test_rpdo1_then_sync_with_counter_hand_computed(pair: Pair) -> None:
    ex = exchange(pair)
    r = ex.cycle(None, 0.0, False, False, 0x0006)
    assert (r.sent, r.controlword, r.torque_permille, r.sync_counter) == (2, 6, 0, 1)
    # RPDO1 0x200 + node: controlword 0x0006 LE, target torque 0 LE; then SYNC 0x080, counter 1
    assert pair.sent() == [(0x201, bytes.fromhex("06000000")), (0x080, b"\x01")]
    ex.cycle(None, 0.001, False, False, 0x0080)
    assert pair.sent() == [(0x201, bytes.fromhex("80000000")), (0x080, b"\x02")]
    assert ex.sync_index == 2


def test_sync_counter_continues_and_wraps_at_the_overflow(pair: Pair) -> None:
    ex = exchange(pair, sync_overflow=240, sync_index=238)
    counters = []
    for _ in range(4):
        ex.cycle(None, 0.0, False, False, 0)
        counters += [d[0] for cob, d in pair.sent() if cob == 0x080]
    assert counters == [239, 240, 1, 2]


def test_sync_without_counter_is_empty(pair: Pair) -> None:
    ex = exchange(pair, sync_overflow=0)
    r = ex.cycle(None, 0.0, False, False, 0x0006)
    assert r.sync_counter == 0
    assert pair.sent() == [(0x201, bytes.fromhex("06000000")), (0x080, b"")]


@pytest.mark.parametrize(("tau", "permille"), [
    (0.0, 0), (2.5, 2), (3.5, 4), (-2.5, -2), (-3.5, -4), (2.4999, 2), (1000.0, 1000),
    (32766.5, 32766), (32767.0, 32767), (1e9, 32767), (-32768.0, -32768), (-1e9, -32768),
])
def test_torque_per_mille_rounds_to_nearest_even_and_saturates(pair: Pair, tau: float,
                                                               permille: int) -> None:
    """rated torque 1000 N*m: the per mille value is the torque in N*m."""
    io = exchange(pair).io
    io.rated_torque = 1000.0
    p = ffi.new("int32_t *")
    assert lib.srt_canio_permille(io, tau, p) == 0
    assert p[0] == permille
    assert Scaling(rated_torque=1000.0).torque_to_permille(tau) == permille


@settings(max_examples=300, deadline=None)
@given(tau=st.floats(-200.0, 200.0, allow_nan=False), link=st.booleans())
def test_torque_per_mille_equals_the_python_scaling(tau: float, link: bool) -> None:
    p = Pair()
    try:
        io = exchange(p, side="link" if link else "motor").io
        out = ffi.new("int32_t *")
        assert lib.srt_canio_permille(io, tau, out) == 0
        ref = SCALING.link_torque_to_permille(tau) if link else SCALING.torque_to_permille(tau)
        assert out[0] == ref
    finally:
        p.close()


def test_non_finite_torque_is_refused(pair: Pair) -> None:
    io = exchange(pair).io
    p = ffi.new("int32_t *")
    for x in (math.nan, math.inf, -math.inf):
        assert lib.srt_canio_permille(io, x, p) == lib.SRT_E_ARG and p[0] == 0


# --------------------------------------------------------------------------- frames in
def test_tpdos_decoded_from_hand_computed_frames(pair: Pair) -> None:
    ex = exchange(pair)
    # TPDO1: statusword 0x0237, position -123456 = 0xFFFE1DC0
    pair.put(0x181, bytes.fromhex("3702c01dfeff"))
    # TPDO2: velocity 123456 = 0x0001E240, torque -1000 = 0xFC18
    pair.put(0x281, bytes.fromhex("40e2010018fc"))
    # TPDO3: link_q 1.5f = 0x3FC00000, link_acc -2.0f = 0xC0000000
    pair.put(0x381, bytes.fromhex("0000c03f000000c0"))
    r = ex.cycle(None, 0.0, False, False, 0x0006)
    fb = ex.feedback
    assert r.received == 0b111 and r.fresh == 1
    assert (fb.statusword, fb.position, fb.velocity, fb.torque) == (0x0237, -123456, 123456,
                                                                    -1000)
    assert (fb.link_q, fb.link_acc) == (1.5, -2.0)
    assert r.position == SCALING.counts_to_motor_rad(-123456)
    assert r.position == -123456 * 2 * math.pi / CPR
    assert ex.stats.tpdos == 3 and ex.stats.complete == 1


def test_link_side_position_divides_by_the_gear(pair: Pair) -> None:
    ex = exchange(pair, side="link")
    pair.put(0x181, tpdo1(SW_OE, 987654))
    r = ex.cycle(None, 0.0, False, False, 0)
    assert r.position == SCALING.counts_to_motor_rad(987654) / SCALING.gear_ratio


@settings(max_examples=200, deadline=None)
@given(sw=st.integers(0, 0xFFFF), counts=st.integers(-2**31, 2**31 - 1),
       vel=st.integers(-2**31, 2**31 - 1), tq=st.integers(-2**15, 2**15 - 1),
       q=st.floats(width=32, allow_nan=False), a=st.floats(width=32, allow_nan=False))
def test_tpdo_decoding_equals_struct_unpack(sw: int, counts: int, vel: int, tq: int, q: float,
                                            a: float) -> None:
    p = Pair()
    try:
        ex = exchange(p)
        p.put(0x181, struct.pack("<Hi", sw, counts))
        p.put(0x281, struct.pack("<ih", vel, tq))
        p.put(0x381, struct.pack("<ff", q, a))
        r = ex.cycle(None, 0.0, False, False, 0)
        fb = ex.feedback
        assert (fb.statusword, fb.position, fb.velocity, fb.torque) == (sw, counts, vel, tq)
        assert (fb.link_q, fb.link_acc) == (q, a)
        assert r.position == SCALING.counts_to_motor_rad(counts)
    finally:
        p.close()


def test_other_frames_are_kept_for_python_in_order(pair: Pair) -> None:
    ex = exchange(pair)
    pair.put(0x701, b"\x05")                                   # heartbeat, operational
    pair.put(0x081, bytes.fromhex("1081100000000000"))         # EMCY 0x8110
    pair.put(0x581, bytes.fromhex("4b41600000000000"))         # SDO upload response
    pair.put(0x181 | CAN_ERR_FLAG, b"\x00" * 8)                # error frame: not CANopen's
    pair.put(0x181 | CAN_EFF_FLAG, tpdo1(SW_FAULT, 5))         # extended id: not a TPDO
    ex.cycle(None, 0.0, False, False, 0)
    msgs = ex.other_frames()
    assert [(m.arbitration_id, bytes(m.data)) for m in msgs] == [
        (0x701, b"\x05"), (0x081, bytes.fromhex("1081100000000000")),
        (0x581, bytes.fromhex("4b41600000000000"))]
    assert ex.stats.other_frames == 5 and ex.feedback.statusword == 0   # no TPDO decoded
    ex.cycle(None, 0.001, False, False, 0)
    assert ex.other_frames() == []                              # per cycle


def test_more_other_frames_than_the_buffer_are_counted_lost(pair: Pair) -> None:
    ex = exchange(pair)
    cap = lib.SRT_CAN_OTHER_CAP
    for i in range(cap + 5):
        pair.put(0x701, bytes((i & 0x7F,)))
    pair.put(0x181, tpdo1(SW_OE, 7))
    r = ex.cycle(None, 0.0, False, False, 0)
    assert len(ex.other_frames()) == cap and ex.stats.other_lost == 5
    assert r.fresh == 1                                          # the TPDO behind them read


def test_a_short_tpdo_is_dropped(pair: Pair) -> None:
    ex = exchange(pair)
    pair.put(0x181, b"\x37\x02\x00\x00")                        # 4 of 6 bytes
    r = ex.cycle(None, 0.0, False, False, 0)
    assert r.fresh == 0 and ex.stats.dropped == 1 and ex.feedback.statusword == 0


def test_a_late_tpdo1_is_waited_for_until_the_deadline(pair: Pair) -> None:
    """The answer to the last SYNC is owed (a first cycle sent one): the cycle waits for it."""
    ex = exchange(pair, wait_s=30.0)     # a bound against hangs, not a timing claim
    pair.put(0x181, tpdo1(SW_OE, 41))
    assert ex.cycle(None, 0.0, False, False, 0).fresh == 1     # before any SYNC: the newest
    pair.sent()

    def late() -> None:
        time.sleep(0.05)
        pair.put(0x181, tpdo1(SW_OE, 42))

    th = threading.Thread(target=late)
    th.start()
    r = ex.cycle(None, 0.0, False, False, 0)   # cffi releases the GIL: the thread runs
    th.join()
    assert r.fresh == 1 and ex.feedback.position == 42 and ex.stats.polls >= 1


def test_without_tpdo1_the_wait_ends_at_the_deadline(pair: Pair) -> None:
    ex = exchange(pair, wait_s=0.002)
    pair.put(0x181, tpdo1(SW_OE, 41))
    ex.cycle(None, 0.0, False, False, 0)
    pair.put(0x281, struct.pack("<ih", 1, 2))                    # TPDO2 alone does not end it
    r = ex.cycle(None, 0.0, False, False, 0)
    assert r.fresh == 0 and r.received == 0b10 and r.sent == 2


# --------------------------------------------------------------------------- the tick
def test_engagement_resets_the_queue_at_the_measurement_and_ticks(pair: Pair) -> None:
    ex = exchange(pair)
    ax, ref = axis(), axis()
    counts = 10_000
    pair.put(0x181, tpdo1(SW_OE, counts))
    r = ex.cycle(ax, 0.0, True, False, 0x0007)
    q = SCALING.counts_to_motor_rad(counts)
    assert (r.engaged_now, r.ticked, r.guard, r.controlword) == (1, 1, 0, 0x000F)
    assert ax.out.ref.q == q and ax.out.error == 0.0            # holds where the drive is
    # the next tick, engaged, measurement 200 counts below: the same as the Python path
    ref.reset(0.0, q)
    ref.tick_raw(0.0, q)
    pair.sent()
    pair.put(0x181, tpdo1(SW_OE, counts - 200))
    r = ex.cycle(ax, PERIOD, True, True, 0x0007)
    ref.tick_raw(PERIOD, SCALING.counts_to_motor_rad(counts - 200))
    assert r.engaged_now == 0 and ax.out.tau == ref.out.tau and ax.out.tau > 0
    frames = pair.sent()
    assert frames[0] == (0x201, struct.pack("<Hh", 0x000F, SCALING.torque_to_permille(ref.out.tau)))
    assert frames[1][0] == 0x080


def test_no_tick_until_operation_enabled(pair: Pair) -> None:
    ex = exchange(pair)
    ax = axis()
    pair.put(0x181, tpdo1(SW_RTSO, 0))
    r = ex.cycle(ax, 0.0, True, False, 0x0007)
    assert (r.ticked, r.guard, r.controlword, r.torque_permille) == (0, 0, 0x0007, 0)
    assert pair.sent()[0] == (0x201, bytes.fromhex("07000000")) and ax.ticks == 0


def test_drive_fault_bit_gives_zero_torque_and_shutdown(pair: Pair) -> None:
    ex = exchange(pair)
    pair.put(0x181, tpdo1(SW_FAULT, 0))
    r = ex.cycle(axis(), 0.0, True, True, 0x000F)
    assert (r.ticked, exch.guard_name(r.guard), r.controlword) == (0, "drive-fault", 0x0006)
    assert pair.sent()[0] == (0x201, bytes.fromhex("06000000"))


def test_stale_feedback_holds_the_pid_then_zero_torque(pair: Pair) -> None:
    """A tick without TPDO1 keeps the last measurement (marked stale, never fed to the PID as
    new): the PID terms of the last fresh tick are held and the feed-forward follows the
    reference; the feedback timeout then zeroes the torque."""
    ex = exchange(pair, feedback_timeout_ticks=3)
    ax = axis()
    pair.put(0x181, tpdo1(SW_OE, 1000))
    ex.cycle(ax, 0.0, True, False, 0)
    q0 = SCALING.counts_to_motor_rad(1000)
    # a ramp starting now so that the reference moves
    from servo_rt.planner import Waypoint, plan_septic

    ax.push(plan_septic([Waypoint(q0, 0, 0, 0, 0.5), Waypoint(q0 + 1.0, 0, 0, 0)], t0=0.0))
    pair.put(0x181, tpdo1(SW_OE, 1000))
    ex.cycle(ax, PERIOD, True, True, 0)
    held = (ax.out.tau_p, ax.out.tau_i, ax.out.tau_d)
    integ = ax.cdata.pid.integ
    for k in range(2, 5):
        r = ex.cycle(ax, k * PERIOD, True, True, 0)
        assert r.fresh == 0 and r.missing == k - 1 and r.position == q0
        if k < 4:
            assert r.ticked == 1 and r.stale == 1 and r.guard == 0
            assert (ax.out.tau_p, ax.out.tau_i, ax.out.tau_d) == held
            assert ax.cdata.pid.integ == integ and ax.cdata.pid.held == k - 1
            assert ax.out.tau == sum(held) + ax.out.tau_ff
    assert (r.ticked, exch.guard_name(r.guard), r.torque_permille, r.controlword) == \
        (0, "feedback-lost", 0, 0x0006)
    assert ex.stats.stale == 2
    # the drive answers again: the first answer after the gap may answer an older SYNC (it
    # stays stale); when the next one comes while one is still owed, those are given up
    pair.put(0x181, tpdo1(SW_OE, 1001))
    r = ex.cycle(ax, 5 * PERIOD, True, True, 0)
    assert r.fresh == 0 and ex.stats.resyncs == 0
    pair.put(0x181, tpdo1(SW_OE, 1002))
    r = ex.cycle(ax, 6 * PERIOD, True, True, 0)
    assert r.fresh == 1 and r.missing == 0 and r.stale == 0 and ex.stats.resyncs == 1
    assert ex.feedback.position == 1002


def test_an_answer_to_an_older_sync_is_not_taken_for_the_last_one(pair: Pair) -> None:
    """After a stall (a catch-up burst) the TPDO that arrives may answer an earlier SYNC: the
    measurement is fresh only when every SYNC sent has had its TPDO1."""
    ex = exchange(pair)
    pair.put(0x181, tpdo1(SW_OE, 1))
    assert ex.cycle(None, 0.0, False, False, 0).fresh == 1              # SYNC 1 out
    assert ex.cycle(None, PERIOD, False, False, 0).fresh == 0           # SYNC 2 out, none in
    pair.put(0x181, tpdo1(SW_OE, 2))                                    # the answer to SYNC 1
    r = ex.cycle(None, 2 * PERIOD, False, False, 0)                     # SYNC 3 out
    assert r.fresh == 0 and r.received == 1 and ex.feedback.position == 2
    pair.put(0x181, tpdo1(SW_OE, 3))                                    # SYNC 2's
    pair.put(0x181, tpdo1(SW_OE, 4))                                    # SYNC 3's
    r = ex.cycle(None, 3 * PERIOD, False, False, 0)
    assert r.fresh == 1 and ex.feedback.position == 4 and ex.stats.resyncs == 0
    assert r.position == SCALING.counts_to_motor_rad(4)


def test_following_error_guard_zeroes_the_torque_of_that_tick(pair: Pair) -> None:
    ex = exchange(pair, following_error_rad=0.01)
    ax = axis()
    pair.put(0x181, tpdo1(SW_OE, 0))
    ex.cycle(ax, 0.0, True, False, 0)
    pair.put(0x181, tpdo1(SW_OE, 200))          # 0.019 rad away from the held reference
    r = ex.cycle(ax, PERIOD, True, True, 0)
    assert r.ticked == 1 and exch.guard_name(r.guard) == "following-error"
    assert (r.torque_permille, r.controlword) == (0, 0x0006) and ax.out.tau != 0


def test_saturation_guard_after_n_ticks(pair: Pair) -> None:
    ex = exchange(pair, saturation_ticks=3)
    ax = axis(kp=100.0, out_limit=0.05)
    pair.put(0x181, tpdo1(SW_OE, 0))
    ex.cycle(ax, 0.0, True, False, 0)
    guards = []
    for k in range(1, 5):
        pair.put(0x181, tpdo1(SW_OE, 5000))
        r = ex.cycle(ax, k * PERIOD, True, True, 0)
        guards.append(exch.guard_name(r.guard))
    assert guards == ["none", "none", "torque-saturated", "torque-saturated"]


# --------------------------------------------------------------------------- errors
def test_a_closed_peer_raises_like_python_can(pair: Pair) -> None:
    ex = exchange(pair)
    pair.peer.close()
    with pytest.raises(can.CanOperationError, match="transmit an RPDO"):
        ex.cycle(None, 0.0, False, False, 0)


def test_a_bad_fd_raises() -> None:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    fd = s.fileno()
    ex = PdoExchange(fd, NODE, default_plan(), SCALING, side="motor",
                      limits=LoopLimits(period_s=PERIOD), sync_overflow=240)
    s.close()
    with pytest.raises(can.CanOperationError, match="receive"):
        ex.cycle(None, 0.0, False, False, 0)


def test_bad_configuration_is_refused(pair: Pair) -> None:
    from servo_rt.canopen.master import PdoPlan, PdoSpec
    from servo_rt.cia402 import objects as o
    from servo_rt.errors import CoreError

    no_cw = PdoPlan(default_plan().tpdos, (PdoSpec(((o.TARGET_TORQUE, 0),)),))
    with pytest.raises(InputError, match="controlword in RPDO1"):
        PdoExchange(pair.c.fileno(), NODE, no_cw, SCALING, side="motor",
                     limits=LoopLimits(period_s=PERIOD))
    with pytest.raises(InputError, match="side"):
        PdoExchange(pair.c.fileno(), NODE, default_plan(), SCALING, side="load",
                     limits=LoopLimits(period_s=PERIOD))
    with pytest.raises(CoreError):
        PdoExchange(pair.c.fileno(), NODE, default_plan(), SCALING, side="motor",
                     limits=LoopLimits(period_s=0.0))
    plan = default_plan()
    too_many = PdoPlan(plan.tpdos * 2, plan.rpdos)               # 6 TPDOs > 4
    with pytest.raises(InputError, match="6 TPDOs"):
        PdoExchange(pair.c.fileno(), NODE, too_many, SCALING, side="motor",
                     limits=LoopLimits(period_s=PERIOD))


# --------------------------------------------------------------------------- the bus endpoint
def test_the_bus_socket_where_there_is_one_else_the_python_transport(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from servo_rt.daemon.transport import bus_endpoint

    bus = can.Bus(interface="virtual", channel="srt-canio-test")
    try:
        monkeypatch.delenv(exch.ENV, raising=False)
        # the configuration decides unless the environment or the caller says otherwise
        assert exch.wanted(None) is None
        assert exch.wanted(None, "c") is True and exch.wanted(None, "python") is False
        ep = bus_endpoint(bus, "auto", "axis.toml")      # virtual has no socket: bridged
        assert ep.transport is not None and "Python transport" in ep.how
        ep.close()
        with pytest.raises(InputError, match="loop.exchange.*required.*VirtualBus, which has no socket"):
            bus_endpoint(bus, "c", "axis.toml")
        monkeypatch.setenv(exch.ENV, "auto")
        assert exch.wanted(None, "c") is None
        bus_endpoint(bus, "c", "axis.toml").close()
        with pytest.raises(InputError, match="no socket for C"):
            bus_endpoint(bus, "auto", "axis.toml", fast=True)
        monkeypatch.setenv(exch.ENV, "1")
        with pytest.raises(InputError, match="required"):
            bus_endpoint(bus, "auto", "axis.toml")
        monkeypatch.setenv(exch.ENV, "0")
        assert exch.wanted(None) is False and exch.wanted(True) is True
    finally:
        bus.shutdown()
