"""The excitation request of the C servo thread (srt_servo_post_excite, csrc/servo.c), cycles
stepped by hand on socketpairs (tests/daemon/test_servo_thread.py's Rig): the torque sent is
the loop's plus the table's, and the first tick beyond the window, the velocity or the torque
budget sends zero torque and holds the measured position from the next tick on. Reference: a
separate Axis ticked with the same measurements, the limits checked in Python."""
from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from servo_rt.core import PidParams, ffi, lib
from servo_rt.planner import Waypoint, plan_septic
from tests.daemon.test_canio import PERIOD, SCALING, SW_OE, SW_RTSO, axis, tpdo1
from tests.daemon.test_servo_thread import Rig, _rpdo

GAINS = PidParams(kp=0.5, ki=0.2, kd=0.004, d_tau=0.002, i_limit=0.5, out_limit=1e9, dt=PERIOD)


def tpdo2(velocity_counts: int) -> bytes:
    return struct.pack("<ih", velocity_counts, 0)        # velocity actual, torque actual


def excite(table: np.ndarray, k0: int, center: float, window: float, v_max: float,
           tau_max: float, pid: PidParams | None) -> Any:
    return ffi.new("srt_servo_excite *", {
        "table": ffi.cast("double *", ffi.from_buffer(table)), "start_index": k0,
        "n": table.size, "set_pid": 1 if pid is not None else 0, "center": center,
        "window": window, "v_max": v_max, "tau_max": tau_max,
        "pid": pid.to_c()[0] if pid is not None else ffi.new("srt_pid_params *")[0]})


class Engaged:
    """Rig with axis 0 enabled and holding 0 rad, and its reference Axis."""

    def __init__(self) -> None:
        self.rig = Rig(following_error_rad=1e9)
        r = self.rig
        r.servo.post("enable")
        r.cycle({0: tpdo1(SW_RTSO, 0), 1: tpdo1(SW_RTSO, 0)})
        r.cycle({0: tpdo1(SW_OE, 0), 1: tpdo1(SW_OE, 0)})     # engages, holds 0 rad
        self.ref = axis()
        t = (r.k - 1) * PERIOD
        self.ref.reset(t, 0.0)
        self.ref.tick_raw(t, 0.0)

    def step(self, counts: int, vel: int) -> tuple[float, int]:
        """One cycle with this measurement; (the reference loop's torque, per mille sent)."""
        r = self.rig
        r.pairs[0].put(0x281, tpdo2(vel))
        out = r.cycle({0: tpdo1(SW_OE, counts), 1: tpdo1(SW_OE, 0)})
        self.ref.tick_raw((r.k - 1) * PERIOD, SCALING.counts_to_motor_rad(counts))
        return float(self.ref.out.tau), _rpdo(out[0])[1]


@pytest.fixture
def engaged() -> Iterator[Engaged]:
    e = Engaged()
    yield e
    e.rig.close()


@settings(max_examples=120, deadline=None)
@given(steps=st.lists(st.integers(-3000, 3000), min_size=40, max_size=40),
       vels=st.lists(st.integers(-600_000, 600_000), min_size=40, max_size=40),
       table=st.lists(st.floats(-0.3, 0.3), min_size=30, max_size=30),
       window=st.floats(0.2, 3.0), v_max=st.floats(5.0, 60.0), tau_max=st.floats(0.05, 1.0),
       only=st.sampled_from(["all", "window", "velocity", "torque"]), set_pid=st.booleans())
def test_excitation_adds_the_table_and_stops_on_the_first_tick_beyond_a_limit(
        steps: list[int], vels: list[int], table: list[float], window: float, v_max: float,
        tau_max: float, only: str, set_pid: bool) -> None:
    # `only`: the other two budgets out of reach, so that each limit is met on its own too
    far = 1e9
    window = window if only in ("all", "window") else far
    v_max = v_max if only in ("all", "velocity") else far
    tau_max = tau_max if only in ("all", "torque") else far
    e = Engaged()
    try:
        r, ref = e.rig, e.ref
        tab = np.array(table)
        k0 = r.k + 3
        pid = GAINS if set_pid else None
        r.servo.post_excite(0, excite(tab, k0, 0.0, window, v_max, tau_max, pid))
        counts = np.cumsum(steps)
        stopped_at = None
        q_stop = 0.0
        for i, (c, vel) in enumerate(zip(counts.tolist(), vels)):
            k = r.k
            if pid is not None and k == k0:
                ref.cdata.pid.p = pid.to_c()[0]
            tau, permille = e.step(int(c), int(vel))
            q = SCALING.counts_to_motor_rad(int(c))
            v = vel * SCALING.rad_per_count
            j = k - k0
            if stopped_at is None and 0 <= j < tab.size:
                cmd = tau + tab[j]
                if abs(q) > window or abs(v) > v_max or abs(cmd) > tau_max:
                    stopped_at = k
                    q_stop = q
                    assert permille == 0, i
                    # the reference mirrors the C hold: the queue at the measured position
                    lib.srt_queue_reset(ffi.addressof(ref.cdata, "queue"), k * PERIOD,
                                        ffi.new("srt_state *", {"q": q}))
                    a = r.servo.axis_status(0)
                    assert a.exc_state == lib.SRT_EXC_STOPPED and a.exc_index == k
                    want = (lib.SRT_EXC_LIMIT_WINDOW if abs(q) > window else
                            lib.SRT_EXC_LIMIT_VELOCITY if abs(v) > v_max else
                            lib.SRT_EXC_LIMIT_TORQUE)
                    assert a.exc_limit == want
                else:
                    assert permille == SCALING.torque_to_permille(cmd), i
            else:
                assert permille == SCALING.torque_to_permille(tau), i
        a = r.servo.axis_status(0)
        if stopped_at is None:
            assert a.exc_state == lib.SRT_EXC_DONE and a.exc_first == k0
            assert a.exc_index == k0 + tab.size - 1
        else:
            assert a.ref[0] == q_stop and a.ref[1] == 0.0
        s = r.servo.samples()
        s = s[s["axis"] == 0]
        inside = (s["index"] >= k0) & (s["index"] < (stopped_at or k0 + tab.size))
        np.testing.assert_array_equal(s["tau_exc"][inside], tab[s["index"][inside] - k0])
        assert np.all(s["tau_exc"][~inside] == 0.0)
    finally:
        e.rig.close()


def test_a_late_request_runs_nothing_and_a_busy_slot_is_refused(engaged: Engaged) -> None:
    r = engaged.rig
    tab = np.full(5, 0.01)
    k0 = r.k                    # applied in the cycle of index r.k: on time
    r.servo.post_excite(0, excite(tab, k0 - 1, 0.0, 1.0, 1e3, 1.0, None))
    with pytest.raises(OverflowError):
        r.servo.post_excite(0, excite(tab, k0 + 5, 0.0, 1.0, 1e3, 1.0, None))
    tau, permille = engaged.step(0, 0)
    assert r.servo.axis_status(0).exc_state == lib.SRT_EXC_LATE
    assert permille == SCALING.torque_to_permille(tau)            # nothing added
    r.servo.post_excite(0, excite(tab, r.k + 1, 0.0, 1.0, 1e3, 1.0, None))
    engaged.step(0, 0)
    assert r.servo.axis_status(0).exc_state == lib.SRT_EXC_ARMED


@pytest.mark.parametrize("field, value", [("window", 0.0), ("v_max", -1.0),
                                          ("tau_max", math.nan), ("center", math.inf)])
def test_bad_requests_are_refused(engaged: Engaged, field: str, value: float) -> None:
    tab = np.zeros(3)
    e = excite(tab, engaged.rig.k + 2, 0.0, 1.0, 1.0, 1.0, None)
    setattr(e, field, value)
    assert lib.srt_servo_post_excite(engaged.rig.servo.cdata, 0, e, 1) == lib.SRT_E_ARG
    bad = np.array([0.0, math.nan, 0.0])
    assert lib.srt_servo_post_excite(engaged.rig.servo.cdata, 0, excite(
        bad, engaged.rig.k + 2, 0.0, 1.0, 1.0, 1.0, None), 1) == lib.SRT_E_ARG
    gains = PidParams(kp=1.0, ki=0.0, kd=0.0, d_tau=0.0, i_limit=0.0, out_limit=1.0, dt=PERIOD)
    eg = excite(tab, engaged.rig.k + 2, 0.0, 1.0, 1.0, 1.0, gains)
    eg.pid.kp = -1.0
    assert lib.srt_servo_post_excite(engaged.rig.servo.cdata, 0, eg, 1) == lib.SRT_E_ARG
    # a plain command cannot arm an excitation (the request slot would be stale)
    cmd = ffi.new("srt_servo_cmd *", {"gen": 1, "kind": lib.SRT_CMD_EXCITE, "axis": 0})
    assert lib.srt_servo_post(engaged.rig.servo.cdata, cmd) == lib.SRT_E_ARG


def test_a_stop_command_aborts_the_excitation(engaged: Engaged) -> None:
    r = engaged.rig
    r.axes[0].push(plan_septic([Waypoint(0.0, 0, 0, 0, 0.05), Waypoint(0.05, 0, 0, 0)],
                               t0=r.k * PERIOD))
    tab = np.full(50, 0.01)
    r.servo.post_excite(0, excite(tab, r.k + 1, 0.0, 1.0, 1e3, 1.0, None))
    for _ in range(5):
        engaged.step(0, 0)
    assert r.servo.axis_status(0).exc_state == lib.SRT_EXC_ACTIVE
    r.servo.post("stop")
    engaged.step(0, 0)
    assert r.servo.axis_status(0).exc_state == lib.SRT_EXC_ABORTED
