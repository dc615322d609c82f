"""One axis' cyclic CANopen exchange as the C core sees it (csrc/canio.c, canio_cdef.h).

:class:`PdoExchange` owns the ``srt_canio`` of one drive: its TPDO and RPDO layout (which
objects, which types, which feedback fields or commanded values, from the PdoPlan that
servo_rt.cia402.layout decided), the mode of operation, the scaling (counts <-> rad, N*m <->
per mille of the rated torque, motor or link side) and the guards (feedback timeout,
following error, saturation). The servo thread (csrc/servo.c, :mod:`servo_rt.daemon.servo`)
runs it for every axis of every bus; ``srt_can_cycle`` runs it for one axis in one call
(tests, tools). It is built from plain values: a PDO plan, a Scaling and limits.

:func:`servo_rt.bus.sockets.bus_socket` finds the file descriptor of python-can's
SocketcanBus (bound to one interface) or UdpMulticastBus, on which the C cycle reads and
writes frames directly; for any other python-can interface :mod:`servo_rt.daemon.transport`
bridges it to a socketpair.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from servo_rt.bus.sockets import UdpGroup
from servo_rt.canopen.master import PdoPlan, PdoSpec
from servo_rt.canopen.od import DataType
from servo_rt.cia402 import objects as o
from servo_rt.cia402.units import Scaling
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.errors import InputError

if TYPE_CHECKING:
    from servo_rt.core import Axis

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
#: what an RPDO object carries each tick (servo_rt.canopen.master.MAPPABLE names)
RPDO_FIELD_CODE = {
    "controlword": lib.SRT_CAN_R_CONTROLWORD, "target_torque": lib.SRT_CAN_R_TARGET_TORQUE,
    "target_position": lib.SRT_CAN_R_TARGET_POSITION,
    "target_velocity": lib.SRT_CAN_R_TARGET_VELOCITY,
    "torque_offset": lib.SRT_CAN_R_TORQUE_OFFSET,
    "velocity_offset": lib.SRT_CAN_R_VELOCITY_OFFSET,
    "ip_position": lib.SRT_CAN_R_IP_POSITION, "mode_command": lib.SRT_CAN_R_MODE,
}
MODE_CODE = {o.Mode.IP: lib.SRT_MODE_IP, o.Mode.CSP: lib.SRT_MODE_CSP,
             o.Mode.CSV: lib.SRT_MODE_CSV, o.Mode.CST: lib.SRT_MODE_CST}
_WHERE = {1: "receive", 2: "wait for a TPDO", 3: "transmit an RPDO", 4: "transmit SYNC"}


@dataclass(frozen=True)
class LoopLimits:
    """The per-tick parameters of the C cycle (axis side units)."""

    period_s: float
    wait_s: float = 0.0                 # longest wait for a late TPDO1 (s)
    feedback_timeout_ticks: int = 0     # 0: never
    saturation_ticks: int = 0           # 0: never
    following_error_rad: float = math.inf


class PdoExchange:
    """One drive's cyclic exchange in C on a socket fd carrying ``struct can_frame`` records.

    Owns a C ``srt_canio``; :meth:`cycle` is the one call per tick. The fd stays the caller's
    (it is never closed here)."""

    def __init__(self, fd: int, node_id: int, plan: PdoPlan, scaling: Scaling, *,
                 side: str, limits: LoopLimits, sync_overflow: int = 0,
                 sync_index: int = 0, udp: UdpGroup | None = None,
                 mode: int = o.Mode.CST, csv_gain_per_s: float = 0.0) -> None:
        if side not in ("motor", "link"):
            raise InputError(f"side: {side!r} must be 'motor' or 'link'")
        if not plan.rpdos or (o.CONTROLWORD, 0) not in plan.rpdos[0].objects:
            raise InputError("the servo thread sends the controlword in RPDO1; the plan maps "
                             f"{plan.rpdos[0].objects if plan.rpdos else ()}")
        for kind, specs, cap in (("TPDO", plan.tpdos, lib.SRT_CAN_MAX_TPDO),
                                 ("RPDO", plan.rpdos, lib.SRT_CAN_MAX_RPDO)):
            if len(specs) > cap:
                raise InputError(f"the plan has {len(specs)} {kind}s; the C exchange takes {cap}")
        self.io = ffi.new("srt_canio *")
        self.res = ffi.new("srt_can_result *")
        self.node_id = node_id
        self.mode = o.Mode(mode)
        check("srt_canio_init", lib.srt_canio_init(self.io, fd, node_id))
        if udp is not None:
            addr = udp.address_bytes()
            check("srt_canio_set_udp", lib.srt_canio_set_udp(
                self.io, udp.family, ffi.new("uint8_t[]", addr), len(addr), udp.port))
        check("srt_canio_set_mode", lib.srt_canio_set_mode(self.io, MODE_CODE[self.mode],
                                                           csv_gain_per_s))
        self.period_s = limits.period_s
        for i, spec in enumerate(plan.tpdos):
            types, fields = self._layout(f"TPDO{i + 1}", spec, FIELD_CODE, lib.SRT_CAN_F_NONE)
            check("srt_canio_add_tpdo", lib.srt_canio_add_tpdo(
                self.io, spec.cob("tpdo", i + 1, node_id), len(types), types, fields))
        for i, spec in enumerate(plan.rpdos):
            types, fields = self._layout(f"RPDO{i + 1}", spec, RPDO_FIELD_CODE,
                                         lib.SRT_CAN_R_ZERO)
            check("srt_canio_add_rpdo", lib.srt_canio_add_rpdo(
                self.io, spec.cob("rpdo", i + 1, node_id), len(types), types, fields))
        # what the servo thread may do ahead of the SYNC: wait for the TPDOs sent after every
        # SYNC, send synchronous RPDOs (the drive applies the last one at the SYNC)
        tpdo_mask = sum(1 << i for i, spec in enumerate(plan.tpdos) if spec.every == 1)
        check("srt_canio_set_sync", lib.srt_canio_set_sync(
            self.io, tpdo_mask, 1 if all(spec.every <= 240 for spec in plan.rpdos) else 0))
        rpdo1_cob = plan.rpdos[0].cob("rpdo", 1, node_id)
        lim = limits
        check("srt_canio_configure", lib.srt_canio_configure(
            self.io, rpdo1_cob, sync_overflow if sync_overflow >= 2 else 0,
            sync_index if sync_overflow >= 2 else 0, scaling.rad_per_count, scaling.gear_ratio,
            1 if side == "link" else 0, scaling.rated_torque, lim.period_s,
            round(lim.wait_s * 1e9), lim.feedback_timeout_ticks, lim.saturation_ticks,
            lim.following_error_rad))

    @staticmethod
    def _layout(name: str, spec: PdoSpec, codes: dict[str, int], none: int) -> tuple[Any, Any]:
        """The C type and field codes of a PDO's objects (an object servo-rt does not know
        is carried as 'none': ignored in a TPDO, sent as 0 in an RPDO)."""
        types, fields = [], []
        for dtype, obj_name in zip(spec.types, spec.names):
            if dtype not in TYPE_CODE:
                raise InputError(f"{name}: {dtype.name} is not mappable in the C exchange")
            types.append(TYPE_CODE[dtype])
            fields.append(codes.get(obj_name, none))
        return ffi.new("uint8_t[]", types), ffi.new("uint8_t[]", fields)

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
                f"CAN exchange: failed to {_WHERE.get(res.sys_where, '?')}: "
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


def wanted(fast: bool | None, configured: str = "auto") -> bool | None:
    """Whether the servo thread must use the bus's own socket: True required (``[loop]
    exchange = "c"``), False never (``"python"``: the Python transport bridges the bus even
    when it has a socket), None where possible (``"auto"``). The caller's choice, else
    $SERVO_RT_CAN_FAST ('1', '0', 'auto'), else the configuration."""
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


def guard_name(code: int) -> str:
    return GUARD_NAMES.get(code, str(code))


__all__ = ["ENV", "LoopLimits", "PdoExchange", "guard_name", "wanted"]
