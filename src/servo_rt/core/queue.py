"""The segment queue and stateless sampling of segment tables."""
from __future__ import annotations

import numpy as np

from servo_rt.core.ffi import check, ffi, lib
from servo_rt.planner.segments import SEGMENT_DTYPE, SegmentTable


def _segments_ptr(table: SegmentTable):
    data = np.ascontiguousarray(table.data)
    if data.dtype != SEGMENT_DTYPE:
        raise TypeError("segments must be SEGMENT_DTYPE")
    return data, ffi.cast("srt_segment *", ffi.from_buffer(data))


def sample(table: SegmentTable, t: np.ndarray) -> np.ndarray:
    """States (n, 5) = q, v, a, j, s at times t, evaluated by the C core."""
    if len(table) == 0:
        raise ValueError("no segments")
    t = np.ascontiguousarray(np.atleast_1d(t), dtype=float)
    out = np.empty((t.size, 5))
    data, segs = _segments_ptr(table)
    rc = lib.srt_sample(segs, len(data), ffi.cast("double *", ffi.from_buffer(t)), t.size,
                        ffi.cast("srt_state *", ffi.from_buffer(out)))
    check("srt_sample", rc)
    return out


def push_table(queue_ptr, table: SegmentTable) -> int:
    """Push all rows into a C queue; stops at the first failure and returns the count pushed.

    Raises CoreError with the code of the failing row after pushing the rows before it.
    """
    data, segs = _segments_ptr(table)
    for i in range(len(data)):
        rc = lib.srt_queue_push(queue_ptr, segs + i)
        if rc < 0:
            check(f"srt_queue_push (segment {i})", rc)
    return len(data)


class SegmentQueue:
    """A stand-alone C segment queue (the axis owns one of its own)."""

    def __init__(self, t: float = 0.0, q: float = 0.0) -> None:
        self._c = ffi.new("srt_queue *")
        st = ffi.new("srt_state *", {"q": q})
        check("srt_queue_init", lib.srt_queue_init(self._c, t, st))
        self._out = ffi.new("srt_state *")

    @property
    def depth(self) -> int:
        return int(lib.srt_queue_depth(self._c))

    @property
    def capacity(self) -> int:
        return int(lib.SRT_QUEUE_CAP)

    @property
    def free(self) -> int:
        return self.capacity - self.depth

    def push(self, table: SegmentTable) -> int:
        if len(table) > self.free:
            raise OverflowError(f"queue has room for {self.free} segments, got {len(table)}")
        return push_table(self._c, table)

    def eval(self, t: float) -> tuple[int, tuple[float, float, float, float, float]]:
        rc = check("srt_queue_eval", lib.srt_queue_eval(self._c, t, self._out))
        o = self._out
        return rc, (o.q, o.v, o.a, o.j, o.s)
