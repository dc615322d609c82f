"""A drive that reboots while the loop runs (no root: the in-process drive on python-can's
``virtual`` bus, as tests/daemon/test_daemon_start.py): its boot-up is a FAULT with the
reason drive-rebooted; the rebooted drive (pre-operational, its defaults) gets no torque and
cannot be enabled until fault-reset has configured it again (SDO, NMT start); then it
enables. tests/faults/test_bus_faults.py does the same mid-move through the bus injector."""
from __future__ import annotations

import time
from pathlib import Path

import can
import pytest

from servo_rt.canopen import frames as f
from servo_rt.cia402.statemachine import State as DriveState
from servo_rt.daemon.state import CommandRefused

from .test_daemon_start import _daemon


def _wait(pred, timeout: float = 10.0):  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while not (v := pred()):
        assert time.monotonic() < end, "timed out"
        time.sleep(0.01)
    return v


def test_boot_up_while_running_faults_and_fault_reset_configures(tmp_path: Path) -> None:
    rig, bus, drive = _daemon(tmp_path)
    sim = drive.drive
    other = drive.client_bus()
    try:
        rig.start(boot_timeout=5.0)
        rig.enable(None, timeout=5.0)
        assert sim.state == DriveState.OPERATION_ENABLED
        other.send(can.Message(arbitration_id=f.COB_NMT, is_extended_id=False,
                               data=f.encode_nmt(f.NmtCommand.RESET_NODE, 1)))
        st = _wait(lambda: (s := rig.status())["state"] == "FAULT" and s)
        assert st["fault"]["reason"] == "drive-rebooted", st
        assert "boot-up from node 1 while operational" in st["fault"]["detail"]
        assert st["axes"]["joint1"]["torque"] == 0.0
        # the drive: reset to its defaults, pre-operational, disabled
        assert sim.nmt == f.NmtState.PRE_OPERATIONAL
        assert sim.state == DriveState.SWITCH_ON_DISABLED
        with pytest.raises(CommandRefused, match="fault-reset first"):
            rig.enable(None, timeout=1.0)
        rig.fault_reset(None)
        _wait(lambda: sim.nmt == f.NmtState.OPERATIONAL)       # configured and started again
        assert rig.status()["state"] == "IDLE"
        rig.enable(None, timeout=5.0)
        _wait(lambda: sim.state == DriveState.OPERATION_ENABLED)
        assert rig.status()["state"] == "ENABLED"
    finally:
        rig.shutdown(timeout=2.0)
        other.shutdown()
        bus.shutdown()
        drive.close()
