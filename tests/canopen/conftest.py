"""Fixtures for CANopen tests: an in-process drive on python-can's `virtual` bus, and a
runner for commands in a private network namespace (udp_multicast; skipped unless root)."""
from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator, Sequence

import pytest

from servo_rt.bus.netns import netns_available, run_in_netns

from ..virtual_drive import VirtualDrive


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


