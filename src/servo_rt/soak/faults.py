"""The faults the soak injects without a bus bridge, and what the daemon must say about each.

* ``plant-stop``: SIGSTOP of the simulated drive's process for a chosen time, then SIGCONT:
  the bus goes silent (no TPDO, no heartbeat) -> feedback lost (the drive itself may also
  latch its SYNC watchdog when it runs again);
* ``emcy``: an EMCY frame with a chosen error code sent onto the bus in the drive's name;
* ``nmt-reset``: an NMT reset-node frame to the drive: it reboots (pre-operational, default
  objects, no PDOs) -> drive-rebooted (its boot-up while operational), or feedback or
  heartbeat lost first; fault-reset configures the rebooted drive again (SDO, PDO mapping,
  NMT start) before it clears the fault;
* ``bad-rpdo`` (the fault command): an RPDO of the wrong length sent to the drive, which
  answers with EMCY 0x8210 (PDO length error) -> FAULT emcy.

The soak itself is on the bus (udp_multicast in the same private namespace), so it sends
these frames with python-can like any other node would.
"""
from __future__ import annotations

import os
import signal
import time
from dataclasses import dataclass
from typing import Any

from servo_rt.canopen import frames as F

KINDS = ("plant-stop", "emcy", "nmt-reset", "bad-rpdo")
#: error code of the injected EMCY (CiA 301: 0x5000 device hardware), recognisable in the detail
INJECTED_EMCY = 0x5000

#: fault reasons (status ``fault.reason``) that count as detecting each kind
EXPECTED: dict[str, tuple[str, ...]] = {
    "plant-stop": ("feedback-lost", "heartbeat-lost"),
    "emcy": ("emcy",),
    "nmt-reset": ("drive-rebooted", "feedback-lost", "heartbeat-lost", "drive-fault", "emcy"),
    "bad-rpdo": ("emcy", "drive-fault"),
}
#: text the fault's detail must contain (the drive's or the injected EMCY code)
DETAIL: dict[str, str] = {"emcy": f"0x{INJECTED_EMCY:04X}", "bad-rpdo": f"0x{F.EMCY_PDO_LENGTH:04X}"}
#: kinds after which fault-reset + enable cannot bring the axis back (the daemon is restarted);
#: none since fault-reset configures a rebooted drive again
NEEDS_RESTART: tuple[str, ...] = ()


@dataclass
class Injection:
    kind: str
    k_before: int          # loop tick (status) read right before the injection
    wall: float            # time.monotonic() of the injection
    param: float = 0.0     # plant-stop: s stopped; emcy/bad-rpdo: code; nmt-reset: node


def matches(kind: str, fault: dict[str, Any] | None) -> bool:
    """The status ``fault`` names a reason (and code) expected after ``kind``."""
    if not fault:
        return False
    if str(fault.get("reason")) not in EXPECTED[kind]:
        return False
    need = DETAIL.get(kind)
    return need is None or need in str(fault.get("detail", ""))


class Injector:
    """Sends the frames onto the bus (a python-can bus in the namespace) and signals the
    drive's process."""

    def __init__(self, bus: Any, node_id: int) -> None:
        self.bus = bus
        self.node = F.check_node_id(node_id)

    def _send(self, cob: int, data: bytes) -> None:
        import can

        self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def emcy(self, code: int = INJECTED_EMCY) -> None:
        self._send(F.COB_EMCY + self.node, F.Emcy(code, 0x01).encode())

    def nmt_reset(self) -> None:
        self._send(F.COB_NMT, F.encode_nmt(F.NmtCommand.RESET_NODE, self.node))

    def bad_rpdo(self) -> None:
        self._send(F.COB_RPDO[0] + self.node, b"\x00")

    @staticmethod
    def stop_process(pid: int, seconds: float) -> None:
        """SIGSTOP ``pid`` for ``seconds`` (s), then SIGCONT (also if interrupted)."""
        os.kill(pid, signal.SIGSTOP)
        try:
            time.sleep(seconds)
        finally:
            os.kill(pid, signal.SIGCONT)


__all__ = ["DETAIL", "EXPECTED", "INJECTED_EMCY", "KINDS", "NEEDS_RESTART", "Injection",
           "Injector", "matches"]
