"""Fixtures for CANopen tests: an in-process drive on python-can's `virtual` bus, and a
runner for commands in a private network namespace (udp_multicast; skipped unless root)."""
from __future__ import annotations

import subprocess
import threading
import uuid
from collections.abc import Callable, Iterator, Sequence

import can
import pytest

from servo_rt.bus.netns import netns_available, run_in_netns
from servo_rt.drive import DriveConfig, RigidInertia, SimulatedDrive
from servo_rt.drive.process import run_drive
from servo_rt.drive.sim import StepRecord


class VirtualDrive:
    """A SimulatedDrive served by a thread on a private `virtual` channel."""

    def __init__(self, cfg: DriveConfig | None = None, node_id: int = 1) -> None:
        self.channel = f"servo-rt-{uuid.uuid4().hex}"
        self.records: list[StepRecord] = []
        self.drive = SimulatedDrive(node_id, cfg or DriveConfig(), RigidInertia(J=1e-4),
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


@pytest.fixture
def virtual_drive() -> Iterator[VirtualDrive]:
    d = VirtualDrive()
    yield d
    d.close()


@pytest.fixture
def netns_run() -> Callable[..., subprocess.CompletedProcess[str]]:
    why = netns_available()
    if why:
        pytest.skip(why)

    def run(argv: Sequence[str], timeout: float = 120.0) -> subprocess.CompletedProcess[str]:
        return run_in_netns(argv, timeout)

    return run


