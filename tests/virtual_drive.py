"""An in-process simulated CiA 402 drive on python-can's `virtual` bus (no root): the
SimulatedDrive served by a thread on a private channel. Used by the CANopen tests (a rigid
stand-in plant) and by the daemon start-up test (the example's plant)."""
from __future__ import annotations

import threading
import uuid

import can

from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive
from servo_rt.drive.plant_port import PlantPort
from servo_rt.drive.process import run_drive
from servo_rt.drive.sim import StepRecord


class VirtualDrive:
    """A SimulatedDrive served by a thread on a private `virtual` channel."""

    def __init__(self, cfg: DriveConfig | None = None, node_id: int = 1,
                 plant: PlantPort | None = None, channel: str | None = None) -> None:
        """``channel``: a channel of another VirtualDrive, for several nodes on one bus."""
        self.channel = channel or f"servo-rt-{uuid.uuid4().hex}"
        self.records: list[StepRecord] = []
        self.drive = SimulatedDrive(node_id, cfg or DriveConfig(), plant or RigidInertia(J=1e-4),
                                    on_step=self.records.append)
        self._bus = can.Bus(interface="virtual", channel=self.channel)
        self._stop = threading.Event()
        ready = threading.Event()
        self._thread = threading.Thread(target=run_drive, args=(self._bus, self.drive,
                                                                self._stop, ready), daemon=True)
        self._thread.start()
        ready.wait(5)

    def client_bus(self) -> can.BusABC:
        return can.Bus(interface="virtual", channel=self.channel)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._bus.shutdown()


def skip_if_starved(status: dict, what: str, limit: float = 0.05) -> None:
    """Called where a check failed: pytest.skip if the in-process drives did not answer,
    more than ``limit`` of the servo thread's cycles ran on a stale measurement (every drive
    here is Python, sharing the GIL with the transports and the test: a machine whose CPUs
    are taken by other work starves them, and the loop's faults are then right, but not what
    the test is about); else nothing, and the caller's assert fails."""
    import pytest

    cycles = int(status.get("loop", {}).get("ticks", 0)) or 1
    stale = max(int(a.get("stale_ticks", 0)) for a in status.get("axes", {}).values())
    if stale > limit * cycles:
        pytest.skip(f"{what}: {stale} of {cycles} cycles ran on a stale measurement (the "
                    f"in-process drives were starved of CPU): not what this test checks; "
                    f"state {status.get('state')}, {status.get('fault')}")
