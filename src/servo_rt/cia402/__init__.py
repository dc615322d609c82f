"""CiA 402 drive profile: state machine, modes of operation, objects, unit scaling."""
from servo_rt.cia402.statemachine import (
    Command,
    State,
    apply_command,
    controlword_for,
    decode_command,
    state_from_statusword,
    statusword_for,
)
from servo_rt.cia402.units import Scaling

__all__ = [
    "Command",
    "Scaling",
    "State",
    "apply_command",
    "controlword_for",
    "decode_command",
    "state_from_statusword",
    "statusword_for",
]
