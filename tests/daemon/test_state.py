from __future__ import annotations

import pytest

from servo_rt.daemon.state import CommandRefused, FaultReason, State, StateMachine


def walk(*steps: str) -> StateMachine:
    sm = StateMachine()
    for s in steps:
        getattr(sm, s)()
    return sm


def test_normal_cycle():
    sm = walk("enable", "move")
    assert sm.state is State.MOVING
    sm.append()
    assert sm.state is State.MOVING
    sm.motion_done()
    assert sm.state is State.ENABLED
    sm.append()                     # streaming from rest starts a move
    sm.stop()
    assert sm.snapshot.as_dict() == {"state": "STOPPING", "fault": None, "stopping": "smooth"}
    sm.stopped()
    assert sm.state is State.ENABLED
    sm.quick_stop()
    sm.stopped()
    assert sm.state is State.IDLE   # quick stop ends disabled, as CiA 402


@pytest.mark.parametrize("steps, cmd, hint", [
    ((), "move", "enable first"), ((), "append", "enable first"),
    (("enable", "move"), "move", "append to it"),
    (("enable", "move", "stop"), "move", "wait until the stop"),
    (("enable", "move", "stop"), "append", "stopping"),
])
def test_refusals_change_nothing(steps, cmd, hint):
    sm = walk(*steps)
    before = sm.snapshot
    with pytest.raises(CommandRefused, match=hint):
        getattr(sm, cmd)()
    assert sm.snapshot is before


def test_fault_is_sticky_until_reset():
    sm = walk("enable", "move")
    sm.fault(FaultReason.FEEDBACK_LOST, "no TPDO for 3 ticks")
    sm.fault(FaultReason.FOLLOWING_ERROR)           # the first reason stays
    assert sm.snapshot.as_dict()["fault"] == {"reason": "feedback-lost",
                                              "detail": "no TPDO for 3 ticks"}
    for cmd in ("enable", "move", "append", "stop"):
        with pytest.raises(CommandRefused, match="fault-reset"):
            getattr(sm, cmd)()
    sm.disable()
    sm.quick_stop()
    assert sm.state is State.FAULT
    sm.fault_reset()
    assert sm.state is State.IDLE and sm.snapshot.reason is None
