"""Python classes that own the C core's structs (pymunk style).

The C side (csrc/) knows nothing of Python; each class here allocates its C
struct with cffi, exposes its fields as properties and turns C result codes
into exceptions.  Calls into C release the GIL.
"""
from servo_rt.core.axis import Axis, TickResult
from servo_rt.core.control import FeedForward, FrictionFF, PidParams
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.core.queue import SegmentQueue, sample

__all__ = ["Axis", "FeedForward", "FrictionFF", "PidParams", "SegmentQueue", "TickResult",
           "check", "ffi", "lib", "sample"]
