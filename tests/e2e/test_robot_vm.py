"""The 6-joint arm over real SocketCAN vcan0..vcan2 in ONE virtme-ng VM boot (hil/vm.py):
the demo's robot session inside the guest (tests/e2e/robot_vm_guest.py, a 10 ms period).
Checked: both joint-space moves ran with every joint's reference starting and arriving on the
same tick; each joint's CAN run equals its offline simulation where no tick was late; the
drives' logs show one SYNC per cycle on every node; candump shows each bus's SYNC, its two
RPDOs and its two TPDO1s, and no frame of one bus on another. Files kept in out/hil/robot-vm/
and out/hil/candump-robot-vm.log. Needs root, vng, qemu and a /boot kernel: skipped otherwise.
"""
from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest
from vm import vm_available

from .daemon_helpers import candump_frames, run_guest_in_vm

GUEST = Path(__file__).with_name("robot_vm_guest.py")
NODES = {"vcan0": (1, 2), "vcan1": (3, 4), "vcan2": (5, 6)}

_ok, _why = vm_available()


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.skipif(not _ok, reason=_why)
def test_six_joints_over_three_vcan_buses_in_one_vm(tmp_path: Path) -> None:
    r, out, output = run_guest_in_vm(GUEST, tmp_path, "robot-vm", 1500.0,
                                     ifaces=tuple(NODES))
    assert r.returncode == 0, output[-6000:]
    rep = json.loads((out / "robot.json").read_text())
    print(f"\nVM: {r.duration:.0f} s")
    for key, sp in rep["spread"].items():
        assert sp["start_ticks"] == 0 and sp["arrival_ticks"] == 0, (key, sp)
    for bus, s in rep["syncs"].items():
        assert s["gaps"] == 0 and s["repeats"] == 0, (bus, s)
    for name, j in rep["joints"].items():
        for key, mv in j["moves"].items():
            can, off = mv["can"], mv["offline"]
            print(f"{name} {key}: residual CAN {can['residual_accel_rms']:.4g} offline "
                  f"{off['residual_accel_rms']:.4g} m/s^2")
            if not (can["glitches_in_window"] or can["skipped_deadlines"]):
                assert can["residual_accel_rms"] == pytest.approx(off["residual_accel_rms"],
                                                                  rel=0.15), (name, key)
    lines = r.candump_lines()
    for iface, nodes in NODES.items():
        mine = [ln for ln in lines if f") {iface} " in ln]
        count = Counter(cob for _, cob, _ in candump_frames(mine, iface))
        print(f"candump {iface}: {count[0x080]} SYNC, "
              + ", ".join(f"node {n}: {count[0x200 + n]} RPDO1 {count[0x180 + n]} TPDO1"
                          for n in nodes))
        assert count[0x080] > 100
        for n in nodes:
            assert count[0x200 + n] > 100 and count[0x180 + n] > 100
        others = [n for bus, ns in NODES.items() if bus != iface for n in ns]
        assert not any(count[0x180 + n] or count[0x200 + n] for n in others)
