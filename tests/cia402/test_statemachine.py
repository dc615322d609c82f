"""CiA 402 state machine against the transition table of CiA 402-2 figure 4 / table 5,
written out here as (state, controlword) -> next state."""
from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from servo_rt.cia402.statemachine import (
    Command,
    State,
    apply_command,
    controlword_for,
    decode_command,
    state_from_statusword,
    statusword_for,
)

S = State
# (from, controlword, to): the numbered transitions of CiA 402-2
TABLE = [
    (S.SWITCH_ON_DISABLED, 0x06, S.READY_TO_SWITCH_ON),     # 2 shutdown
    (S.READY_TO_SWITCH_ON, 0x07, S.SWITCHED_ON),            # 3 switch on
    (S.READY_TO_SWITCH_ON, 0x0F, S.OPERATION_ENABLED),      # 3+4 switch on + enable
    (S.SWITCHED_ON, 0x0F, S.OPERATION_ENABLED),             # 4 enable operation
    (S.OPERATION_ENABLED, 0x07, S.SWITCHED_ON),             # 5 disable operation
    (S.SWITCHED_ON, 0x06, S.READY_TO_SWITCH_ON),            # 6 shutdown
    (S.READY_TO_SWITCH_ON, 0x00, S.SWITCH_ON_DISABLED),     # 7 disable voltage
    (S.READY_TO_SWITCH_ON, 0x02, S.SWITCH_ON_DISABLED),     # 7 quick stop
    (S.OPERATION_ENABLED, 0x06, S.READY_TO_SWITCH_ON),      # 8 shutdown
    (S.OPERATION_ENABLED, 0x00, S.SWITCH_ON_DISABLED),      # 9 disable voltage
    (S.SWITCHED_ON, 0x00, S.SWITCH_ON_DISABLED),            # 10 disable voltage
    (S.SWITCHED_ON, 0x02, S.SWITCH_ON_DISABLED),            # 10 quick stop
    (S.OPERATION_ENABLED, 0x02, S.QUICK_STOP_ACTIVE),       # 11 quick stop
    (S.OPERATION_ENABLED, 0x0B, S.QUICK_STOP_ACTIVE),       # 11 quick stop (bit 2 low)
    (S.QUICK_STOP_ACTIVE, 0x00, S.SWITCH_ON_DISABLED),      # 12 disable voltage
    (S.FAULT, 0x80, S.SWITCH_ON_DISABLED),                  # 15 fault reset (edge)
    # no transition:
    (S.SWITCH_ON_DISABLED, 0x07, S.SWITCH_ON_DISABLED),
    (S.SWITCH_ON_DISABLED, 0x0F, S.SWITCH_ON_DISABLED),
    (S.FAULT, 0x06, S.FAULT),
    (S.FAULT, 0x0F, S.FAULT),
    (S.QUICK_STOP_ACTIVE, 0x0F, S.QUICK_STOP_ACTIVE),       # option code 2: no way back
]


@pytest.mark.parametrize("src,cw,dst", TABLE)
def test_transitions(src: State, cw: int, dst: State) -> None:
    assert apply_command(src, decode_command(cw, 0)) == dst


def test_quick_stop_option_5_allows_return() -> None:                 # 16
    assert apply_command(S.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION, True) == S.OPERATION_ENABLED


def test_fault_reset_needs_a_rising_edge() -> None:
    assert decode_command(0x80, 0x00) == Command.FAULT_RESET
    assert decode_command(0x80, 0x80) == Command.NONE
    assert decode_command(0x8F, 0x80) == Command.NONE


@pytest.mark.parametrize("sw,state", [
    (0x0000, S.NOT_READY_TO_SWITCH_ON), (0x0250, S.SWITCH_ON_DISABLED),
    (0x0231, S.READY_TO_SWITCH_ON), (0x0233, S.SWITCHED_ON), (0x1237, S.OPERATION_ENABLED),
    (0x0217, S.QUICK_STOP_ACTIVE), (0x021F, S.FAULT_REACTION_ACTIVE), (0x0218, S.FAULT),
    (0x0208, S.FAULT),
])
def test_statusword_decoding(sw: int, state: State) -> None:
    assert state_from_statusword(sw) == state


@pytest.mark.parametrize("state", list(State))
def test_statusword_round_trip(state: State) -> None:
    assert state_from_statusword(statusword_for(state, 0x0200)) == state


@pytest.mark.parametrize("start", [S.SWITCH_ON_DISABLED, S.READY_TO_SWITCH_ON, S.SWITCHED_ON,
                                   S.QUICK_STOP_ACTIVE, S.FAULT])
@pytest.mark.parametrize("goal", [S.OPERATION_ENABLED, S.SWITCH_ON_DISABLED, S.SWITCHED_ON])
def test_controlword_for_reaches_goal(start: State, goal: State) -> None:
    state, cw = start, 0x80 if start == S.FAULT else 0   # bit 7 held high before a reset
    for _ in range(8):
        if state == goal:
            break
        new_cw = controlword_for(state, goal, cw)
        state, cw = apply_command(state, decode_command(new_cw, cw)), new_cw
    assert state == goal


@given(st.integers(0, 0xFFFF), st.integers(0, 0xFFFF), st.sampled_from(list(State)))
def test_any_controlword_gives_a_defined_state(cw: int, prev: int, state: State) -> None:
    assert isinstance(apply_command(state, decode_command(cw, prev)), State)
