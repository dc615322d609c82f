"""``servo-rt plant --cycle c`` over python-can udp_multicast inside a private network
namespace made here (needs root; skipped otherwise): boot-up, an SDO read answered by the
Python thread, NMT start, the enable walk and 200 SYNCs answered by the C thread with the
three TPDOs, the step log written from the C side's telemetry. The daemon end to end on the
same path (the default cycle) is tests/e2e/test_daemon_netns.py."""
from __future__ import annotations

import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest

HIL = Path(__file__).resolve().parents[2] / "hil"
if str(HIL) not in sys.path:
    sys.path.insert(0, str(HIL))

from netns import UDP_MULTICAST_CHANNEL, NetNamespace, netns_available

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]


def test_plant_c_cycle_in_a_namespace(tmp_path: Path) -> None:
    import can

    from servo_rt.canopen import frames as f
    from servo_rt.drive.process import read_step_log

    log = tmp_path / "drive.csv"
    exe = str(Path(sys.executable).parent / "servo-rt")
    with NetNamespace() as ns:
        with ns.inside():
            bus = can.Bus(interface="udp_multicast", channel=UDP_MULTICAST_CHANNEL, fd=False)
        try:
            plant = ns.popen([exe, "plant", "--interface", "udp_multicast", "--channel",
                              UDP_MULTICAST_CHANNEL, "--cycle", "c", "--log", str(log), "-v"],
                             stderr=subprocess.PIPE, text=True)

            def wait_for(cob: int, timeout: float = 20.0) -> bytes:
                t0 = time.monotonic()
                while time.monotonic() - t0 < timeout:
                    m = bus.recv(0.5)
                    if m is not None and m.arbitration_id == cob:
                        return bytes(m.data)
                raise AssertionError(f"no 0x{cob:03X}")

            assert wait_for(0x701) == b"\x00"                       # boot-up (Python)
            bus.send(can.Message(arbitration_id=0x601, is_extended_id=False,
                                 data=f.sdo_initiate_upload(0x6041, 0)))
            reply = wait_for(0x581)                                 # SDO (Python)
            assert struct.unpack_from("<H", reply, 4)[0] == 0x0240  # switch on disabled
            bus.send(can.Message(arbitration_id=0, is_extended_id=False,
                                 data=f.encode_nmt(f.NmtCommand.START, 1)))
            time.sleep(0.05)
            answered = 0
            for k in range(203):
                cw = (0x06, 0x07)[k] if k < 2 else 0x0F
                bus.send(can.Message(arbitration_id=0x201, is_extended_id=False,
                                     data=struct.pack("<Hh", cw, 100)))
                bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
                seen: set[int] = set()
                t0 = time.monotonic()
                while not seen >= {0x181, 0x281, 0x381} and time.monotonic() - t0 < 0.04:
                    m = bus.recv(0.1)
                    if m is not None:
                        seen.add(m.arbitration_id)
                answered += seen >= {0x181, 0x281, 0x381}
            assert answered == 203
            ns.stop(plant)
            err = plant.stderr.read() if plant.stderr else ""
            assert "cyclic path in C" in err, err
        finally:
            bus.shutdown()
    from servo_rt.drive.config import DriveConfig, example_plant_config_path

    rated = DriveConfig.load(example_plant_config_path()).rated_torque_mNm / 1000  # N*m
    rows = read_step_log(log)
    assert [r["k"] for r in rows] == list(range(len(rows))) and len(rows) == 203
    # 100 per mille of the default drive's (plant-sim.toml) rated torque
    assert rows[-1]["state"] == "OPERATION_ENABLED"
    assert rows[-1]["torque_cmd"] == pytest.approx(0.1 * rated, rel=1e-12)
    assert rows[-1]["motor_q"] > 0.0

