"""One axis of the C core: segment queue -> feed-forward -> PID, one tick per period."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from servo_rt.core.control import FeedForward, FrictionFF, PidParams
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.core.queue import push_table
from servo_rt.planner.segments import SegmentTable

STATUS_NAMES = {0: "ok", 1: "hold", 2: "starved", 3: "waiting"}


@dataclass(frozen=True)
class TickResult:
    """A copy of one tick's output (the fast path reads ``Axis.out`` in place)."""

    status: str
    ref: tuple[float, float, float, float, float]
    q_cmp: float
    error: float
    tau_ff: float        # N*m, including tau_fric
    tau_p: float
    tau_i: float
    tau_d: float
    tau: float
    saturated: bool
    depth: int
    tau_fric: float = 0.0  # N*m, friction feed-forward (part of tau_ff)


class Axis:
    """Owns a C ``srt_axis``.

    ``ref_mode="load"``: the PID compares the measurement with the load reference;
    ``"motor"``: with theta1_ref = theta2 + r2*theta2'' + r1*theta2' from the
    feed-forward's physical model.  ``friction``: the friction feed-forward
    (:class:`FrictionFF`, off by default; :meth:`set_friction` changes it later).
    """

    def __init__(self, pid: PidParams, ff: FeedForward | None = None, *, ff_enabled: bool = True,
                 ref_mode: str = "load", t0: float = 0.0, q0: float = 0.0,
                 friction: FrictionFF | None = None) -> None:
        if ref_mode not in ("load", "motor"):
            raise ValueError("ref_mode must be 'load' or 'motor'")
        self._ff = ff if ff is not None else FeedForward.from_gains(0.0, 0.0, 0.0, 0.0)
        self._pid = pid
        self._c = ffi.new("srt_axis *")
        self.out = ffi.new("srt_tick_out *")
        st = ffi.new("srt_state *", {"q": q0})
        mode = lib.SRT_REF_MOTOR if ref_mode == "motor" else lib.SRT_REF_LOAD
        check("srt_axis_init", lib.srt_axis_init(self._c, pid.to_c(), self._ff.cdata,
                                                 int(ff_enabled and ff is not None), mode, t0, st))
        self._friction = FrictionFF()
        if friction is not None:
            self.set_friction(friction)

    @property
    def cdata(self):
        return self._c

    @property
    def pid(self) -> PidParams:
        return self._pid

    @property
    def feedforward(self) -> FeedForward:
        return self._ff

    @property
    def friction(self) -> FrictionFF:
        return self._friction

    def set_friction(self, friction: FrictionFF) -> None:
        """Set the friction feed-forward (srt_axis_set_friction); takes effect next tick."""
        check("srt_axis_set_friction", lib.srt_axis_set_friction(self._c, friction.to_c()))
        self._friction = friction

    @property
    def depth(self) -> int:
        return int(lib.srt_queue_depth(ffi.addressof(self._c, "queue")))

    @property
    def free(self) -> int:
        return int(lib.SRT_QUEUE_CAP) - self.depth

    @property
    def queue_end(self) -> tuple[float, float]:
        """(time s, position rad) where the queued segments end."""
        q = self._c.queue
        return (q.tail_t_end, q.tail_state.q)

    @property
    def ticks(self) -> int:
        return int(self._c.ticks)

    def push(self, table: SegmentTable) -> int:
        """Queue segments (all or, on error, those before the bad one)."""
        if len(table) > self.free:
            raise OverflowError(f"axis queue has room for {self.free} segments, got {len(table)}")
        return push_table(ffi.addressof(self._c, "queue"), table)

    def reset(self, t: float, q: float) -> None:
        """Drop the queue and hold q (rad) from t (s); also resets the PID state."""
        st = ffi.new("srt_state *", {"q": q})
        check("srt_queue_reset", lib.srt_queue_reset(ffi.addressof(self._c, "queue"), t, st))
        lib.srt_pid_reset(ffi.addressof(self._c, "pid"))

    def tick_raw(self, t: float, measured: float) -> int:
        """Fast path: one tick; the result is in ``self.out`` (cffi struct)."""
        return lib.srt_axis_tick(self._c, t, measured, self.out)

    def tick(self, t: float, measured: float) -> TickResult:
        check("srt_axis_tick", lib.srt_axis_tick(self._c, t, measured, self.out))
        o = self.out
        r = o.ref
        return TickResult(STATUS_NAMES.get(o.status, str(o.status)), (r.q, r.v, r.a, r.j, r.s),
                          o.q_cmp, o.error, o.tau_ff, o.tau_p, o.tau_i, o.tau_d, o.tau,
                          bool(o.saturated), int(o.depth), o.tau_fric)

    def bench(self, t0: float, dt: float, n: int) -> float:
        """ns per tick measured inside C over n ticks (consumes the queue)."""
        ns = ffi.new("double *")
        check("srt_axis_bench", lib.srt_axis_bench(self._c, t0, dt, n, ns))
        return float(ns[0])

    def run_open(self, t: np.ndarray, measured: np.ndarray) -> np.ndarray:
        """Tick at each t with the given measurements; returns tau (N*m) per tick."""
        tau = np.empty(len(t))
        for i in range(len(t)):
            check("srt_axis_tick", lib.srt_axis_tick(self._c, float(t[i]), float(measured[i]),
                                                     self.out))
            tau[i] = self.out.tau
        return tau
