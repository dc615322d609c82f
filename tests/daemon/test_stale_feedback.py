"""Stale feedback is never fed to the PID as if it were fresh (issue 9, item 4).

The servo thread's cycle is stepped by hand on a socketpair; the test plays the drive: it reads
the RPDO (target torque), steps the example's harmonic-drive arm (plant-sim.toml, the C plant)
one period and answers with TPDO1 (statusword, encoder counts). The paper's move (162 rad motor
side in 0.82 s, septic + feed-forward + PID of the example axis-sim.toml) is run once with every
answer on time and once with bursts of 1, 2 and 3 answers delivered late (they come in, in
order, with the answer of the tick after the burst), as a loaded bus or a late drive does. The
torque of the disturbed run must stay within 10 % of the undisturbed run's peak and never
reach the limit; the stale ticks are counted."""
from __future__ import annotations

import math
import struct

import numpy as np

from servo_rt.canopen.master import default_plan
from servo_rt.cia402.units import Scaling
from servo_rt.core import Axis, ffi, lib
from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.daemon.motion import feedforward_of
from servo_rt.daemon.servo import ServoSettings, ServoThread
from servo_rt.drive import DriveConfig
from servo_rt.drive.process import make_plant
from servo_rt.planner import Waypoint, plan_septic

from .test_canio import SW_OE, Pair

PERIOD = 0.0005
MOVE = (162.0, 0.82)        # rad motor side, s


def _run(late: set[int], repeat_old: bool = False) -> tuple[np.ndarray, int, float]:
    """(torque per tick in N*m, stale ticks, torque limit): the answers of the ticks in
    ``late`` are held back until the first tick after them that is not late (with
    ``repeat_old``: dropped, and the last answer sent again in their place)."""
    cfg = load_config(str(example_config_path()))
    ax_cfg = cfg.axes[0]
    drive_cfg = DriveConfig.load(example_config_path().with_name("plant-sim.toml"))
    plant = make_plant(drive_cfg)
    scaling = Scaling(drive_cfg.encoder_counts, drive_cfg.gear_motor_revs /
                      drive_cfg.gear_shaft_revs, drive_cfg.rated_torque_mNm / 1000)
    ff = feedforward_of(ax_cfg)
    axis = Axis(ax_cfg.pid_params(PERIOD), ff, ff_enabled=True,
                ref_mode="motor" if ax_cfg.feedforward.reference == "motor" else "load")
    pair = Pair()
    try:
        ex = PdoExchange(pair.c.fileno(), 1, default_plan(), scaling, side="motor",
                         limits=LoopLimits(period_s=PERIOD, feedback_timeout_ticks=20,
                                           following_error_rad=ax_cfg.limits.following_error_rad))
        servo = ServoThread(ServoSettings(period_s=PERIOD))
        b = servo.add_bus(pair.c.fileno(), sync_overflow=240)
        servo.add_axis(ex.io, axis.cdata, b)
        timing = ffi.new("srt_tick_timing *")
        m = plant.reset()
        pending: list[bytes] = []
        last = b""
        taus = []
        n = round((MOVE[1] + 0.5) / PERIOD)
        servo.post("enable")
        t_move = None
        for k in range(n):
            counts = round(m.motor_q / scaling.rad_per_count)
            answer = struct.pack("<Hi", SW_OE, counts)
            if repeat_old:
                if k not in late:
                    last = answer
                pair.put(0x181, last or answer)
            else:
                pending.append(answer)
                if k not in late:
                    for data in pending:
                        pair.put(0x181, data)
                    pending.clear()
            timing.index = k
            timing.deadline_ns = lib.srt_rt_now_ns()
            assert lib.srt_servo_cycle(servo.cdata, timing) == 0
            if t_move is None and servo.axis_status(0).engaged:
                q0 = servo.axis_status(0).meas
                t_move = (k + 1) * PERIOD
                axis.push(plan_septic([Waypoint(q0, 0, 0, 0, MOVE[1]),
                                       Waypoint(q0 + MOVE[0], 0, 0, 0)], t0=t_move))
            frames = pair.sent()
            _, pm = struct.unpack("<Hh", frames[0][1][:4])
            tau = pm * scaling.rated_torque / 1000.0
            taus.append(tau)
            m = plant.step(tau, PERIOD)
        st = servo.axis_status(0)
        assert st.fault == 0, st
        return np.array(taus), st.stale_ticks, ax_cfg.limits.torque_nm
    finally:
        pair.close()


def test_late_tpdos_do_not_make_torque_bursts() -> None:
    base, stale0, limit = _run(set())
    # bursts of 1, 2 and 3 late answers every 30 ms through the move (0.1 .. 0.8 s)
    late: set[int] = set()
    for i, k0 in enumerate(range(round(0.1 / PERIOD), round(0.8 / PERIOD), 60)):
        late |= set(range(k0, k0 + 1 + i % 3))
    dist, stale, _ = _run(late)
    peak = np.abs(base).max()
    diff = np.abs(dist - base).max()
    print(f"\nundisturbed peak {peak:.4g} N*m; {len(late)} late answers -> {stale} stale ticks; "
          f"largest torque difference {diff:.3g} N*m ({100 * diff / peak:.1f} % of the peak); "
          f"disturbed peak {np.abs(dist).max():.4g} N*m (limit {limit:g})")
    assert stale0 == 0 and stale == len(late)
    assert diff <= 0.10 * peak
    assert np.abs(dist).max() < 0.5 * limit
    assert math.isfinite(diff)


def test_the_same_delays_fed_as_fresh_positions_do_burst() -> None:
    """The control: the same late answers, but the drive repeats its last position on time
    (an old position that looks fresh, what the PID saw before this change). The torque
    then departs from the undisturbed run by far more than 10 %: the scenario is sensitive
    to what the stale ticks do."""
    base, _, _ = _run(set())
    late: set[int] = set()
    for i, k0 in enumerate(range(round(0.1 / PERIOD), round(0.8 / PERIOD), 60)):
        late |= set(range(k0, k0 + 1 + i % 3))
    old, stale, _ = _run(late, repeat_old=True)
    diff = np.abs(old - base).max()
    print(f"\nold positions fed as fresh: largest torque difference {diff:.3g} N*m "
          f"({100 * diff / np.abs(base).max():.0f} % of the peak)")
    assert stale == 0 and diff > 0.10 * np.abs(base).max()
