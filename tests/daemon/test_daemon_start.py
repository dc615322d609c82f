"""Daemon start-up in one process, no root: the simulated drive (the example's plant-sim.toml)
served by a thread on python-can's ``virtual`` bus, the daemon with the example configuration
on the same channel (``virtual`` has no socket: the Python transport carries the frames
between the bus and the C servo thread; no SCHED_FIFO, no mlockall; tests/virtual_drive.py).
Checked: the drive boots, the threads that ``before_loop`` starts exist before the servo
thread does (a thread started after its mlockall populates its whole stack first), the servo
thread cycles and exchanges PDOs with the drive, a move through the motion API ends at its
target, and a ``before_loop`` that fails leaves no servo thread running."""
from __future__ import annotations

import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from servo_rt.daemon.config import example_config_path, load_config
from servo_rt.daemon.runtime import Daemon
from servo_rt.drive import DriveConfig
from servo_rt.drive.process import make_plant

from ..virtual_drive import VirtualDrive, skip_if_starved

PLANT_TOML = example_config_path().with_name("plant-sim.toml")


def _daemon(tmp_path: Path, period_s: float = 0.002,
            record: str | None = None) -> tuple[Daemon, can.BusABC, VirtualDrive]:
    drive_cfg = DriveConfig.load(PLANT_TOML)
    drive = VirtualDrive(drive_cfg, plant=make_plant(drive_cfg))
    cfg = load_config(str(example_config_path()))
    cfg = replace(cfg, buses=(replace(cfg.bus, interface="virtual", channel=drive.channel),),
                  loop=replace(cfg.loop, rt_priority=0, mlockall=False, period_s=period_s,
                               exchange="python", overrun="skip", overrun_fault_after=0,
                               feedback_timeout_ticks=1000),
                  control=replace(cfg.control, socket=str(tmp_path / "ctl.sock")),
                  telemetry=replace(cfg.telemetry, file=""))
    cfg = replace(cfg, axes=tuple(replace(ax, heartbeat_timeout_s=5.0, sync_timeout_s=5.0)
                                  for ax in cfg.axes))
    bus = drive.client_bus()
    return Daemon(cfg, bus, record=record), bus, drive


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
        seen["running_at_hook"] = rig.servo is not None and rig.servo.running
        seen["drive_booted"] = rig.link.scaling is not None
        helper.start()

    rig.start(boot_timeout=5.0, before_loop=before_loop)
    assert seen == {"running_at_hook": False, "drive_booted": True}
    assert helper.is_alive()
    assert rig.servo is not None and rig.servo.running
    # the loop exchanges PDOs with the drive: the drive counts the loop's SYNCs and answers
    deadline = time.monotonic() + 10.0
    while rig.sim.stats.syncs < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert rig.sim.stats.syncs >= 50 and rig.sim.stats.tpdo_sent >= 50
    st = rig.status()
    assert st["state"] == "IDLE" and st["loop"]["ticks"] >= 50, st
    assert "Python transport" in st["loop"]["exchange"]


def test_a_move_ends_at_its_target(tmp_path: Path) -> None:
    """At the example's 0.5 ms: the PID is tuned for it (at 2 ms the loop is unstable)."""

    from servo_rt.daemon.recorder import load

    rec = tmp_path / "run.npz"
    rig, bus, drive = _daemon(tmp_path, period_s=0.0005, record=str(rec))
    try:
        _move_and_check(rig)
    finally:
        rig.shutdown(timeout=2.0)
        bus.shutdown()
        drive.close()
    # every cycle of the servo thread is in the recording, in order; the gaps in the deadline
    # index are the deadlines the loop skipped (overrun = "skip" here)
    assert rig.servo is not None
    cycles = int(rig.servo.status().cycles)
    missed = int(rig.servo.cdata.loop.missed)
    k = load(rec)["k"]
    assert len(k) == cycles and np.all(np.diff(k) >= 1)
    assert int(k[-1] - k[0]) + 1 == cycles + missed
    assert rig.counters["samples_lost"] == 0


def _move_and_check(rig: Daemon) -> None:
    from servo_rt.daemon.protocol import Waypoint

    rig.start(boot_timeout=5.0)
    rig.enable(None, timeout=5.0)
    q0 = rig.status()["axes"]["joint1"]["position"]
    rig.move(None, [Waypoint(q0 + 2.0, 0.5)])
    deadline = time.monotonic() + 10.0
    while rig.status()["state"] == "MOVING" and time.monotonic() < deadline:
        time.sleep(0.01)
    st = rig.status()
    a = st["axes"]["joint1"]
    if st["state"] != "ENABLED" or abs(a["position"] - (q0 + 2.0)) >= 0.1:
        skip_if_starved(st, "the move")
    assert st["state"] == "ENABLED", st
    assert abs(a["reference"] - (q0 + 2.0)) < 1e-9 and abs(a["position"] - (q0 + 2.0)) < 0.1


def test_a_failing_before_loop_leaves_no_loop(rig: Daemon) -> None:
    def before_loop() -> None:
        raise OSError("control socket: address in use")

    with pytest.raises(OSError, match="address in use"):
        rig.start(boot_timeout=5.0, before_loop=before_loop)
    assert rig.servo is None or not rig.servo.running
