"""Run a command in a private network namespace with only loopback (for udp_multicast).

``unshare --net`` needs root (CAP_SYS_ADMIN). Inside, loopback is brought up with multicast
and a route for 224.0.0.0/4, so python-can's udp_multicast works and nothing can leave the
machine: the namespace has no other interface.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Sequence

_SETUP = (
    "ip link set lo up && ip link set lo multicast on && "
    "ip route add 224.0.0.0/4 dev lo && exec \"$@\""
)


def netns_available() -> str | None:
    """None if private namespaces can be made here, else the reason why not."""
    if os.geteuid() != 0:
        return "needs root to create a network namespace (unshare --net)"
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return "needs unshare (util-linux) and ip (iproute2)"
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, check=False)
    if probe.returncode != 0:
        return f"unshare --net failed: {probe.stderr.decode(errors='replace').strip()}"
    return None


def netns_command(argv: Sequence[str]) -> list[str]:
    """The argv that runs ``argv`` inside a fresh private network namespace."""
    return ["unshare", "--net", "sh", "-c", _SETUP, "sh", *argv]


def run_in_netns(argv: Sequence[str], timeout: float, **kwargs: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(netns_command(argv), timeout=timeout, capture_output=True, text=True, check=False,
                          **kwargs)  # type: ignore[call-overload]
