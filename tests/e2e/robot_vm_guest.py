"""Runs INSIDE the virtme-ng VM (tests/e2e/test_robot_vm.py): the 6-joint arm over real
SocketCAN vcan0, vcan1, vcan2 (three `servo-rt plant` processes and `servo-rt run`, the demo's
robot session), at a 10 ms period because the VM runs code ~30x slower, with the watchdogs
scaled to match. Writes the demo's robot.json and logs to --out."""
from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path


def _vm_session_class() -> type:
    from servo_rt.demo.robot import RobotSession

    class VmRobotSession(RobotSession):
        """The demo's session with the loop of the single-axis VM tests (daemon_helpers.
        VM_OVERRIDES): Python's own 5 ms switch interval (the 20 us of a real machine is ~30x
        shorter in the emulated VM: the daemon's Python threads did little but hand the GIL
        over, and one run's enable did not get through in 30 s) and lockstep (tpdo_wait 16
        periods: every tick waits for its TPDO, so the run does not depend on the VM's
        scheduling)."""

        def _axis_config(self) -> Path:
            path = super()._axis_config()
            text = re.sub(r"(?m)^switch_interval_s = .*$", "switch_interval_s = 0.0",
                          path.read_text())
            text = re.sub(r"(?m)^tpdo_wait = .*$", "tpdo_wait = 16.0", text)
            path.write_text(text)
            return path

    return VmRobotSession


def main() -> int:
    from servo_rt.demo.robot import analyse, report
    from servo_rt.demo.robot_config import Timeouts

    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as work:
        s = _vm_session_class()(out, Path(work), "socketcan", ["vcan0", "vcan1", "vcan2"],
                         [None, None, None], lambda m: print(m, flush=True), rt_priority=0,
                         boot_timeout=400.0, period=0.01,
                         timeouts=Timeouts(heartbeat_s=30.0, sync_s=10.0, feedback_ticks=100,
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
