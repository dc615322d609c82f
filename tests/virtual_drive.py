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
