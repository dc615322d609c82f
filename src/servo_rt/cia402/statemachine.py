"""The CiA 402 power drive system state machine (CiA 402-2, 6.2 / IEC 61800-7-201).

Both sides use it: the drive applies :func:`apply_command` to its controlword, the master
decodes the statusword with :func:`state_from_statusword` and picks the next controlword
towards a goal with :func:`controlword_for`.
"""
from __future__ import annotations

from enum import Enum, IntEnum


class State(Enum):
    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


class Command(Enum):
    SHUTDOWN = "shutdown"
    SWITCH_ON = "switch on"              # also "disable operation"
    ENABLE_OPERATION = "enable operation"  # also "switch on + enable operation"
    DISABLE_VOLTAGE = "disable voltage"
    QUICK_STOP = "quick stop"
    FAULT_RESET = "fault reset"          # rising edge of bit 7
    NONE = "none"                        # a reserved bit pattern: no transition


class CW(IntEnum):
    """Controlword bits."""
    SWITCH_ON = 1 << 0
    ENABLE_VOLTAGE = 1 << 1
    QUICK_STOP = 1 << 2          # active low
    ENABLE_OPERATION = 1 << 3
    FAULT_RESET = 1 << 7
    HALT = 1 << 8


class SW(IntEnum):
    """Statusword bits."""
    READY_TO_SWITCH_ON = 1 << 0
    SWITCHED_ON = 1 << 1
    OPERATION_ENABLED = 1 << 2
    FAULT = 1 << 3
    VOLTAGE_ENABLED = 1 << 4
    QUICK_STOP = 1 << 5          # active low: 0 = quick stop active
    SWITCH_ON_DISABLED = 1 << 6
    WARNING = 1 << 7
    REMOTE = 1 << 9
    TARGET_REACHED = 1 << 10
    INTERNAL_LIMIT = 1 << 11
    FOLLOWS_COMMAND = 1 << 12    # CSP/CST: drive follows the command value


# Controlword values of the commands (CiA 402-2 table 5; bits 0-3 and 7).
CONTROLWORD = {
    Command.SHUTDOWN: 0x0006,
    Command.SWITCH_ON: 0x0007,
    Command.ENABLE_OPERATION: 0x000F,
    Command.DISABLE_VOLTAGE: 0x0000,
    Command.QUICK_STOP: 0x0002,
    Command.FAULT_RESET: 0x0080,
}

# Statusword patterns: (mask, value) per state (CiA 402-2 table 30).
_SW_PATTERNS = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)

_SW_VALUE = {
    State.NOT_READY_TO_SWITCH_ON: 0x00,
    State.SWITCH_ON_DISABLED: 0x40,
    State.READY_TO_SWITCH_ON: 0x21,
    State.SWITCHED_ON: 0x23 | SW.VOLTAGE_ENABLED,
    State.OPERATION_ENABLED: 0x27 | SW.VOLTAGE_ENABLED,
    State.QUICK_STOP_ACTIVE: 0x07 | SW.VOLTAGE_ENABLED,
    State.FAULT_REACTION_ACTIVE: 0x0F | SW.VOLTAGE_ENABLED,
    State.FAULT: 0x08,
}


def statusword_for(state: State, extra: int = 0) -> int:
    """The drive's statusword in ``state`` (plus bits such as remote, target reached)."""
    return _SW_VALUE[state] | extra


def state_from_statusword(sw: int) -> State | None:
    """The state a statusword shows; None for a pattern CiA 402 does not define."""
    for mask, value, state in _SW_PATTERNS:
        if sw & mask == value:
            return state
    return None


def decode_command(cw: int, previous_cw: int = 0) -> Command:
    """The device-control command of a controlword (fault reset needs the previous one)."""
    if cw & CW.FAULT_RESET and not previous_cw & CW.FAULT_RESET:
        return Command.FAULT_RESET
    if cw & CW.FAULT_RESET:
        return Command.NONE            # bit 7 held high: no command until it falls
    if not cw & CW.ENABLE_VOLTAGE:
        return Command.DISABLE_VOLTAGE
    if not cw & CW.QUICK_STOP:
        return Command.QUICK_STOP
    low = cw & 0x0F
    if low in (0x06, 0x0E):
        return Command.SHUTDOWN
    if low == 0x07:
        return Command.SWITCH_ON
    if low == 0x0F:
        return Command.ENABLE_OPERATION
    return Command.NONE


def apply_command(state: State, cmd: Command, quick_stop_stays: bool = False) -> State:
    """The drive's next state for a command (transitions 2-12, 15, 16).

    Faults (13, 14) are the drive's own doing and not commands. ``quick_stop_stays`` is a
    quick stop option code 5..8: then Enable operation leaves Quick stop active (16)."""
    S, C = State, Command
    if state == S.FAULT:
        return S.SWITCH_ON_DISABLED if cmd == C.FAULT_RESET else state          # 15
    if state == S.SWITCH_ON_DISABLED:
        return S.READY_TO_SWITCH_ON if cmd == C.SHUTDOWN else state             # 2
    if state == S.READY_TO_SWITCH_ON:
        if cmd == C.SWITCH_ON:
            return S.SWITCHED_ON                                                # 3
        if cmd == C.ENABLE_OPERATION:
            return S.OPERATION_ENABLED                                          # 3 + 4
        if cmd in (C.DISABLE_VOLTAGE, C.QUICK_STOP):
            return S.SWITCH_ON_DISABLED                                         # 7
        return state
    if state == S.SWITCHED_ON:
        if cmd == C.ENABLE_OPERATION:
            return S.OPERATION_ENABLED                                          # 4
        if cmd == C.SHUTDOWN:
            return S.READY_TO_SWITCH_ON                                         # 6
        if cmd in (C.DISABLE_VOLTAGE, C.QUICK_STOP):
            return S.SWITCH_ON_DISABLED                                         # 10
        return state
    if state == S.OPERATION_ENABLED:
        if cmd == C.SWITCH_ON:
            return S.SWITCHED_ON                                                # 5
        if cmd == C.SHUTDOWN:
            return S.READY_TO_SWITCH_ON                                         # 8
        if cmd == C.DISABLE_VOLTAGE:
            return S.SWITCH_ON_DISABLED                                         # 9
        if cmd == C.QUICK_STOP:
            return S.QUICK_STOP_ACTIVE                                          # 11
        return state
    if state == S.QUICK_STOP_ACTIVE:
        if cmd == C.DISABLE_VOLTAGE:
            return S.SWITCH_ON_DISABLED                                         # 12
        if cmd == C.ENABLE_OPERATION and quick_stop_stays:
            return S.OPERATION_ENABLED                                          # 16
        return state
    return state


def controlword_for(state: State | None, goal: State, previous_cw: int = 0) -> int:
    """The controlword that moves a drive in ``state`` one step towards ``goal``.

    Goals: OPERATION_ENABLED, SWITCHED_ON, READY_TO_SWITCH_ON, SWITCH_ON_DISABLED. From
    FAULT it is a fault reset (bit 7 low first if it was high)."""
    S = State
    if state in (S.FAULT, S.FAULT_REACTION_ACTIVE):
        if state == S.FAULT_REACTION_ACTIVE or previous_cw & CW.FAULT_RESET:
            return 0x0000
        return CONTROLWORD[Command.FAULT_RESET]
    if goal == S.SWITCH_ON_DISABLED:
        return CONTROLWORD[Command.DISABLE_VOLTAGE]
    if goal == S.READY_TO_SWITCH_ON:
        return CONTROLWORD[Command.SHUTDOWN]
    if state in (S.SWITCH_ON_DISABLED, S.NOT_READY_TO_SWITCH_ON, None):
        return CONTROLWORD[Command.SHUTDOWN]
    if state == S.QUICK_STOP_ACTIVE:
        return CONTROLWORD[Command.DISABLE_VOLTAGE]
    if goal == S.SWITCHED_ON:
        return CONTROLWORD[Command.SWITCH_ON]
    if goal == S.OPERATION_ENABLED:
        if state == S.READY_TO_SWITCH_ON:
            return CONTROLWORD[Command.SWITCH_ON]
        return CONTROLWORD[Command.ENABLE_OPERATION]
    raise ValueError(f"unsupported goal {goal}")
