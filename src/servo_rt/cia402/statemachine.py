"""The CiA 402 power drive system state machine (CiA 402-2, 6.2 / IEC 61800-7-201).

Both sides use it: the drive applies :func:`apply_command` to its controlword, the master
decodes the statusword with :func:`state_from_statusword` and picks the next controlword
towards a goal with :func:`controlword_for`.
"""
from __future__ import annotations

from enum import Enum, IntEnum

from servo_rt.core.ffi import ffi, lib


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


# The bit and command values are the C core's (csrc/cia402_cdef.h): one set for the project.
class CW(IntEnum):
    """Controlword bits."""
    SWITCH_ON = lib.SRT_CW_SWITCH_ON
    ENABLE_VOLTAGE = lib.SRT_CW_ENABLE_VOLTAGE
    QUICK_STOP = lib.SRT_CW_QUICK_STOP                # active low
    ENABLE_OPERATION = lib.SRT_CW_ENABLE_OPERATION
    FAULT_RESET = lib.SRT_CW_FAULT_RESET
    HALT = lib.SRT_CW_HALT


class SW(IntEnum):
    """Statusword bits."""
    READY_TO_SWITCH_ON = lib.SRT_SW_READY_TO_SWITCH_ON
    SWITCHED_ON = lib.SRT_SW_SWITCHED_ON
    OPERATION_ENABLED = lib.SRT_SW_OPERATION_ENABLED
    FAULT = lib.SRT_SW_FAULT
    VOLTAGE_ENABLED = lib.SRT_SW_VOLTAGE_ENABLED
    QUICK_STOP = lib.SRT_SW_QUICK_STOP                # active low: 0 = quick stop active
    SWITCH_ON_DISABLED = lib.SRT_SW_SWITCH_ON_DISABLED
    WARNING = lib.SRT_SW_WARNING
    REMOTE = lib.SRT_SW_REMOTE
    TARGET_REACHED = lib.SRT_SW_TARGET_REACHED
    INTERNAL_LIMIT = lib.SRT_SW_INTERNAL_LIMIT
    FOLLOWS_COMMAND = lib.SRT_SW_FOLLOWS_COMMAND      # CSP/CST: drive follows the command value


# Controlword values of the commands (CiA 402-2 table 5; bits 0-3 and 7).
CONTROLWORD = {
    Command.SHUTDOWN: lib.SRT_CWV_SHUTDOWN,
    Command.SWITCH_ON: lib.SRT_CWV_SWITCH_ON,
    Command.ENABLE_OPERATION: lib.SRT_CWV_ENABLE_OPERATION,
    Command.DISABLE_VOLTAGE: lib.SRT_CWV_DISABLE_VOLTAGE,
    Command.QUICK_STOP: lib.SRT_CWV_QUICK_STOP,
    Command.FAULT_RESET: lib.SRT_CWV_FAULT_RESET,
}

# State <-> the C core's SRT_DS_* codes
_DS_CODE = {
    State.NOT_READY_TO_SWITCH_ON: lib.SRT_DS_NOT_READY,
    State.SWITCH_ON_DISABLED: lib.SRT_DS_SWITCH_ON_DISABLED,
    State.READY_TO_SWITCH_ON: lib.SRT_DS_READY_TO_SWITCH_ON,
    State.SWITCHED_ON: lib.SRT_DS_SWITCHED_ON,
    State.OPERATION_ENABLED: lib.SRT_DS_OPERATION_ENABLED,
    State.QUICK_STOP_ACTIVE: lib.SRT_DS_QUICK_STOP_ACTIVE,
    State.FAULT_REACTION_ACTIVE: lib.SRT_DS_FAULT_REACTION,
    State.FAULT: lib.SRT_DS_FAULT,
}
_DS_STATE = {code: state for state, code in _DS_CODE.items()}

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
    """The state a statusword shows; None for a pattern CiA 402 does not define (decoded by
    the C core, srt_cia402_state, which the servo thread uses)."""
    return _DS_STATE.get(lib.srt_cia402_state(sw & 0xFFFF))


def state_code(state: State | None) -> int:
    """The C core's SRT_DS_* code of a state (SRT_DS_UNKNOWN for None)."""
    return lib.SRT_DS_UNKNOWN if state is None else _DS_CODE[state]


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
    """The controlword that moves a drive in ``state`` one step towards ``goal`` (the C core's
    walk, srt_cia402_controlword, which the servo thread runs).

    Goals: OPERATION_ENABLED, SWITCHED_ON, READY_TO_SWITCH_ON, SWITCH_ON_DISABLED. From
    FAULT it is a fault reset (bit 7 low first if it was high)."""
    out = ffi.new("uint32_t *")
    if lib.srt_cia402_controlword(state_code(state), state_code(goal), previous_cw & 0xFFFF,
                                  out) < 0:
        raise ValueError(f"unsupported goal {goal}")
    return int(out[0])
