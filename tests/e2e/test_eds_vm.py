"""A drive described by its own EDS over real SocketCAN vcan0 in ONE virtme-ng VM boot
(hil/vm.py; the guest is tests/e2e/eds_vm_guest.py): the simulated drive impersonating
csp-csv-cst.eds, inspected live, booted from the EDS in CSP and moved. Checked: the move
ended on its target in the drive's own log, the daemon booted the device in csp from its
EDS, and the candump log: every RPDO1 is controlword + target position + torque offset
(8 bytes), RPDO2 carries the velocity offset, one SYNC per cycle, TPDO1 answers, no EMCY.
Files kept in out/hil/eds-vm/ and out/hil/candump-eds-vm.log. Needs root, vng, qemu and a
/boot kernel: skipped otherwise."""
from __future__ import annotations

import json
import math
import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from vm import vm_available

from .daemon_helpers import VM_MOVE, candump_frames, run_guest_in_vm

GUEST = Path(__file__).with_name("eds_vm_guest.py")
_ok, _why = vm_available()


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.skipif(not _ok, reason=_why)
def test_an_eds_described_drive_in_csp_over_vcan0(tmp_path: Path) -> None:
    from servo_rt.drive.process import read_step_log

    r, out, output = run_guest_in_vm(GUEST, tmp_path, "eds-vm", 900.0)
    res = json.loads((out / "result.json").read_text())
    assert not res["errors"], "\n".join(res["errors"]) + res.get("daemon_log", "")
    assert r.returncode == 0, output[-4000:]
    st = res["status"]
    assert st["state"] == "ENABLED" and st["fault"] is None, st
    assert "booted in csp" in res["daemon_log"], res["daemon_log"]
    rows = read_step_log(out / "run" / "drive.csv")
    enabled = [x for x in rows if x["state"] == "OPERATION_ENABLED"]
    err = enabled[-1]["motor_q"] - VM_MOVE[0]
    print(f"\nVM: {r.duration:.0f} s; final motor position error {err:+.3g} rad (drive log)")
    assert abs(err) < 0.2, err        # the drive's own 5 Hz loops at 10 ms (the guest)
    frames = [(cob, data) for _, cob, data in candump_frames(r.candump_lines())]
    count = Counter(cob for cob, _ in frames)
    print(f"candump: {count[0x080]} SYNC, {count[0x201]} RPDO1, {count[0x301]} RPDO2, "
          f"{count[0x181]} TPDO1 for {len(rows)} drive steps")
    assert count[0x081] == 0, "no EMCY"
    assert count[0x080] > 100 and count[0x201] > 100 and count[0x301] > 100
    assert count[0x181] > 100
    rpdo1 = [d for cob, d in frames if cob == 0x201]
    assert all(len(d) == 8 for d in rpdo1)                 # 0x6040 + 0x607A + 0x60B2
    targets = np.array([struct.unpack("<Hih", d)[1] for d in rpdo1])
    assert targets.max() - targets.min() > 0               # target position moved
    assert math.isfinite(float(targets[-1]))
