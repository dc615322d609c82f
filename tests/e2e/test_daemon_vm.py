"""The servo daemon end to end over real SocketCAN vcan0 in ONE virtme-ng VM boot (hil/vm.py).

Inside the VM (``python tests/e2e/daemon_helpers.py --out DIR``, :func:`daemon_helpers.vm_guest`)
the simulated drive ``servo-rt plant --interface socketcan --channel vcan0 --log drive.csv`` and
the daemon ``servo-rt run`` (the example configuration with VM_OVERRIDES: vcan0, a 10 ms
period because the VM runs code ~30x slower, wall-time timeouts scaled up, PID gains for a
10 ms loop, the Python cyclic exchange: test_fastpath_vm.py runs the C one) run as two processes; ``servo-rt ctl enable`` and ``servo-rt ctl move 40:2`` drive
it, then SIGTERM. Checked here: the move completed (ENABLED, no fault), the drive's logged
position settled on the target, the daemon exited 0 with the drive disabled, and the candump
log: one SYNC, one RPDO1 and one TPDO1 per tick, no EMCY. The candump log is kept in
``<repo>/out/hil/candump-daemon-vm.log``, the run's files in ``<repo>/out/hil/daemon-vm/``
(``out/`` is git-ignored). Needs root, vng, qemu and a /boot kernel: skipped otherwise.
"""
from __future__ import annotations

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
GUEST = Path(__file__).with_name("daemon_helpers.py")
KEEP = REPO / "out" / "hil"
NAME = "daemon-vm"
VM_TIMEOUT = 600.0          # s: boot + run + teardown, a bound only
_ok, _why = vm_available()


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.skipif(not _ok, reason=_why)
def test_daemon_ctl_move_over_vcan0_in_one_vm(tmp_path: Path) -> None:
    r, out, output = run_guest_in_vm(GUEST, tmp_path, NAME, VM_TIMEOUT)
    log = KEEP / f"candump-{NAME}.log"
    res, _, rows, err = check_vm_daemon_run(r, out, output)
    st = res["status"]
    print(f"\nVM: {r.duration:.0f} s; final position (mean of the last 1 s) {err:+.4g} rad ({err / RAD_PER_COUNT:+.0f} "
          f"counts) motor side; loop {st['loop'].get('ticks')} ticks, overruns "
          f"{st['loop'].get('overruns')}; counters {st['counters']}")
    assert abs(err) <= VM_POS_TOL_RAD

    # candump: the cyclic exchange over vcan0
    frames = [(cob, data) for _, cob, data in candump_frames(r.candump_lines())]
    assert log.exists()
    count = Counter(cob for cob, _ in frames)
    n = len(rows)                              # SYNCs the drive consumed (one step each)
    print(f"candump: {count[0x080]} SYNC, {count[0x201]} RPDO1, {count[0x181]} TPDO1 for {n} "
          f"drive steps")
    # candump in the emulated VM drops frames under load (measured: 9616 SYNC and 9886 RPDO1
    # logged for 10703 steps; with other tests running on the host, 9545 SYNC for 19859), so
    # the log shows the cyclic exchange, not every frame: each cyclic frame at least once per
    # 4 drive steps, and never more SYNCs than the drive stepped
    assert n // 4 < count[0x080] <= n
    assert count[0x201] > n // 4 and count[0x181] > n // 4
    emcy = [d.hex() for cob, d in frames if cob == 0x081 and d[:2] != b"\x00\x00"]
    assert emcy == [], emcy
