"""The C fast path of the cyclic CAN exchange (csrc/canio.c).

On a python-can ``socketcan`` bus the loop's tick -- wait for the deadline, read the TPDOs
answering the previous SYNC, the C axis tick, RPDO1 (controlword + target torque), SYNC -- is
ONE C call (``srt_can_wait_cycle``) on the raw socket python-can opened
(``bus.socket.fileno()``), instead of a C wait plus ~13-15 Python-level I/O calls (select +
recv per frame, sends), each of which released the GIL and let other threads in
(docs/benchmarks.md, ``servo-rt bench daemon``). The frames go out right after the wake-up,
whoever holds the GIL then. Python does the bookkeeping (state machine, guards, telemetry)
after the frames are out and prepares the next tick's inputs; frames that are not TPDOs
(heartbeat, EMCY, SDO) come back in a small fixed buffer and are dispatched to the
:class:`~servo_rt.canopen.master.Master` as on the Python path.

python-can's ``udp_multicast`` bus (the virtual CAN of machines without kernel CAN, used in a
private network namespace) works the same way on its UDP socket: csrc/udpmc.c reads and
writes python-can's msgpack datagrams, and our own RPDO1/SYNC, which multicast loops back,
are dropped in C.

What differs from the Python path (:meth:`DriveLink.read` + :meth:`DriveLink.command`):

* the inputs of a tick (run or not, the controlword on the way to a state) are prepared at
  the end of the previous tick, from its statusword; a request from the control socket
  takes effect one tick later, the walk to Operation enabled takes a few ticks more;
* guards that zero the torque in the tick they trip are evaluated in C with the same limits
  (feedback lost, drive fault bit, tick error, following error, saturation, non-finite torque);
  EMCY and heartbeat loss (checked by Python every 8 ticks) zero it from the next tick;
* a non-finite torque is sent as zero with a fault instead of raising.

``[loop] exchange`` chooses: ``"auto"`` (the default) uses the fast path whenever the bus is
python-can's SocketcanBus bound to one interface or its UdpMulticastBus and the axis is CST;
``"c"`` requires it (the daemon refuses to start without it), ``"python"`` keeps the Python
exchange. ``SERVO_RT_CAN_FAST`` (``1``, ``0``, ``auto``) overrides the file.
"""
from __future__ import annotations

import logging
import math
import os
import socket
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from servo_rt.canopen.master import MAPPABLE, PdoPlan
from servo_rt.canopen.od import DataType
from servo_rt.canopen.pdo import pdo_cob_id
from servo_rt.cia402 import objects as o
from servo_rt.cia402.units import Scaling
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.errors import InputError

if TYPE_CHECKING:
    from servo_rt.core import Axis
    from servo_rt.daemon.drive_link import DriveLink

log = logging.getLogger("servo_rt.daemon")

ENV = "SERVO_RT_CAN_FAST"

TYPE_CODE = {
    DataType.UNSIGNED8: lib.SRT_CAN_T_U8, DataType.INTEGER8: lib.SRT_CAN_T_I8,
    DataType.UNSIGNED16: lib.SRT_CAN_T_U16, DataType.INTEGER16: lib.SRT_CAN_T_I16,
    DataType.UNSIGNED32: lib.SRT_CAN_T_U32, DataType.INTEGER32: lib.SRT_CAN_T_I32,
    DataType.REAL32: lib.SRT_CAN_T_F32,
}
FIELD_CODE = {
    "statusword": lib.SRT_CAN_F_STATUSWORD, "position": lib.SRT_CAN_F_POSITION,
    "velocity": lib.SRT_CAN_F_VELOCITY, "torque": lib.SRT_CAN_F_TORQUE,
    "link_q": lib.SRT_CAN_F_LINK_Q, "link_acc": lib.SRT_CAN_F_LINK_ACC,
    "error_code": lib.SRT_CAN_F_ERROR_CODE, "mode": lib.SRT_CAN_F_MODE,
}
GUARD_NAMES = {
    lib.SRT_CAN_GUARD_NONE: "none", lib.SRT_CAN_GUARD_FEEDBACK: "feedback-lost",
    lib.SRT_CAN_GUARD_DRIVE_FAULT: "drive-fault", lib.SRT_CAN_GUARD_TICK: "tick-error",
    lib.SRT_CAN_GUARD_FOLLOWING: "following-error", lib.SRT_CAN_GUARD_SATURATED:
    "torque-saturated", lib.SRT_CAN_GUARD_NAN: "torque-not-finite",
}
_WHERE = {1: "receive", 2: "wait for a TPDO", 3: "transmit RPDO1", 4: "transmit SYNC",
          5: "sleep until the deadline"}
CST_RPDO1 = ((o.CONTROLWORD, 0), (o.TARGET_TORQUE, 0))


@dataclass(frozen=True)
class LoopLimits:
    """The per-tick parameters of the C cycle (axis side units)."""

    period_s: float
    wait_s: float = 0.0                 # longest wait for a late TPDO1 (s)
    feedback_timeout_ticks: int = 0     # 0: never
    saturation_ticks: int = 0           # 0: never
    following_error_rad: float = math.inf


class FastExchange:
    """One drive's cyclic exchange in C on a socket fd carrying ``struct can_frame`` records.

    Owns a C ``srt_canio``; :meth:`cycle` is the one call per tick. The fd stays the caller's
    (it is never closed here)."""

    def __init__(self, fd: int, node_id: int, plan: PdoPlan, scaling: Scaling, *,
                 side: str, limits: LoopLimits, sync_overflow: int = 0,
                 sync_index: int = 0, udp: UdpGroup | None = None) -> None:
        if side not in ("motor", "link"):
            raise InputError(f"side: {side!r} must be 'motor' or 'link'")
        if not plan.rpdos or plan.rpdos[0].objects != CST_RPDO1:
            raise InputError("the C fast path sends the CST RPDO1 (controlword + target "
                             f"torque); the plan maps {plan.rpdos[0].objects if plan.rpdos else ()}")
        if len(plan.tpdos) > lib.SRT_CAN_MAX_TPDO:
            raise InputError(f"the plan has {len(plan.tpdos)} TPDOs; the C fast path takes "
                             f"{lib.SRT_CAN_MAX_TPDO}")
        self.io = ffi.new("srt_canio *")
        self.res = ffi.new("srt_can_result *")
        self.node_id = node_id
        check("srt_canio_init", lib.srt_canio_init(self.io, fd, node_id))
        if udp is not None:
            addr = udp.address_bytes()
            check("srt_canio_set_udp", lib.srt_canio_set_udp(
                self.io, udp.family, ffi.new("uint8_t[]", addr), len(addr), udp.port))
        self.period_s = limits.period_s
        self.called_ns = 0     # CLOCK_MONOTONIC just before the last srt_can_wait_cycle call
        for i, spec in enumerate(plan.tpdos):
            types, fields = [], []
            for obj in spec.objects:
                dtype, name = MAPPABLE[obj]
                if dtype not in TYPE_CODE:
                    raise InputError(f"TPDO{i + 1}: {dtype.name} is not mappable on the fast path")
                types.append(TYPE_CODE[dtype])
                fields.append(FIELD_CODE.get(name, lib.SRT_CAN_F_NONE))
            check("srt_canio_add_tpdo", lib.srt_canio_add_tpdo(
                self.io, pdo_cob_id("tpdo", i + 1, node_id), len(types),
                ffi.new("uint8_t[]", types), ffi.new("uint8_t[]", fields)))
        lim = limits
        check("srt_canio_configure", lib.srt_canio_configure(
            self.io, pdo_cob_id("rpdo", 1, node_id), sync_overflow if sync_overflow >= 2 else 0,
            sync_index if sync_overflow >= 2 else 0, scaling.rad_per_count, scaling.gear_ratio,
            1 if side == "link" else 0, scaling.rated_torque, lim.period_s,
            round(lim.wait_s * 1e9), lim.feedback_timeout_ticks, lim.saturation_ticks,
            lim.following_error_rad))

    @property
    def feedback(self) -> Any:
        return self.io.fb

    @property
    def stats(self) -> Any:
        return self.io.stats

    @property
    def sync_index(self) -> int:
        return int(self.io.sync_index)

    def cycle(self, axis: Axis | None, t: float, run: bool, engaged: bool,
              cw_idle: int) -> Any:
        """One tick (csrc/canio_cdef.h); the result struct (reused: read it before the next
        call). A socket error raises can.CanOperationError as python-can would."""
        res = self.res
        cdata, out, run_i, engaged_i = self._axis_args(axis, run, engaged)
        rc = lib.srt_can_cycle(self.io, cdata, out, t, run_i, engaged_i, cw_idle, res)
        if rc < 0:
            self._raise(rc, "srt_can_cycle")
        return res

    def wait_cycle(self, loop: Any, prev_start_ns: int, timing: Any, axis: Axis | None,
                   run: bool, engaged: bool, cw_idle: int) -> Any:
        """Sleep until the next deadline of ``loop`` (a C ``srt_rtloop``, see RtLoop), then
        :meth:`cycle` at its control time, in ONE C call; ``timing`` receives the deadline's
        timing as ``srt_rtloop_wait`` gives it."""
        res = self.res
        self.called_ns = time.monotonic_ns()   # res.entry_ns - this: the GIL hand-over
        cdata, out, run_i, engaged_i = self._axis_args(axis, run, engaged)
        rc = lib.srt_can_wait_cycle(loop, prev_start_ns, timing, self.io, cdata, out,
                                    self.period_s, run_i, engaged_i, cw_idle, res)
        if rc < 0:
            self._raise(rc, "srt_can_wait_cycle")
        return res

    @property
    def handover_ns(self) -> int:
        """ns from the last :meth:`wait_cycle` call in Python to its C function's entry:
        cffi's release of the GIL (which waits for a thread that asked for it to take it)."""
        return int(self.res.entry_ns) - self.called_ns

    @staticmethod
    def _axis_args(axis: Axis | None, run: bool, engaged: bool) -> tuple[Any, Any, int, int]:
        """(axis, tick output, run, engaged) as the C cycle takes them (no axis: not run)."""
        if axis is None:
            return ffi.NULL, ffi.NULL, 0, 0
        return axis.cdata, axis.out, 1 if run else 0, 1 if engaged else 0

    def _raise(self, rc: int, what: str) -> None:
        res = self.res
        if rc == lib.SRT_E_SYS:
            e = int(res.sys_errno)
            raise can.CanOperationError(
                f"C fast path: failed to {_WHERE.get(res.sys_where, '?')}: "
                f"{os.strerror(e)}", e)
        check(what, rc)

    def other_frames(self) -> list[can.Message]:
        """The frames of the last cycle that were not TPDOs, as python-can messages."""
        io = self.io
        out = []
        for i in range(io.n_other):
            r = io.other[i]
            out.append(can.Message(timestamp=r.stamp_ns * 1e-9, arbitration_id=r.can_id,
                                   is_extended_id=False, dlc=r.len,
                                   data=bytes(ffi.buffer(r.data, r.len))))
        return out


# ------------------------------------------------------------------------------ DriveLink glue
@dataclass(frozen=True)
class UdpGroup:
    """The multicast group python-can's udp_multicast bus sends to."""

    family: int         # 4 or 6
    address: str        # e.g. "239.74.163.2"
    port: int

    def address_bytes(self) -> bytes:
        return socket.inet_pton(socket.AF_INET if self.family == 4 else socket.AF_INET6,
                                self.address)


def bus_socket(bus: object) -> tuple[int | None, UdpGroup | None, str]:
    """(fd, None, "") of python-can's SocketcanBus bound to one interface, (fd, group, "") of
    its UdpMulticastBus, else (None, None, why not)."""
    if type(bus).__name__ == "UdpMulticastBus":
        mc = getattr(bus, "_multicast", None)
        sock = getattr(mc, "_socket", None)
        try:
            group = UdpGroup(int(mc.ip_version), str(mc.group), int(mc.port))  # type: ignore
            group.address_bytes()
            return sock.fileno(), group, ""   # type: ignore[union-attr]
        except (AttributeError, OSError, TypeError, ValueError) as exc:
            return None, None, (f"this python-can's UdpMulticastBus does not show its socket "
                                f"and group as 4.x does ({exc})")
    fd, why = socketcan_fd(bus)
    return fd, None, why


def socketcan_fd(bus: object) -> tuple[int | None, str]:
    """(fd, "") of python-can's SocketcanBus bound to one interface, else (None, why not)."""
    if type(bus).__name__ != "SocketcanBus" or not hasattr(bus, "socket"):
        return None, f"the bus is {type(bus).__name__}, not python-can's SocketcanBus"
    if not getattr(bus, "channel", ""):
        return None, "the SocketcanBus is not bound to one interface (channel '')"
    if getattr(bus, "_filters", None) and not getattr(bus, "_is_filtered", False):
        return None, "the SocketcanBus filters in software (the kernel refused its filters)"
    try:
        return bus.socket.fileno(), ""   # type: ignore[attr-defined]
    except (OSError, ValueError) as exc:
        return None, f"no socket: {exc}"


def wanted(fast: bool | None, configured: str = "auto") -> bool | None:
    """True: required, False: off, None: on where possible. The caller's choice, else
    $SERVO_RT_CAN_FAST ('0': off, '1': required, 'auto'), else the configuration's
    ``[loop] exchange`` ('c': required, 'python': off, 'auto')."""
    if fast is not None:
        return fast
    v = os.environ.get(ENV, "").strip().lower()
    if v in ("0", "no", "off", "false"):
        return False
    if v in ("1", "yes", "on", "true"):
        return True
    if v == "auto":
        return None
    return {"c": True, "python": False}.get(configured)


def attach_fast_path(link: DriveLink, fast: bool | None) -> FastLink | None:
    """After boot: the fast path for ``link`` if wanted and possible (None otherwise). With
    fast=True, a reason it is not possible raises InputError."""
    want = wanted(fast, link.cfg.loop.exchange)
    if want is False:
        return None
    fd, udp, why = bus_socket(link.master.bus)
    if fd is not None and link.axis.mode != "cst":
        fd, why = None, f"axis mode {link.axis.mode!r} (the fast path drives CST)"
    if fd is None:
        if want:
            raise InputError(f"{link.cfg.source}: loop.exchange: the C cyclic exchange was "
                             f"required ('c', or {ENV}=1) but {why}")
        log.info("CAN fast path off: %s", why)
        return None
    assert link.cx is not None and link.scaling is not None
    cfg, ax = link.cfg, link.axis
    period = cfg.loop.period_s
    limits = LoopLimits(period_s=period, wait_s=cfg.loop.tpdo_wait * period,
                        feedback_timeout_ticks=cfg.loop.feedback_timeout_ticks,
                        saturation_ticks=ax.limits.saturation_ticks(period),
                        following_error_rad=ax.limits.following_error_rad)
    ex = FastExchange(fd, ax.node_id, link.cia.plan, link.scaling, side=ax.side, limits=limits,
                      sync_overflow=link.setup.sync_overflow, sync_index=link.cx.sync_index,
                      udp=udp)
    log.info("CAN fast path on: the cyclic exchange runs in C on the %s socket (fd %d, "
             "node %d)", "udp_multicast" if udp else "SocketCAN", fd, ax.node_id)
    return FastLink(link, ex)


class FastLink:
    """:class:`FastExchange` wired to a :class:`DriveLink`: keeps its ``sample``, the
    CyclicExchange's statistics and SYNC counter, and the Master's dispatch as the Python
    path does."""

    def __init__(self, link: DriveLink, ex: FastExchange) -> None:
        self.link = link
        self.ex = ex
        self._dropped = 0
        assert link.cx is not None
        c = link.cx.stats
        self._base = (c.cycles, c.complete, c.incomplete, c.other_frames)

    def wait_cycle(self, loop: Any, prev_start_ns: int, timing: Any, axis: Axis, run: bool,
                   engaged: bool, cw_idle: int) -> Any:
        """The wait for the deadline and the tick in ONE C call (FastExchange.wait_cycle);
        then the sample, the statistics and the other frames' dispatch."""
        try:
            r = self.ex.wait_cycle(loop, prev_start_ns, timing, axis, run, engaged, cw_idle)
        finally:
            self._sync_counter()
        return self._absorb(r)

    def _sync_counter(self) -> None:
        cx = self.link.cx
        assert cx is not None
        cx.sync_index = self.ex.io.sync_index  # Python's SYNCs (close()) continue the counter

    def _absorb(self, r: Any) -> Any:
        link = self.link
        cx = link.cx
        ex = self.ex
        assert cx is not None
        fb = ex.io.fb
        s = link.sample
        s.fresh = bool(r.fresh)
        s.statusword = fb.statusword
        if r.fresh:
            s.position = r.position
        s.link_acc = fb.link_acc
        s.link_q = fb.link_q
        st, cst, b = ex.io.stats, cx.stats, self._base
        cst.cycles = b[0] + st.cycles
        cst.complete = b[1] + st.complete
        cst.incomplete = b[2] + st.incomplete
        cst.other_frames = b[3] + st.other_frames
        cx.cycle_sent_elsewhere()
        if st.dropped != self._dropped:
            link.master.dropped += st.dropped - self._dropped
            self._dropped = st.dropped
        if ex.io.n_other:
            dispatch = link.master.dispatch
            for msg in ex.other_frames():
                dispatch(msg)
        return r


def guard_name(code: int) -> str:
    return GUARD_NAMES.get(code, str(code))


__all__ = ["ENV", "FastExchange", "FastLink", "LoopLimits", "UdpGroup", "attach_fast_path",
           "bus_socket", "guard_name", "socketcan_fd", "wanted"]
