"""The C exchange's RPDO layout per mode (csrc/canio.c srt_canio_rpdos): what goes out in
CSP, CSV and IP, byte for byte, against the tick's own output converted with
servo_rt.cia402.units.Scaling (the Python path's one place for units)."""
from __future__ import annotations

import struct
from collections.abc import Iterator

import pytest

from servo_rt.canopen.master import PdoPlan, PdoSpec, default_plan
from servo_rt.cia402 import objects as o
from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis
from servo_rt.core.control import FeedForward, PidParams
from servo_rt.daemon import exchange as exch
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.planner import Waypoint, plan_septic

from .test_canio import NODE, PERIOD, SW_FAULT, SW_OE, Pair, tpdo1

SCALING = Scaling(counts_per_rev=65536, gear_ratio=50.0, rated_torque=0.318)
CW, TPOS, TVEL, TQOFF, VOFF = ((o.CONTROLWORD, 0), (o.TARGET_POSITION, 0),
                               (o.TARGET_VELOCITY, 0), (o.TORQUE_OFFSET, 0),
                               (o.VELOCITY_OFFSET, 0))
IP = (o.IP_DATA, 1)
TPDOS = default_plan(link_every=0).tpdos
PLANS = {
    o.Mode.CSP: PdoPlan(TPDOS, (PdoSpec((CW, TPOS, TQOFF)), PdoSpec((VOFF,)))),
    o.Mode.CSV: PdoPlan(TPDOS, (PdoSpec((CW, TVEL)), PdoSpec((TQOFF,)))),
    o.Mode.IP: PdoPlan(TPDOS, (PdoSpec((CW, IP, TQOFF)),)),
}


@pytest.fixture
def pair() -> Iterator[Pair]:
    p = Pair()
    yield p
    p.close()


def exchange(pair: Pair, mode: o.Mode, side: str = "motor",
             csv_gain: float = 0.0) -> PdoExchange:
    return PdoExchange(pair.c.fileno(), NODE, PLANS[mode], SCALING, side=side,
                       limits=LoopLimits(period_s=PERIOD), sync_overflow=0, mode=mode,
                       csv_gain_per_s=csv_gain)


def moving_axis(q0: float) -> Axis:
    """No PID (the drive closes the loops), a feed-forward."""
    ff = FeedForward.from_gains(2e-6, 1e-4, 0.02, 0.1, k=1.0)
    return Axis(PidParams(kp=0.0, ki=0.0, kd=0.0, out_limit=1e3, dt=PERIOD), ff, q0=q0)


def engage_and_move(pair: Pair, ex: PdoExchange, ax: Axis, counts: int) -> None:
    """Engage at the measurement, then a move from there starting at t = 0, ticked mid-way."""
    pair.put(0x181, tpdo1(SW_OE, counts))
    ex.cycle(ax, 0.0, True, False, 0x0007)
    q0 = ax.out.ref.q
    ax.push(plan_septic([Waypoint(q0, 0, 0, 0, 0.2), Waypoint(q0 + 3.0, 0, 0, 0)], t0=0.0))
    pair.sent()
    pair.put(0x181, tpdo1(SW_OE, counts))
    ex.cycle(ax, 0.1, True, True, 0x0007)


@pytest.mark.parametrize("side", ["motor", "link"])
def test_csp_sends_the_reference_and_the_feed_forward_as_offsets(pair: Pair, side: str) -> None:
    ex = exchange(pair, o.Mode.CSP, side)
    counts = 12_345
    to_rad = SCALING.counts_to_motor_rad if side == "motor" else SCALING.counts_to_link_rad
    ax = moving_axis(to_rad(counts))
    engage_and_move(pair, ex, ax, counts)
    out = ax.out
    assert out.ref.v > 0.1 and out.tau_ff != 0.0            # mid-move: the offsets matter
    if side == "motor":
        pos, vel = SCALING.motor_rad_to_counts(out.q_cmp), SCALING.motor_rad_s_to_counts_per_s(out.ref.v)
        tq = SCALING.torque_to_permille(out.tau_ff)
    else:
        pos = SCALING.link_rad_to_counts(out.q_cmp)
        vel = SCALING.motor_rad_s_to_counts_per_s(out.ref.v * SCALING.gear_ratio)
        tq = SCALING.link_torque_to_permille(out.tau_ff)
    frames = pair.sent()
    assert frames == [(0x201, struct.pack("<Hih", 0x000F, pos, tq)),
                      (0x301, struct.pack("<i", vel)), (0x080, b"")]
    r = ex.res
    assert (r.target_counts, r.velocity_counts, r.offset_permille, r.torque_permille) == \
        (pos, vel, tq, 0)


def test_csv_sends_the_reference_velocity_and_ip_the_reference_position(pair: Pair) -> None:
    gain = 40.0                                             # 1/s
    ex = exchange(pair, o.Mode.CSV, csv_gain=gain)
    ax = moving_axis(0.0)
    engage_and_move(pair, ex, ax, 0)
    assert abs(ax.out.error) > 1e-3                         # the drive lags (it did not move)
    vel = SCALING.motor_rad_s_to_counts_per_s(ax.out.ref.v + gain * ax.out.error)
    tq = SCALING.torque_to_permille(ax.out.tau_ff)
    assert pair.sent() == [(0x201, struct.pack("<Hi", 0x000F, vel)),
                           (0x301, struct.pack("<h", tq)), (0x080, b"")]
    pair2 = Pair()
    try:
        ex = exchange(pair2, o.Mode.IP)
        ax = moving_axis(0.0)
        engage_and_move(pair2, ex, ax, 0)
        pos = SCALING.motor_rad_to_counts(ax.out.q_cmp)
        tq = SCALING.torque_to_permille(ax.out.tau_ff)
        # IP: controlword bit 4 (enable ip mode) while ticking
        assert pair2.sent() == [(0x201, struct.pack("<Hih", 0x001F, pos, tq)), (0x080, b"")]
    finally:
        pair2.close()


def test_csp_not_ticking_or_faulted_holds_the_measured_position(pair: Pair) -> None:
    ex = exchange(pair, o.Mode.CSP)
    pair.put(0x181, tpdo1(0x0231, -4321))                  # ready to switch on: no tick
    r = ex.cycle(moving_axis(0.0), 0.0, True, False, 0x0007)
    assert r.ticked == 0
    assert pair.sent() == [(0x201, struct.pack("<Hih", 0x0007, -4321, 0)),
                           (0x301, struct.pack("<i", 0)), (0x080, b"")]
    pair.put(0x181, tpdo1(SW_FAULT, 777))
    r = ex.cycle(moving_axis(0.0), PERIOD, True, True, 0x000F)
    assert exch.guard_name(r.guard) == "drive-fault"
    assert pair.sent()[0] == (0x201, struct.pack("<Hih", 0x0006, 777, 0))


def test_a_mode_the_exchange_does_not_drive_is_refused(pair: Pair) -> None:
    from servo_rt.core import ffi, lib

    io = ffi.new("srt_canio *")
    assert lib.srt_canio_init(io, pair.c.fileno(), 1) == 0
    assert lib.srt_canio_set_mode(io, 1, 0.0) == lib.SRT_E_ARG     # profile position
    assert lib.srt_canio_set_mode(io, 9, -1.0) == lib.SRT_E_ARG    # a negative gain
    assert lib.srt_canio_set_mode(io, 8, 0.0) == 0
    f32 = ffi.new("uint8_t[]", [lib.SRT_CAN_T_F32])
    fld = ffi.new("uint8_t[]", [lib.SRT_CAN_R_TARGET_TORQUE])
    assert lib.srt_canio_add_rpdo(io, 0x201, 1, f32, fld) == lib.SRT_E_ARG   # no REAL32 out
