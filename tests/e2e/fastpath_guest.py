"""Guest side of tests/e2e/test_fastpath_vm.py: runs INSIDE the virtme-ng VM over vcan0.

The daemon scenario of test_daemon_vm.py (daemon_helpers.vm_guest: plant + ``servo-rt run`` on
vcan0 at a 10 ms period, ``ctl enable``, ``ctl move``, hold, SIGTERM) with the servo thread on
the SocketCAN socket REQUIRED (``SERVO_RT_CAN_FAST=1``: the daemon refuses to start without it).
Writes OUT/result.json, OUT/run/ (daemon.out, drive.csv, ...) and OUT/sched.txt (thread
scheduling and softnet drops every 2 s, for a failed run). Not a test module.
"""
from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import daemon_helpers

from servo_rt.daemon.exchange import ENV


def _sample(out: Path, stop: threading.Event) -> None:
    """Diagnostics for a failed run: thread scheduling/CPU and softnet drops every 2 s."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "sched.txt", "w") as fh:
        while not stop.wait(2.0):
            ps = subprocess.run(["ps", "-eLo", "tid,cls,rtprio,psr,time,pcpu,comm"],
                                capture_output=True, text=True, check=False).stdout
            fh.write(f"--- {time.time():.3f}\n{ps}\n")
            fh.write(Path("/proc/net/softnet_stat").read_text())
            fh.flush()


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    out = Path(ap.parse_args().out)
    os.environ[ENV] = "1"          # inherited by servo-rt run (the plant does not look at it)
    stop = threading.Event()
    threading.Thread(target=_sample, args=(out, stop), daemon=True).start()
    rc = daemon_helpers.vm_guest(out)
    stop.set()
    sys.exit(rc)
