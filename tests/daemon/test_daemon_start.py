"""Daemon start-up in one process, no root: the simulated drive (the example's plant-sim.toml)
served by a thread on python-can's ``virtual`` bus, the daemon with the example configuration
on the same channel (the Python cyclic exchange: ``virtual`` has no socket for the C one; no
SCHED_FIFO, no mlockall; tests/virtual_drive.py). Checked: the drive boots, the threads that ``before_loop`` starts
exist before the loop thread does (a thread started after the loop's mlockall holds the GIL
while its stack is populated), the loop ticks and exchanges PDOs with the drive, and a
``before_loop`` that fails leaves no loop running."""
from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import pytest

from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.runtime import Daemon
from servo_rt.drive import DriveConfig
from servo_rt.drive.process import make_plant

from ..virtual_drive import VirtualDrive

PLANT_TOML = example_config_path().with_name("plant-sim.toml")


def _daemon(tmp_path: Path) -> tuple[Daemon, can.BusABC, VirtualDrive]:
    drive_cfg = DriveConfig.load(PLANT_TOML)
    drive = VirtualDrive(drive_cfg, plant=make_plant(drive_cfg))
    cfg = load_config(str(example_config_path()))
    cfg = replace(cfg, bus=replace(cfg.bus, interface="virtual", channel=drive.channel),
                  loop=replace(cfg.loop, rt_priority=0, mlockall=False, period_s=0.002,
                               exchange="python", overrun="skip", overrun_fault_after=0,
                               feedback_timeout_ticks=1000),
                  control=replace(cfg.control, socket=str(tmp_path / "ctl.sock")),
                  telemetry=replace(cfg.telemetry, file=""))
    cfg = replace(cfg, axes=tuple(replace(ax, heartbeat_timeout_s=5.0, sync_timeout_s=5.0)
                                  for ax in cfg.axes))
    bus = drive.client_bus()
    return Daemon(cfg, bus), bus, drive


@pytest.fixture
def rig(tmp_path: Path) -> Any:
    d, bus, drive = _daemon(tmp_path)
    d.sim = drive.drive         # type: ignore[attr-defined]  # the drive's side, for checks
    yield d
    d.shutdown(timeout=2.0)
    bus.shutdown()
    drive.close()


def test_threads_of_before_loop_start_before_the_loop_thread(rig: Daemon) -> None:
    seen: dict[str, Any] = {}
    helper = threading.Thread(target=threading.Event().wait, args=(30.0,), daemon=True,
                              name="helper")

    def before_loop() -> None:
        seen["loop_at_hook"] = rig.loop
        seen["drive_booted"] = rig.link.scaling is not None
        helper.start()

    rig.start(boot_timeout=5.0, before_loop=before_loop)
    assert seen == {"loop_at_hook": None, "drive_booted": True}
    assert helper.is_alive()
    assert rig.loop is not None and rig.loop.is_alive()
    # the loop exchanges PDOs with the drive: the drive counts the loop's SYNCs and answers
    deadline = time.monotonic() + 10.0
    while rig.sim.stats.syncs < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rig.sim.stats.syncs >= 50 and rig.sim.stats.tpdo_sent >= 50
    st = rig.status()
    assert st["state"] == "IDLE" and st["loop"]["ticks"] >= 50, st


def test_a_failing_before_loop_leaves_no_loop(rig: Daemon) -> None:
    def before_loop() -> None:
        raise OSError("control socket: address in use")

    with pytest.raises(OSError, match="address in use"):
        rig.start(boot_timeout=5.0, before_loop=before_loop)
    assert rig.loop is None
