"""End to end over real SocketCAN: ONE virtme-ng VM boot with vcan0 and candump (hil/vm.py).

Inside the VM (tests/e2e/vm_guest.py) the simulated drive runs as its own process,
``servo-rt plant --interface socketcan --channel vcan0 --log drive.csv``, and

1. our master (the scenario shared with tests/canopen/test_e2e_netns.py,
   servo_rt.drive.scenario) boots it by NMT, configures it by SDO (watchdogs, CST mode, PDO
   mapping, 0x1006), brings it to Operation enabled and runs a rest-to-rest CST move with
   SYNC every 20 ms (the VM runs code ~30x slower; wall-time watchdogs scaled up);
2. the python ``canopen`` library with our EDS resets it, reads identity 0x1018 and the
   statusword by SDO, sets the mode of operation, starts it and sees its heartbeat.

Checked here: the drive's logged true state (the analytic rest-to-rest end position), and the
candump log frame by frame (boot-up 0x701, NMT 0x000, SDO 0x601/0x581, SYNC 0x080 with its
counter, RPDO 0x201, TPDOs 0x181/0x281/0x381, heartbeats, no EMCY). The candump log is kept in
``<repo>/out/hil/candump-vcan-e2e.log`` and the guest's files in ``<repo>/out/hil/vcan-e2e/``
(``out/`` is git-ignored). Needs root, vng, qemu and a /boot kernel: skipped otherwise.
"""
from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from vm import vm_available

import servo_rt
from servo_rt.drive.process import read_step_log
from servo_rt.drive.scenario import CstMove

from .daemon_helpers import candump_frames, run_guest_in_vm

REPO = Path(__file__).resolve().parents[2]
GUEST = Path(__file__).with_name("vm_guest.py")
KEEP = REPO / "out" / "hil"
NAME = "vcan-e2e"
VM_TIMEOUT = 420.0          # s: boot + run + teardown, a bound only (a run takes ~1 min here)

# The VM's move: SYNC every 20 ms, 2 x 1 s of +-0.2 N*m; timeouts in wall time scaled up.
MOVE = CstMove(torque_permille=200, half_cycles=50, settle_cycles=20, period=0.020,
               heartbeat_ms=200, heartbeat_timeout=3.0, rpdo_timeout_syncs=20,
               sync_timeout_us=1_000_000, sdo_timeout=5.0, plant_start_timeout=240.0,
               bootup_timeout=30.0)
J = 1e-4                    # kg*m^2: the plant's default rigid inertia (motor side)
COUNTS_PER_REV = 16384

_ok, _why = vm_available()

def _guest_args() -> list[str]:
    m = MOVE
    return ["--interface", "socketcan", "--channel", "vcan0",
            "--torque-permille", str(m.torque_permille), "--half-cycles", str(m.half_cycles),
            "--settle-cycles", str(m.settle_cycles), "--period", str(m.period),
            "--heartbeat-ms", str(m.heartbeat_ms),
            "--heartbeat-timeout", str(m.heartbeat_timeout),
            "--rpdo-timeout-syncs", str(m.rpdo_timeout_syncs),
            "--sync-timeout-us", str(m.sync_timeout_us), "--sdo-timeout", str(m.sdo_timeout),
            "--plant-start-timeout", str(m.plant_start_timeout),
            "--bootup-timeout", str(m.bootup_timeout), "--plant-grace", "30",
            "--interop-timeout", "30"]


@pytest.mark.vm
@pytest.mark.slow
@pytest.mark.skipif(not _ok, reason=_why)
def test_cst_move_and_canopen_interop_over_vcan0_in_one_vm(tmp_path: Path) -> None:
    # the guest imports the very servo_rt this test imports (also from a fresh clone)
    r, run, output = run_guest_in_vm(GUEST, tmp_path, NAME, VM_TIMEOUT, args=_guest_args())
    log = KEEP / f"candump-{NAME}.log"
    res_file = run / "result.json"
    assert r.returncode == 0 and res_file.exists(), output[-4000:]
    res: dict[str, Any] = json.loads(res_file.read_text())
    plant_err = (run / "plant.stderr").read_text()[-2000:]
    assert res["errors"] == [] and res["plant_exit"] == 0, (res["errors"], plant_err)
    assert res["servo_rt"] == servo_rt.__file__       # the guest ran this checkout's code

    # ---- our master's view
    s = res["scenario"]
    assert s["phase"] == "done" and s["final_state"] == "State.READY_TO_SWITCH_ON", s
    assert s["heartbeat_lost"] == [] and s["emcy"] == [] and "fault_seen" not in s, s
    assert s["bootups"] >= 2 and s["dropped"] == 0
    syncs, rpdos = s["syncs_sent"], s["rpdos_sent"]

    # ---- the drive's true state (its --log): the rest-to-rest move is done
    rows = read_step_log(run / "drive.csv")
    assert len(rows) == syncs                      # one physics step per SYNC, none lost
    assert [x["k"] for x in rows] == list(range(syncs))
    enabled = [x for x in rows if x["state"] == "OPERATION_ENABLED"]
    assert enabled and all(x["mode"] == 10 for x in enabled)
    tau = MOVE.torque_permille / 1000 * s["rated_torque"]
    torques = Counter(x["torque_cmd"] for x in rows)
    assert torques[tau] == torques[-tau] == MOVE.half_cycles, torques
    assert set(torques) == {0.0, tau, -tau}
    target = MOVE.target_motor_q(J, s["rated_torque"])          # 2000 rad motor side
    peak = MOVE.peak_motor_v(J, s["rated_torque"])              # 2000 rad/s
    last = rows[-1]
    assert last["state"] == "READY_TO_SWITCH_ON"
    # SocketCAN loses nothing and the drive steps one period per SYNC: exact up to rounding
    assert last["motor_q"] == pytest.approx(target, rel=1e-9)
    assert abs(last["motor_v"]) <= 1e-9 * peak
    assert max(x["motor_v"] for x in rows) == pytest.approx(peak, rel=1e-9)
    assert last["link_q"] == pytest.approx(target / 100, rel=1e-9)
    assert last["position_counts"] == round(last["motor_q"] / (2 * math.pi) * COUNTS_PER_REV)
    assert s["position_counts"] == last["position_counts"]   # read back by SDO

    # ---- candump: what went over vcan0
    frames = candump_frames(r.candump_lines(), channel="vcan0")
    assert log.exists()
    split = res["interop"]["wall_start"]
    ours = [fr for fr in frames if fr[0] < split]
    theirs = [fr for fr in frames if fr[0] >= split]
    count = Counter(cob for _, cob, _ in ours)
    assert count[0x080] == syncs                                   # SYNC
    counters = [d for _, cob, d in ours if cob == 0x080]
    assert all(len(d) == 1 for d in counters)
    assert [d[0] for d in counters] == [i % 240 + 1 for i in range(syncs)]
    assert count[0x201] == rpdos                                   # RPDO1 cw + target torque
    assert all(len(d) == 4 for _, cob, d in ours if cob == 0x201)
    assert count[0x181] == count[0x281] == syncs                   # TPDO1, TPDO2 every SYNC
    assert count[0x381] == math.ceil(syncs / 2)                    # TPDO3 every 2nd SYNC
    assert [len(d) for _, cob, d in ours if cob in (0x181, 0x281, 0x381)][:3] == [6, 6, 8]
    assert count[0x601] == count[0x581] >= 20                      # every SDO answered
    assert not [d for _, cob, d in ours if cob == 0x581 and d[0] == 0x80]   # no aborts
    assert count[0x081] == 0                                       # no EMCY
    data = [(cob, d) for _, cob, d in ours]
    resets = [i for i, x in enumerate(data) if x == (0x000, b"\x81\x01")]
    start = data.index((0x000, b"\x01\x01"))
    first_sdo = next(i for i, (cob, _) in enumerate(data) if cob == 0x601)
    first_sync = next(i for i, (cob, _) in enumerate(data) if cob == 0x080)
    assert len(resets) >= 2 and resets[-1] < first_sdo < start < first_sync
    assert (0x701, b"\x00") in data[resets[-1]:first_sdo]          # boot-up after the reset
    assert (0x701, b"\x05") in data[start:]                        # heartbeat: operational
    tpdo1 = [d for cob, d in data if cob == 0x181][-1]            # statusword, position
    sw, pos = int.from_bytes(tpdo1[:2], "little"), int.from_bytes(tpdo1[2:6], "little", signed=True)
    assert sw & 0x6F == 0x21 and pos == last["position_counts"]    # ready to switch on, at rest

    # ---- a master that is not ours: the canopen library with our EDS
    it = res["interop"]
    assert it["bootup"] is True
    assert it["identity"] == [0x00000000, 0x00000402, 0x00010000, 1]
    assert it["device_name"] == "servo-rt simulated harmonic drive"
    assert it["statusword"] & 0x4F == 0x40                         # switch on disabled
    assert it["mode_display"] == 8
    assert it["heartbeat_state"] == "OPERATIONAL"
    tdata = [(cob, d) for _, cob, d in theirs]
    tcount = Counter(cob for cob, _ in tdata)
    reset = tdata.index((0x000, b"\x81\x01"))
    assert (0x701, b"\x00") in tdata[reset:]                       # boot-up after its reset
    assert tcount[0x601] == tcount[0x581] >= 8
    assert (0x000, b"\x01\x01") in tdata and (0x701, b"\x05") in tdata
    assert tcount[0x080] == 0 and tcount[0x081] == 0
