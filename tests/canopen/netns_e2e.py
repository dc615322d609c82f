"""End-to-end run inside a private network namespace (started by test_e2e_netns.py).

Starts ``servo-rt plant`` over udp_multicast, boots it (NMT reset, boot-up), configures it by
SDO, starts it, brings it to Operation enabled through the RPDO controlword, runs a CST move
(constant torque for N cycles, the opposite torque for N cycles: rest-to-rest), disables it and
writes a JSON summary. Not a test module itself (it opens udp_multicast: namespace only).
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

from servo_rt.bus import BusConfig, netns_is_private, open_bus
from servo_rt.canopen.master import Master
from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis, CyclicStateWalker
from servo_rt.cia402.statemachine import State, state_from_statusword

GROUP = "239.74.163.2"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    ap.add_argument("--torque-permille", type=int, default=200)
    ap.add_argument("--half-cycles", type=int, default=400)
    args = ap.parse_args()
    assert netns_is_private(), "refusing udp_multicast outside a private network namespace"
    out = Path(args.out)
    log = out / "drive.csv"
    plant = subprocess.Popen([sys.executable, "-m", "servo_rt.cli.main", "plant",
                              "--interface", "udp_multicast", "--channel", GROUP,
                              "--log", str(log)], stderr=open(out / "plant.stderr", "w"))
    summary: dict[str, object] = {}
    bus = open_bus(BusConfig("udp_multicast", GROUP))
    try:
        m = Master(bus, 1).open()
        time.sleep(0.5)          # the plant process imports and opens its bus
        m.reset_and_wait_bootup(timeout=6.0, retries=6)
        axis = Cia402Axis(m, AxisSetup(heartbeat_ms=50))
        scaling = axis.configure()
        axis.start()
        time.sleep(0.05)
        cx = m.start_cyclic()
        walker = CyclicStateWalker(State.OPERATION_ENABLED)
        period = axis.setup.period
        n = args.half_cycles
        phase, k_move, enabled_at = "enable", 0, None
        t_next = time.monotonic()
        cycles = 0
        while phase != "done" and cycles < 20 * n:
            t_next += period
            cx.send_sync()
            cx.wait(t_next - 0.0001)
            sw = cx.feedback.statusword
            st = state_from_statusword(sw)
            if phase == "enable":
                cw = walker.controlword(sw)
                tq = 0
                if st == State.OPERATION_ENABLED:
                    phase, enabled_at = "move", cycles
            elif phase == "move":
                cw = 0x000F
                tq = args.torque_permille if k_move < n else -args.torque_permille
                k_move += 1
                if k_move >= 2 * n:
                    phase = "settle"
                    k_move = 0
            else:                                   # settle with zero torque, then disable
                cw, tq = 0x000F, 0
                k_move += 1
                if k_move >= 40:
                    phase = "done"
            if st == State.FAULT:
                summary["fault_seen"] = True
                summary["fault_cycle"] = cycles
            cx.send_rpdo(1, cw, tq)
            cycles += 1
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.monotonic()          # overrun: restart the schedule
        cx.send_sync()
        cx.wait(time.monotonic() + 0.01)
        cx.send_rpdo(1, 0x0006, 0)                  # shutdown -> ready to switch on
        for _ in range(10):
            cx.send_sync()
            cx.wait(time.monotonic() + 0.005)
            cx.send_rpdo(1, 0x0006, 0)
            time.sleep(period)
        m.stop_cyclic()
        summary.update(
            phase=phase, cycles=cycles, enabled_at=enabled_at,
            final_state=str(axis.state()), stats=vars(cx.stats),
            position_counts=int(m.read(0x6064)), scaling=vars(scaling) if hasattr(scaling, "__dict__") else str(scaling),
            counts_per_rev=scaling.counts_per_rev, rated_torque=scaling.rated_torque,
            heartbeat_lost=m.check_heartbeat(), emcy=[hex(e.emcy.error_code) for e in m.emcy.history],
            bus_load=m.bus_load.load if m.bus_load else None,
        )
        m.close()
    finally:
        plant.send_signal(signal.SIGTERM)
        try:
            plant.wait(10)
        except subprocess.TimeoutExpired:
            plant.kill()
        bus.shutdown()
    summary["plant_exit"] = plant.returncode
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
