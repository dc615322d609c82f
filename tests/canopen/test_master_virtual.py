"""Our master and the simulated drive in one process over python-can's `virtual` bus."""
from __future__ import annotations

import time

import pytest

from servo_rt.canopen.consumers import HeartbeatConsumer
from servo_rt.canopen.master import Master
from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis, CyclicStateWalker
from servo_rt.cia402.statemachine import State


def test_boot_configure_enable_move(virtual_drive) -> None:  # type: ignore[no-untyped-def]
    bus = virtual_drive.client_bus()
    m = Master(bus, 1).open()
    try:
        m.reset_and_wait_bootup()
        axis = Cia402Axis(m, AxisSetup(link_every=2))
        scaling = axis.configure()
        assert scaling.counts_per_rev == 16384 and scaling.gear_ratio == 100
        assert m.bus_load is not None and m.bus_load.load == pytest.approx((65 + 115 + 115 + 135 / 2 + 95) / 500)
        axis.start()
        cx = m.start_cyclic()
        walker = CyclicStateWalker(State.OPERATION_ENABLED)
        moving = 0
        for _ in range(2000):
            cx.send_sync()
            cx.wait(time.monotonic() + 0.05)
            cw = walker.controlword(cx.feedback.statusword)
            if cw == 0x0F and walker.cw == 0x0F:
                moving += 1
            tq = 100 if 0 < moving <= 100 else (-100 if 100 < moving <= 200 else 0)
            cx.send_rpdo(1, cw, tq)
            if moving > 220:
                break
        m.stop_cyclic()
    finally:
        m.close()
        bus.shutdown()
    recs = virtual_drive.records
    assert recs[-1].state == "OPERATION_ENABLED"
    # rest-to-rest: 0.1 N*m for 100 periods, -0.1 N*m for 100: q = tau/J * T^2 = 25 rad
    assert recs[-1].motor_q == pytest.approx(0.1 / 1e-4 * (100 * 5e-4) ** 2, rel=1e-6)
    assert abs(recs[-1].motor_v) < 1e-9
    assert virtual_drive.drive.stats.frames_dropped == 0


def test_heartbeat_consumer_timeout_and_bootup() -> None:
    hb = HeartbeatConsumer(timeout=0.1)
    hb.watch(1)
    boots: list[int] = []
    hb.on_bootup = boots.append
    hb.on_frame(1, b"\x00", 0.0)
    hb.on_frame(1, b"\x7f", 0.05)
    assert hb.check(0.14) == [] and boots == [1]
    assert hb.check(0.16) == [1]
    assert hb.check(0.2) == []                 # reported once
    hb.on_frame(1, b"\x05", 0.3)
    assert not hb.nodes[1].lost
    hb.on_frame(1, b"\x05\x00", 0.3)
    assert hb.dropped == 1


def test_a_heartbeat_watch_restarted_counts_its_timeout_from_then() -> None:
    """After a gap in which nobody read the bus (boot -> servo thread), the timeout counts
    from the restart, not from the last sighting; a node already lost stays lost."""
    from servo_rt.canopen import frames as fr
    from servo_rt.canopen.consumers import HeartbeatConsumer

    hb = HeartbeatConsumer(timeout=0.3)
    hb.watch(1)
    hb.watch(2)
    hb.on_frame(1, fr.encode_heartbeat(fr.NmtState.OPERATIONAL), 0.0)
    hb.on_frame(2, fr.encode_heartbeat(fr.NmtState.OPERATIONAL), 0.0)
    assert hb.check(0.5) == [1, 2]                     # without the restart: both lost
    hb = HeartbeatConsumer(timeout=0.3)
    hb.on_frame(1, fr.encode_heartbeat(fr.NmtState.OPERATIONAL), 0.0)
    hb.restart(1.0)
    assert hb.check(1.2) == [] and hb.check(1.4) == [1]
    hb.restart(2.0)
    assert hb.nodes[1].lost and hb.nodes[1].last_seen == 1.0 and hb.check(2.1) == []
