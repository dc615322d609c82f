"""Runs INSIDE the virtme-ng VM (tests/e2e/test_robot_vm.py): the 6-joint arm over real
SocketCAN vcan0, vcan1, vcan2 (three `servo-rt plant` processes and `servo-rt run`, the demo's
robot session), at a 10 ms period because the VM runs code ~30x slower, with the watchdogs
scaled to match. Writes the demo's robot.json and logs to --out."""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path


def main() -> int:
    from servo_rt.demo.robot import RobotSession, analyse, report
    from servo_rt.demo.robot_config import Timeouts

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        s = RobotSession(out, Path(work), "socketcan", ["vcan0", "vcan1", "vcan2"],
                         [None, None, None], lambda m: print(m, flush=True), rt_priority=0,
                         boot_timeout=400.0, period=0.01,
                         timeouts=Timeouts(heartbeat_s=10.0, sync_s=5.0, feedback_ticks=100,
                                           following_error_rad=50.0, overrun_fault_after=0),
                         mlockall=False)     # locking the memory takes minutes in the VM
        try:
            s.start()
            runs = s.run_robot_moves()
            s.stop()
        finally:
            s.close()
        res = analyse(s, runs, lambda m: print(m, flush=True))
        report(out, "SocketCAN vcan0..vcan2 in a VM", runs, res, s, 0.0, [])
    return 0


if __name__ == "__main__":
    sys.exit(main())
