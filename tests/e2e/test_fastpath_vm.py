"""The daemon's C servo thread on the bus's own socket (csrc/servo.c) over real SocketCAN
vcan0 in one virtme-ng VM boot (hil/vm.py). Functional only: the VM runs code ~30x slower, so
nothing here is a timing claim.

Inside the VM (tests/e2e/fastpath_guest.py): the scenario of test_daemon_vm.py (plant + daemon
on vcan0 at a 10 ms period, ``servo-rt ctl enable``, ``servo-rt ctl move 40:2``, a hold,
SIGTERM) with ``SERVO_RT_CAN_FAST=1``, which makes the daemon refuse to start unless the servo
thread can use the SocketCAN socket itself. Checked: the daemon says so, the move completed (ENABLED, no
fault), the drive settled on the target, the daemon exited 0 with the drive disabled, and the
candump log: one SYNC per drive step with its counter consecutive (1..240, wrapping) across the
hand-overs Python -> C (start of the loop) -> Python (switch-off in close()), RPDO1 before every
SYNC, TPDO1 answering them, no EMCY. Kept in ``<repo>/out/hil/fastpath-vm/`` and
``<repo>/out/hil/candump-fastpath-vm.log``.
"""
from __future__ import annotations

import itertools
import re
from collections import Counter
from pathlib import Path

import pytest
from vm import vm_available

from .daemon_helpers import (
    RAD_PER_COUNT,
    VM_POS_TOL_RAD,
    candump_frames,
    check_vm_daemon_run,
    run_guest_in_vm,
)

REPO = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("fastpath_guest.py")
KEEP = REPO / "out" / "hil"
NAME = "fastpath-vm"
VM_TIMEOUT = 900.0          # s: boot + run + teardown, a bound only

_ok, _why = vm_available()


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.skipif(not _ok, reason=_why)
def test_daemon_move_with_the_c_fast_path_over_vcan0(tmp_path: Path) -> None:
    r, out, output = run_guest_in_vm(GUEST, tmp_path, NAME, VM_TIMEOUT)
    log = KEEP / f"candump-{NAME}.log"
    res, daemon_out, rows, err = check_vm_daemon_run(r, out, output)
    assert "servo thread on: C on the SocketCAN socket" in daemon_out, daemon_out[-3000:]
    st = res["status"]
    assert st["bus"]["cycles"] >= st["loop"]["ticks"] - 2 > 0, (st["bus"], st["loop"])
    print(f"\nVM: {r.duration:.0f} s; final position (mean of the last 1 s) {err:+.4g} rad ({err / RAD_PER_COUNT:+.0f} "
          f"counts) motor side; loop {st['loop'].get('ticks')} ticks; bus {st['bus']}; "
          f"counters {st['counters']}")
    assert abs(err) <= VM_POS_TOL_RAD

    frames = [(cob, data) for _, cob, data in candump_frames(r.candump_lines())]
    assert log.exists()
    count = Counter(cob for cob, _ in frames)
    # candump is a recorder in the emulated VM and drops frames under load (one CI run: 50 %
    # of the SYNCs); the bus does not (the drive steps once per SYNC it receives, and its log
    # has one row per step). As in test_daemon_vm.py: more than a quarter caught.
    dropped = len(rows) - count[0x080]
    assert len(rows) // 4 < count[0x080] <= len(rows), (count[0x080], len(rows))
    # what candump misses of the other frames is only estimated by its missed SYNCs; it
    # loses a drive's burst of three TPDOs more often than a lone SYNC (one CI run: 1 SYNC,
    # 3 TPDO1 and 11 TPDO2 of 3144), so up to 1 % of the steps more for those
    slack = dropped + len(rows) // 100
    assert count[0x181] >= count[0x080] - 1 - slack     # TPDO1 answers every SYNC
    # RPDO1 before every SYNC of the loop: the drive's own count (a tick computed ahead sends
    # its RPDO right behind the drive's TPDOs, a burst candump loses more of than lone frames)
    stats = re.search(r"stopped: DriveStats\((.*)\)", (out / "run" / "plant.out").read_text())
    assert stats, "the plant's counters (servo-rt plant --verbose)"
    drive = dict(kv.split("=") for kv in stats.group(1).split(", "))
    assert int(drive["rpdo_missed"]) == 0, drive
    assert int(drive["rpdo_received"]) >= int(drive["syncs"]) - 1, drive
    assert count[0x201] > len(rows) // 4, (count[0x201], len(rows))
    # and the daemon's own count, no recorder in between: a TPDO for 99 % of its cycles
    assert st["bus"]["incomplete"] <= st["bus"]["cycles"] // 100, st["bus"]
    counters = [d[0] for cob, d in frames if cob == 0x080]
    gaps = [(i, a, b) for i, (a, b) in enumerate(itertools.pairwise(counters))
            if b != a % 240 + 1]
    # continuous across Python <-> C: every gap must be one of candump's drops
    assert len(gaps) <= dropped, gaps[:5]
    emcy = [d.hex() for cob, d in frames if cob == 0x081 and d[:2] != b"\x00\x00"]
    assert emcy == [], emcy
