"""The C fast path of the cyclic CAN exchange on SocketCAN (csrc/canio.c).

On a python-can ``socketcan`` bus the loop's tick -- read the TPDOs answering the previous
SYNC, the C axis tick, RPDO1 (controlword + target torque), SYNC -- is ONE C call on the raw
socket python-can opened (``bus.socket.fileno()``), instead of ~13-15 Python-level I/O calls
(select + recv per frame, sends), each of which released the GIL and let other threads in
(docs/benchmarks.md, ``servo-rt bench daemon``). Python does the bookkeeping (state machine,
guards, telemetry) after the frames are out; frames that are not TPDOs (heartbeat, EMCY, SDO)
come back in a small fixed buffer and are dispatched to the :class:`~servo_rt.canopen.master.
Master` as on the Python path.

What differs from the Python path (:meth:`DriveLink.read` + :meth:`DriveLink.command`):

* the controlword on the way to a state is chosen from the statusword of the *previous*
  tick (it is needed before the C call); the walk to Operation enabled takes a few ticks more;
* guards that zero the torque in the tick they trip are evaluated in C with the same limits
  (feedback lost, drive fault bit, tick error, following error, saturation, non-finite torque);
  EMCY and heartbeat loss (checked by Python every 8 ticks) zero it from the next tick;
* a non-finite torque is sent as zero with a fault instead of raising.

``SERVO_RT_CAN_FAST=1`` makes the fast path required, ``auto`` uses it whenever the bus is
python-can's SocketcanBus bound to one interface and the drive's RPDO1 is the CST mapping;
unset or ``0``: off (the Python path), for now.
"""
from __future__ import annotations

import logging
import math
import os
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
_WHERE = {1: "receive", 2: "wait for a TPDO", 3: "transmit RPDO1", 4: "transmit SYNC"}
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
                 sync_index: int = 0) -> None:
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
        if axis is None:
            rc = lib.srt_can_cycle(self.io, ffi.NULL, ffi.NULL, t, 0, 0, cw_idle, res)
        else:
            rc = lib.srt_can_cycle(self.io, axis.cdata, axis.out, t, 1 if run else 0,
                                   1 if engaged else 0, cw_idle, res)
        if rc < 0:
            if rc == lib.SRT_E_SYS:
                e = int(res.sys_errno)
                raise can.CanOperationError(
                    f"C fast path: failed to {_WHERE.get(res.sys_where, '?')}: "
                    f"{os.strerror(e)}", e)
            check("srt_can_cycle", rc)
        return res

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


def wanted(fast: bool | None) -> bool | None:
    """The caller's choice, else $SERVO_RT_CAN_FAST ('0': off, '1': required, 'auto': on
    where possible), else off (opt-in until the VM run passes: see the report)."""
    if fast is not None:
        return fast
    v = os.environ.get(ENV, "").strip().lower()
    if v in ("0", "no", "off", "false"):
        return False
    if v in ("1", "yes", "on", "true"):
        return True
    return None if v == "auto" else False


def attach_fast_path(link: DriveLink, fast: bool | None) -> FastLink | None:
    """After boot: the fast path for ``link`` if wanted and possible (None otherwise). With
    fast=True, a reason it is not possible raises InputError."""
    want = wanted(fast)
    if want is False:
        return None
    fd, why = socketcan_fd(link.master.bus)
    if fd is not None and link.axis.mode != "cst":
        fd, why = None, f"axis mode {link.axis.mode!r} (the fast path drives CST)"
    if fd is None:
        if want:
            raise InputError(f"{link.cfg.source}: the C CAN fast path was required ({ENV}=1) "
                             f"but {why}")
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
                      sync_overflow=link.setup.sync_overflow, sync_index=link.cx.sync_index)
    log.info("CAN fast path on: the cyclic exchange runs in C on the SocketCAN socket "
             "(fd %d, node %d)", fd, ax.node_id)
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

    def cycle(self, axis: Axis, t: float, run: bool, engaged: bool, cw_idle: int) -> Any:
        """One tick in C; then the sample, the statistics and the other frames' dispatch."""
        link = self.link
        cx = link.cx
        ex = self.ex
        try:
            r = ex.cycle(axis, t, run, engaged, cw_idle)
        finally:
            assert cx is not None
            cx.sync_index = ex.io.sync_index  # Python's SYNCs (close()) continue the counter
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


__all__ = ["ENV", "FastExchange", "FastLink", "LoopLimits", "attach_fast_path", "guard_name",
           "socketcan_fd", "wanted"]
