"""Python side of the C servo thread (csrc/servo.c, servo_cdef.h).

:class:`ServoThread` owns one ``srt_servo``: it is configured here (buses, axes, fault groups,
the stop budget, real-time settings), then started; from then on the whole cycle of every axis
runs in a C pthread that never takes the GIL. Python talks to it only through lock-free
structures: :meth:`post` (the command ring, with a generation number), :meth:`status` (the
seqlock status block), :meth:`samples` (the telemetry ring) and :meth:`frames` (the ring of
non-cyclic frames: SDO replies, EMCY, heartbeat, boot-up). The segment queue of each axis is
pushed by the caller's control thread (``servo_rt.core.Axis.push``).

The srt_canio of each axis and its srt_axis are the caller's (``PdoExchange.io``,
``Axis.cdata``); this object keeps references so that they outlive the thread.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from servo_rt.core.ffi import check, ffi, lib
from servo_rt.daemon.rt import LatencyStats
from servo_rt.errors import InputError

MODES = {lib.SRT_AX_OFF: "off", lib.SRT_AX_RUN: "run", lib.SRT_AX_STOPPING: "stopping",
         lib.SRT_AX_QUICKSTOP: "quick-stop", lib.SRT_AX_FAULT: "fault"}
FAULTS = {lib.SRT_FAULT_NONE: "none", lib.SRT_CAN_GUARD_FEEDBACK: "feedback-lost",
          lib.SRT_CAN_GUARD_DRIVE_FAULT: "drive-fault", lib.SRT_CAN_GUARD_TICK: "internal",
          lib.SRT_CAN_GUARD_FOLLOWING: "following-error",
          lib.SRT_CAN_GUARD_SATURATED: "torque-saturated", lib.SRT_CAN_GUARD_NAN: "internal",
          lib.SRT_FAULT_EMCY: "emcy", lib.SRT_FAULT_HEARTBEAT: "heartbeat-lost",
          lib.SRT_FAULT_OVERRUN: "overrun", lib.SRT_FAULT_GROUP: "group",
          lib.SRT_FAULT_SYS: "internal", lib.SRT_FAULT_EXTERNAL: "internal"}
COMMANDS = {"enable": lib.SRT_CMD_ENABLE, "disable": lib.SRT_CMD_DISABLE,
            "stop": lib.SRT_CMD_STOP, "quick-stop": lib.SRT_CMD_QUICK_STOP,
            "fault-reset": lib.SRT_CMD_FAULT_RESET, "fault": lib.SRT_CMD_FAULT,
            "feedforward": lib.SRT_CMD_FEEDFORWARD, "hold": lib.SRT_CMD_HOLD}
WARNINGS = {lib.SRT_SV_WARN_FIFO: "SCHED_FIFO refused (no CAP_SYS_NICE / RLIMIT_RTPRIO): the "
            "servo thread runs as SCHED_OTHER",
            lib.SRT_SV_WARN_AFFINITY: "CPU affinity refused",
            lib.SRT_SV_WARN_MLOCK: "mlockall refused (CAP_IPC_LOCK / RLIMIT_MEMLOCK)"}
POLICIES = {"skip": lib.SRT_OVERRUN_SKIP, "catch-up": lib.SRT_OVERRUN_CATCHUP}


def sample_dtype() -> np.dtype:
    """numpy view of srt_servo_sample (the field offsets cffi computed for the C struct)."""
    t = ffi.typeof("srt_servo_sample")
    codes = {"uint64_t": "<u8", "int64_t": "<i8", "double": "<f8", "int32_t": "<i4"}
    names, formats, offsets = [], [], []
    for name, field in t.fields:
        names.append(name)
        formats.append(codes[field.type.cname])
        offsets.append(field.offset)
    return np.dtype({"names": names, "formats": formats, "offsets": offsets,
                     "itemsize": ffi.sizeof(t)})


@dataclass(frozen=True)
class ServoSettings:
    period_s: float = 0.0005
    overrun: str = "skip"            # skip | catch-up
    rt_priority: int = 0             # SCHED_FIFO priority of the servo thread (0: SCHED_OTHER)
    cpu: int = -1                    # CPU to pin it to (-1: any)
    mlockall: bool = False
    overrun_fault_after: int = 0     # overruns in a row before FAULT (0: never)
    tpdo_wait_s: float = 0.0         # longest wait for a late TPDO1 in a cycle (s)
    compute_ahead: bool = True       # the thread computes each tick once its TPDOs are in
    wake_early_s: float = 0.0        # s before each deadline it wakes, then spins to it
    record: int = 0                  # per-tick SYNC-out samples kept (benchmarks)


@dataclass(frozen=True)
class AxisStatus:
    """One axis of the status block (fields as srt_servo_axis_status; units there)."""

    ref: tuple[float, float, float, float, float]   # q, v, a, j, s of the reference
    meas: float
    error: float
    tau: float
    tau_ff: float
    link_q: float
    link_acc: float
    t_end: float
    statusword: int
    controlword: int
    mode: int
    drive_state: int
    fault: int
    fault_axis: int
    fault_tick: int
    fault_value: float
    engaged: int
    tick_status: int
    depth: int
    missing: int
    fresh: int
    ff_enabled: int
    guard: int
    torque_permille: int
    stale_ticks: int
    ticks: int
    tpdos: int
    incomplete: int
    v_meas: float
    exc_state: int
    exc_limit: int
    exc_first: int
    exc_index: int
    exc_value: float


class ServoThread:
    """One C servo thread for N axes on M buses (see the module docstring)."""

    def __init__(self, settings: ServoSettings) -> None:
        s = settings
        if s.overrun not in POLICIES:
            raise InputError(f"overrun: must be one of {', '.join(POLICIES)}, got {s.overrun!r}")
        self.settings = s
        self.period_s = float(s.period_s)
        self._c = ffi.new("srt_servo *")
        check("srt_servo_init", lib.srt_servo_init(self._c, self.period_s, POLICIES[s.overrun]))
        check("srt_servo_set_rt", lib.srt_servo_set_rt(
            self._c, int(s.rt_priority), int(s.cpu), 1 if s.mlockall else 0,
            int(s.overrun_fault_after), round(s.tpdo_wait_s * 1e9)))
        check("srt_servo_set_ahead", lib.srt_servo_set_ahead(
            self._c, round(self.period_s * 1e9) // 2 if s.compute_ahead else 0))
        if s.wake_early_s:
            check("srt_rtloop_set_wake_early (wake_early < period / 2)",
                  lib.srt_rtloop_set_wake_early(ffi.addressof(self._c, "loop"),
                                                round(s.wake_early_s * 1e9)))
        # per-cycle samples (benchmarks): the loop's wake/start/cycle/work and the SYNC out,
        # ns, in rings of `record` entries (RtLoop.samples / ring_in_order give tick order)
        self.buffers = {name: np.zeros(int(s.record), np.int64)
                        for name in ("wake", "start", "cycle", "work", "sync_out")}
        if s.record:
            def ptr(name: str) -> Any:
                return ffi.cast("int64_t *", ffi.from_buffer(self.buffers[name]))

            check("srt_rtloop_set_buffers", lib.srt_rtloop_set_buffers(
                ffi.addressof(self._c, "loop"), ptr("wake"), ptr("start"), ptr("cycle"),
                ptr("work"), s.record))
            check("srt_servo_set_buffers", lib.srt_servo_set_buffers(self._c, ptr("sync_out"),
                                                                     s.record))
        self._keep: list[Any] = []
        self._gen = 0
        self._post_lock = threading.Lock()
        self._status = ffi.new("srt_servo_status *")
        self._sample_dtype = sample_dtype()
        self._sample_buf = np.zeros(4096, self._sample_dtype)
        self._frame_buf = ffi.new("srt_servo_frame[]", 256)

    # ---- configuration (before start) ------------------------------------------------------
    @property
    def cdata(self) -> Any:
        return self._c

    def add_bus(self, fd: int, *, sync_overflow: int = 0, sync_index: int = 0,
                udp: tuple[int, bytes, int] | None = None) -> int:
        """A bus on ``fd`` (python-can's socket); ``udp`` = (family 4|6, group address bytes,
        port) for python-can's udp_multicast datagrams. Returns its index."""
        b = lib.srt_servo_add_bus(self._c, fd, sync_overflow if sync_overflow >= 2 else 0,
                                  sync_index if sync_overflow >= 2 else 0)
        check("srt_servo_add_bus", b)
        if udp is not None:
            fam, addr, port = udp
            check("srt_servo_bus_set_udp", lib.srt_servo_bus_set_udp(
                self._c, b, fam, ffi.new("uint8_t[]", addr), len(addr), port))
        return int(b)

    def add_axis(self, io: Any, axis_cdata: Any, bus: int, *, group: int = 0,
                 stop_acc: float = 1.0, stop_jerk: float = float("inf"),
                 q_min: float = float("-inf"), q_max: float = float("inf")) -> int:
        """An axis: its configured ``srt_canio *`` and ``srt_axis *``; returns its index."""
        i = lib.srt_servo_add_axis(self._c, io, axis_cdata, bus, group)
        check("srt_servo_add_axis", i)
        check("srt_servo_axis_set_stop", lib.srt_servo_axis_set_stop(
            self._c, i, stop_acc, stop_jerk, q_min, q_max))
        self._keep += [io, axis_cdata]
        return int(i)

    # ---- life cycle -------------------------------------------------------------------------
    def start(self) -> list[str]:
        """Start the C thread; returns the warnings of its real-time set-up once it runs."""
        rc = lib.srt_servo_start(self._c)
        if rc == lib.SRT_E_SYS:
            raise OSError(ffi.errno, f"servo thread: pthread_create failed: "
                                     f"{os.strerror(ffi.errno)}")
        check("srt_servo_start", rc)
        return []

    def warnings(self) -> list[str]:
        w = int(self._c.rt_warn)
        return [text for bit, text in WARNINGS.items() if w & bit]

    @property
    def running(self) -> bool:
        """In its loop (False before it got there, e.g. while mlockall populates memory)."""
        return bool(self._c.running)

    @property
    def ended(self) -> bool:
        """The thread has returned (stopped, or ended early: ``cdata.thread_errno``)."""
        return bool(self._c.ended)

    def stop(self) -> None:
        """End the thread (its last cycle sends zero torque and shutdown); waits for it."""
        check("srt_servo_stop", lib.srt_servo_stop(self._c))

    # ---- the lock-free structures -----------------------------------------------------------
    def post(self, kind: str, axis: int = -1, arg_i: int = 0, arg: float = 0.0) -> int:
        """Post a command (COMMANDS) for one axis or all (-1); returns its generation."""
        with self._post_lock:
            self._gen += 1
            cmd = ffi.new("srt_servo_cmd *", {"gen": self._gen, "kind": COMMANDS[kind],
                                              "axis": axis, "arg_i": arg_i, "arg": arg})
            check("srt_servo_post", lib.srt_servo_post(self._c, cmd))
            return self._gen

    def post_excite(self, axis: int, excite: Any) -> int:
        """Arm an excitation (an ``srt_servo_excite *``, see servo_cdef.h) on one axis;
        returns its generation. OverflowError while the axis' previous request is not taken
        yet (SRT_E_FULL); the table it points to must stay alive while it runs."""
        with self._post_lock:
            self._gen += 1
            rc = lib.srt_servo_post_excite(self._c, axis, excite, self._gen)
            if rc == lib.SRT_E_FULL:
                self._gen -= 1
                raise OverflowError("servo thread: the previous excitation request is not "
                                    "taken yet")
            check("srt_servo_post_excite", rc)
            return self._gen

    def status(self) -> Any:
        """A consistent copy of the status block (an owning ``srt_servo_status *``, a new one
        each call). Keep this pointer while reading its fields: a field cdata such as
        ``status().ax[0]`` does not keep the struct alive."""
        out = ffi.new("srt_servo_status *")
        lib.srt_servo_read_status(self._c, out)
        return out

    def axis_status(self, i: int) -> AxisStatus:
        """A copy of one axis' part of the status block, as Python values."""
        st = self.status()
        a = st.ax[i]
        values: dict[str, Any] = {
            name: (float(getattr(a, name)) if isinstance(getattr(a, name), float)
                   else int(getattr(a, name)))
            for name, _ in ffi.typeof("srt_servo_axis_status").fields if name != "ref"}
        return AxisStatus(**values, ref=(a.ref.q, a.ref.v, a.ref.a, a.ref.j, a.ref.s))

    def samples(self) -> np.ndarray:
        """The per-tick samples published since the last call (a structured array, oldest
        first; fields as srt_servo_sample)."""
        parts = []
        buf = self._sample_buf
        ptr = ffi.cast("srt_servo_sample *", ffi.from_buffer(buf))
        while True:
            n = lib.srt_servo_read_samples(self._c, ptr, len(buf))
            if n:
                parts.append(buf[:n].copy())
            if n < len(buf):
                break
        return np.concatenate(parts) if parts else np.zeros(0, self._sample_dtype)

    def frames(self) -> list[tuple[int, int, bytes, int]]:
        """The non-cyclic frames received since the last call: (bus, COB-ID, data, stamp ns)."""
        out = []
        buf = self._frame_buf
        while True:
            n = lib.srt_servo_read_frames(self._c, buf, 256)
            for k in range(n):
                f = buf[k]
                out.append((int(f.bus), int(f.can_id), bytes(ffi.buffer(f.data, f.len)),
                            int(f.stamp_ns)))
            if n < 256:
                return out

    # ---- statistics (any thread; the histograms are read while C writes them) -------------
    def latency(self, name: str) -> LatencyStats:
        """'wake', 'cycle', 'work' of the thread's loop, 'sync' (SYNC out after the
        deadline) or 'compute' (the cycle's computation, no system call), from the
        histograms (every cycle since start)."""
        if name == "sync":
            return LatencyStats.from_hist(ffi.addressof(self._c, "sync_hist"))
        if name == "compute":
            return LatencyStats.from_hist(ffi.addressof(self._c, "compute_hist"))
        if name not in ("wake", "cycle", "work", "start"):
            raise KeyError(name)
        return LatencyStats.from_hist(ffi.addressof(self._c.loop, name))

    def snapshot(self) -> dict[str, object]:
        """Loop counters and latency figures for `status` (JSON-ready)."""
        L = self._c.loop

        def r(s: LatencyStats) -> dict[str, float]:
            return {"p50": round(s.p50_us, 1), "p99": round(s.p99_us, 1),
                    "p999": round(s.p999_us, 1), "max": round(s.max_us, 1),
                    "mean": round(s.mean_us, 1)}

        return {"period_s": self.period_s, "policy": self.settings.overrun,
                "ticks": int(L.ticks), "overruns": int(L.overruns), "missed": int(L.missed),
                "wake_early_us": round(int(L.wake_early_ns) / 1e3, 3),
                "wake_early_late": int(L.early_late),
                "thread": "C servo thread",
                "wake_latency_us": r(self.latency("wake")),
                "start_latency_us": r(self.latency("wake")),
                "sync_out_us": r(self.latency("sync")),
                "cycle_us": r(self.latency("cycle")),
                "work_us": r(self.latency("work")),
                "compute_us": r(self.latency("compute"))}

    def samples_in_order(self, name: str) -> np.ndarray:
        """The recorded per-cycle samples of one quantity, in cycle order (the last
        ``record`` cycles); 'sync_out' and the loop's 'wake', 'start', 'cycle', 'work'."""
        from servo_rt.daemon.rt import ring_in_order

        n = int(self._c.cycles) if name == "sync_out" else int(self._c.loop.ticks)
        return ring_in_order(self.buffers[name], n) if self.settings.record else \
            np.zeros(0, np.int64)


def mode_name(code: int) -> str:
    return MODES.get(code, str(code))


def fault_name(code: int) -> str:
    return FAULTS.get(code, str(code))


__all__ = ["COMMANDS", "FAULTS", "MODES", "AxisStatus", "ServoSettings", "ServoThread",
           "fault_name", "mode_name", "sample_dtype"]
