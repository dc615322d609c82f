"""Access to the compiled C core and its result codes."""
from __future__ import annotations

from servo_rt import _core
from servo_rt.errors import CoreError

ffi = _core.ffi
lib = _core.lib


def check(func: str, rc: int) -> int:
    """Raise CoreError for a negative SRT_* code; return the code otherwise."""
    if rc < 0:
        raise CoreError(func, rc)
    return rc
