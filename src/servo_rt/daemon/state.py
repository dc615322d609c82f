"""The daemon's state machine (pure logic, no I/O) and the FAULTs that are timing faults.

States::

    IDLE      drive disabled (no torque)
    ENABLED   drive in Operation Enabled, holding the last reference
    MOVING    a move is running (segments queued or being planned)
    STOPPING  a stop is running: smooth (-> ENABLED) or quick (-> IDLE)
    FAULT     zero torque commanded, drive disabled; `reason` says why; needs fault-reset

Commands come from the control socket (through the Controller), events from the loop thread.
Ownership: one thread (the daemon's loop side) applies transitions; others read
:attr:`StateMachine.snapshot`. A refused command raises :class:`CommandRefused` and changes
nothing.
"""
from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any


class State(enum.Enum):
    IDLE = "IDLE"
    ENABLED = "ENABLED"
    MOVING = "MOVING"
    STOPPING = "STOPPING"
    FAULT = "FAULT"


class FaultReason(enum.Enum):
    FEEDBACK_LOST = "feedback-lost"          # no TPDO for N ticks
    FOLLOWING_ERROR = "following-error"      # |error| over its limit
    TORQUE_SATURATED = "torque-saturated"    # saturated for too long
    DRIVE_FAULT = "drive-fault"              # statusword fault bit
    EMCY = "emcy"                            # emergency message from the drive
    HEARTBEAT_LOST = "heartbeat-lost"        # no heartbeat within the timeout
    DRIVE_REBOOTED = "drive-rebooted"        # boot-up while operational: not configured
    OVERRUN = "overrun"                      # too many loop overruns in a row
    INTERNAL = "internal"                    # an error inside servo-rt


class CommandRefused(Exception):
    """A command not allowed in the current state; ``code`` is the protocol's error code."""

    def __init__(self, message: str, code: str = "state") -> None:
        super().__init__(message)
        self.code = code


@dataclass(frozen=True)
class Snapshot:
    state: State
    reason: FaultReason | None
    detail: str
    quick: bool               # STOPPING: a quick stop (ends in IDLE)

    def as_dict(self) -> dict[str, object]:
        return {"state": self.state.value,
                "fault": None if self.reason is None else {"reason": self.reason.value,
                                                           "detail": self.detail},
                "stopping": ("quick" if self.quick else "smooth")
                if self.state is State.STOPPING else None}


class StateMachine:
    """Transitions of the daemon; each method is one command or event."""

    def __init__(self) -> None:
        self._snap = Snapshot(State.IDLE, None, "", False)

    @property
    def snapshot(self) -> Snapshot:
        return self._snap  # replaced as a whole: safe to read from another thread

    @property
    def state(self) -> State:
        return self._snap.state

    def _set(self, state: State, reason: FaultReason | None = None, detail: str = "",
             quick: bool = False) -> None:
        self._snap = Snapshot(state, reason, detail, quick)

    def _refuse(self, what: str, hint: str) -> None:
        raise CommandRefused(f"{what}: not allowed in state {self.state.value}; {hint}")

    # ---- commands -----------------------------------------------------------------------
    def enable(self) -> None:
        s = self.state
        if s is State.IDLE:
            self._set(State.ENABLED)
        elif s is State.FAULT:
            self._refuse("enable", "send fault-reset first")
        # ENABLED, MOVING, STOPPING: already enabled, nothing to do

    def disable(self) -> None:
        if self.state is State.FAULT:
            return  # the drive is already disabled; the fault stays until fault-reset
        self._set(State.IDLE)

    def move(self) -> None:
        """A new move (from rest)."""
        s = self.state
        if s is State.ENABLED:
            self._set(State.MOVING)
        elif s is State.MOVING:
            self._refuse("move", "a move is running: append to it, or stop first")
        elif s is State.IDLE:
            self._refuse("move", "enable first")
        elif s is State.STOPPING:
            self._refuse("move", "wait until the stop has finished")
        else:
            self._refuse("move", "send fault-reset first")

    def append(self) -> None:
        """More waypoints for the running move (or a new one when ENABLED)."""
        s = self.state
        if s in (State.ENABLED, State.MOVING):
            self._set(State.MOVING)
        elif s is State.IDLE:
            self._refuse("append", "enable first")
        elif s is State.STOPPING:
            self._refuse("append", "the move is stopping")
        else:
            self._refuse("append", "send fault-reset first")

    def stop(self) -> None:
        s = self.state
        if s is State.MOVING:
            self._set(State.STOPPING, quick=False)
        elif s in (State.IDLE, State.ENABLED, State.STOPPING):
            return  # nothing moving (or already stopping): a no-op, not an error
        else:
            self._refuse("stop", "the drive is already without torque; send fault-reset")

    def quick_stop(self) -> None:
        s = self.state
        if s in (State.MOVING, State.ENABLED, State.STOPPING):
            self._set(State.STOPPING, quick=True)
        # IDLE and FAULT: nothing to stop

    def fault_reset(self) -> None:
        if self.state is State.FAULT:
            self._set(State.IDLE)
        # otherwise a no-op (as CiA 402's fault reset)

    # ---- events from the loop -------------------------------------------------------------
    def motion_done(self) -> None:
        """The queue ran empty and the reference came to rest."""
        if self.state is State.MOVING:
            self._set(State.ENABLED)

    def stopped(self) -> None:
        """The stop ramp has finished."""
        if self.state is State.STOPPING:
            self._set(State.IDLE if self._snap.quick else State.ENABLED)

    def fault(self, reason: FaultReason, detail: str = "") -> None:
        """Any state -> FAULT; the first reason is kept until fault-reset."""
        if self.state is not State.FAULT:
            self._set(State.FAULT, reason, detail)


# FAULTs that the machine's scheduling causes (a stall of the loop, of the drive process or
# of the bus), not the motion: the loop's own watchdogs, and the drive's wall-time watchdogs
# reported by EMCY (0x8700 SYNC loss, 0x8250 RPDO timeout)
TIMING_FAULTS = ("feedback-lost", "heartbeat-lost", "overrun")
TIMING_EMCY = ("0x8700", "0x8250")


def timing_fault(status: Mapping[str, Any]) -> str | None:
    """``'reason: detail'`` if the ``status`` reply reports a FAULT caused by scheduling (see
    TIMING_FAULTS), else None."""
    f = status.get("fault")
    if status.get("state") != "FAULT" or not f:
        return None
    reason, detail = str(f.get("reason", "")), str(f.get("detail", ""))
    if reason in TIMING_FAULTS or (reason in ("emcy", "drive-fault") and
                                   any(c in detail for c in TIMING_EMCY)):
        return f"{reason}: {detail}"
    return None
