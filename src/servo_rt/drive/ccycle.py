"""The simulated drive with its cyclic path in C (csrc/drivecycle_cdef.h).

A C thread owns the receive side of the socket: it answers each SYNC with the TPDOs at once,
applies the RPDOs, steps the C plant one period per SYNC and runs the CiA 402 device state
and the SYNC-loss / RPDO-timeout watchdogs. Everything else stays here, in the Python thread
of ``servo-rt plant``: the object dictionary, the SDO server, NMT resets, heartbeat
production, the EMCY frames (from the C side's events) and the step log (from its telemetry
ring). The two talk only through the C side's rings and its seqlocked status.

Which objects live where: the PDO-mappable ones (controlword, statusword, targets, actual
values, error code/register, modes) are the C side's; the dictionary copies them in from the
status before an SDO request and sends back what the request wrote. The parameters the cycle
reads (0x1005, 0x1006, 0x1019, 0x2010-0x2012, 0x605A, 0x6072, scaling, PDO layouts) are the
dictionary's and are pushed to C whenever they change.
"""
from __future__ import annotations

import logging
import os
import select
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from servo_rt.bus.sockets import BusSocket
from servo_rt.canopen import frames as f
from servo_rt.canopen.od import DataType, Value, Variable
from servo_rt.canopen.pdo import COB_ID_INVALID, split_entry
from servo_rt.cia402 import objects as o
from servo_rt.cia402.statemachine import State
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.drive.plant_port import PlantPort, RigidInertia
from servo_rt.drive.sim import Frame, SimulatedDrive, StepRecord, ip_period_s
from servo_rt.errors import InputError

log = logging.getLogger(__name__)

STATES: tuple[State, ...] = tuple(State)          # index = SRT_DC_S_*
STATE_CODE = {s: i for i, s in enumerate(STATES)}

# (index, sub) of the objects the C cycle owns -> SRT_DC_O_*
C_OBJECTS: dict[tuple[int, int], int] = {
    (o.ERROR_REGISTER, 0): lib.SRT_DC_O_ERROR_REGISTER,
    (o.ERROR_CODE, 0): lib.SRT_DC_O_ERROR_CODE,
    (o.CONTROLWORD, 0): lib.SRT_DC_O_CONTROLWORD,
    (o.STATUSWORD, 0): lib.SRT_DC_O_STATUSWORD,
    (o.MODES_OF_OPERATION, 0): lib.SRT_DC_O_MODES,
    (o.MODES_DISPLAY, 0): lib.SRT_DC_O_MODES_DISPLAY,
    (o.POSITION_ACTUAL, 0): lib.SRT_DC_O_POSITION,
    (o.VELOCITY_ACTUAL, 0): lib.SRT_DC_O_VELOCITY,
    (o.TARGET_TORQUE, 0): lib.SRT_DC_O_TARGET_TORQUE,
    (o.TORQUE_ACTUAL, 0): lib.SRT_DC_O_TORQUE_ACTUAL,
    (o.TARGET_POSITION, 0): lib.SRT_DC_O_TARGET_POSITION,
    (o.TORQUE_OFFSET, 0): lib.SRT_DC_O_TORQUE_OFFSET,
    (o.LINK_STATE, 1): lib.SRT_DC_O_LINK_Q,
    (o.LINK_STATE, 2): lib.SRT_DC_O_LINK_ACC,
    (o.TARGET_VELOCITY, 0): lib.SRT_DC_O_TARGET_VELOCITY,
    (o.VELOCITY_OFFSET, 0): lib.SRT_DC_O_VELOCITY_OFFSET,
    (o.IP_DATA, 1): lib.SRT_DC_O_IP_DATA,
}
_FLOAT_OBJECTS = {lib.SRT_DC_O_LINK_Q, lib.SRT_DC_O_LINK_ACC}

_TYPE_CODE = {
    DataType.UNSIGNED8: lib.SRT_CAN_T_U8, DataType.INTEGER8: lib.SRT_CAN_T_I8,
    DataType.UNSIGNED16: lib.SRT_CAN_T_U16, DataType.INTEGER16: lib.SRT_CAN_T_I16,
    DataType.UNSIGNED32: lib.SRT_CAN_T_U32, DataType.INTEGER32: lib.SRT_CAN_T_I32,
    DataType.REAL32: lib.SRT_CAN_T_F32,
}
_TYPE_SIZE = {lib.SRT_CAN_T_U8: 1, lib.SRT_CAN_T_I8: 1, lib.SRT_CAN_T_U16: 2,
              lib.SRT_CAN_T_I16: 2, lib.SRT_CAN_T_U32: 4, lib.SRT_CAN_T_I32: 4,
              lib.SRT_CAN_T_F32: 4}

_FAULT_REASON = {
    lib.SRT_DC_R_LEFT_OPERATIONAL: lambda d: "left NMT operational with the drive enabled",
}


def c_plant_args(plant: PlantPort) -> tuple[str, Any] | None:
    """How the C cycle can run this plant: ("rigid", RigidInertia) or ("c", PlantDrivePort),
    None if it cannot (a plant model only Python has)."""
    if isinstance(plant, RigidInertia):
        return "rigid", plant
    inner = getattr(plant, "plant", None)
    if inner is not None and hasattr(inner, "cdata"):
        return "c", plant
    return None


class DriveCycle:
    """Owner of one ``srt_drivecycle`` (the C struct, the notify pipe, the thread)."""

    def __init__(self, fd: int, node_id: int, plant: PlantPort, udp: Any = None) -> None:
        how = c_plant_args(plant)
        if how is None:
            raise InputError(f"the C drive cycle needs a C plant model, not {type(plant).__name__}")
        self.fd = fd
        self.dc = ffi.new("srt_drivecycle *")
        check("srt_dc_init", lib.srt_dc_init(self.dc, fd, node_id))
        if udp is not None:
            addr = udp.address_bytes()
            check("srt_dc_set_udp", lib.srt_dc_set_udp(self.dc, udp.family,
                                                       ffi.new("uint8_t[]", addr), len(addr),
                                                       udp.port))
        if how[0] == "rigid":
            r: RigidInertia = how[1]
            check("srt_dc_set_rigid", lib.srt_dc_set_rigid(self.dc, r.J, r.b, r.gear_ratio,
                                                           r.r_acc, r.tau_max))
        else:
            from servo_rt.plant.params import HdArmParams

            inner = how[1].plant
            check("srt_dc_set_plant", lib.srt_dc_set_plant(
                self.dc, inner.cdata, int(isinstance(inner.params, HdArmParams))))
        self.notify_r, self.notify_w = os.pipe()
        os.set_blocking(self.notify_r, False)
        os.set_blocking(self.notify_w, False)
        self.dc.notify_fd = self.notify_w
        self._cmd = ffi.new("srt_dc_cmd *")
        self._rx = ffi.new("srt_dc_rx *")
        self._ev = ffi.new("srt_dc_event *")
        self._status = ffi.new("srt_dc_status *")
        self._logbuf = ffi.new("srt_dc_step[]", 1024)
        self.started = False
        self.group: DriveCycleGroup | None = None

    # --- commands
    def command(self, op: int, arg: int = 0, i: int = 0, fv: float = 0.0) -> None:
        c = self._cmd
        c.op, c.arg, c.i, c.f = op, arg, int(i), float(fv)
        self._push()

    def pdo(self, tx: bool, index: int, cob_id: int, valid: bool, trans_type: int,
            entries: list[tuple[int, int]], event_ms: int = 0) -> None:
        """entries: (SRT_DC_O_*, SRT_CAN_T_*) packed in order; event_ms: a TPDO's event
        timer 0x1800:5."""
        c = self._cmd
        c.op, c.arg, c.i, c.f = lib.SRT_DC_C_PDO, int(tx), 0, 0.0
        p = c.pdo
        p.index, p.cob_id, p.valid, p.trans_type, p.n = index, cob_id, int(valid), trans_type, \
            len(entries)
        p.event_us, p.sent_k = event_ms * 1000, 0
        off = 0
        for k, (obj, typ) in enumerate(entries):
            size = _TYPE_SIZE[typ]
            p.e[k].obj, p.e[k].type, p.e[k].offset, p.e[k].size = obj, typ, off, size
            off += size
        p.size = off
        self._push()

    def _push(self) -> None:
        for _ in range(2000):
            if lib.srt_dc_command(self.dc, self._cmd) == lib.SRT_OK:
                return
            if not self.started:          # nobody drains: apply them now
                self.service(0)
            else:
                time.sleep(0.0005)
        raise RuntimeError("the C drive cycle does not take commands (ring full for 1 s)")

    # --- I/O
    def send(self, cob: int, data: bytes) -> bool:
        rc = lib.srt_dc_send(self.dc, cob, data, len(data))
        return bool(rc == lib.SRT_OK)

    def service(self, timeout_ns: int = 0) -> int:
        """One service iteration on the calling thread (tests; not while the thread runs); a
        node of a :class:`DriveCycleGroup` serves its whole group."""
        if self.group is not None:
            return self.group.service(timeout_ns)
        return int(lib.srt_dc_service(self.dc, timeout_ns))

    def start(self, priority: int = 0) -> str:
        """Start the C thread; returns a warning ('' if none)."""
        check("srt_dc_start", lib.srt_dc_start(self.dc, priority))
        self.started = True
        if self.dc.rt_errno:
            return (f"SCHED_FIFO {priority} for the drive cycle thread refused "
                    f"({os.strerror(self.dc.rt_errno)}): running it SCHED_OTHER")
        return ""

    def stop(self) -> None:
        if self.started:
            check("srt_dc_stop", lib.srt_dc_stop(self.dc))
            self.started = False

    def close(self) -> None:
        self.stop()
        for fd in (self.notify_r, self.notify_w):
            try:
                os.close(fd)
            except OSError:
                pass
        self.notify_r = self.notify_w = -1
        self.dc.notify_fd = -1

    def wait(self, timeout: float) -> None:
        """Block until the C side has handed something over (or timeout s)."""
        try:
            ready, _, _ = select.select([self.notify_r], [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return
        if ready:
            try:
                while os.read(self.notify_r, 4096):
                    pass
            except BlockingIOError:
                pass

    def pop_rx(self) -> list[tuple[int, bytes]]:
        out = []
        while lib.srt_dc_pop_rx(self.dc, self._rx) == 1:
            out.append((int(self._rx.can_id), bytes(ffi.buffer(self._rx.data, self._rx.len))))
        return out

    def pop_events(self) -> list[tuple[int, int, int, int, int, int]]:
        out = []
        e = self._ev
        while lib.srt_dc_pop_event(self.dc, e) == 1:
            out.append((int(e.kind), int(e.reason), int(e.code), int(e.reg), int(e.k),
                        int(e.detail)))
        return out

    def pop_log(self) -> list[Any]:
        out: list[Any] = []
        while True:
            n = lib.srt_dc_pop_log(self.dc, self._logbuf, 1024)
            out.extend(self._logbuf[i] for i in range(n))
            if n < 1024:
                return out
            self._logbuf = ffi.new("srt_dc_step[]", 1024)   # the records handed out keep theirs

    def snapshot(self) -> Any:
        check("srt_dc_snapshot", lib.srt_dc_snapshot(self.dc, self._status))
        return self._status


class DriveCycleGroup:
    """Owner of one ``srt_dc_group``: the nodes of one bus (their :class:`DriveCycle` s, all
    on the same fd) served by ONE C thread that demultiplexes the frames by COB-ID, as a
    multi-axis drive does (csrc/drivecycle_cdef.h)."""

    def __init__(self, cycles: list[DriveCycle]) -> None:
        if not cycles:
            raise ValueError("a DriveCycleGroup needs at least one node")
        self.cycles = list(cycles)
        self.g = ffi.new("srt_dc_group *")
        check("srt_dcg_init", lib.srt_dcg_init(self.g, cycles[0].fd))
        for c in self.cycles:
            check("srt_dcg_add", lib.srt_dcg_add(self.g, c.dc))
            c.group = self
        self.started = False

    def service(self, timeout_ns: int = 0) -> int:
        """One service iteration of the group on the calling thread (tests)."""
        return int(lib.srt_dcg_service(self.g, timeout_ns))

    def start(self, priority: int = 0) -> str:
        """Start the one C thread; returns a warning ('' if none)."""
        check("srt_dcg_start", lib.srt_dcg_start(self.g, priority))
        self.started = True
        for c in self.cycles:
            c.started = True
        if self.g.rt_errno:
            return (f"SCHED_FIFO {priority} for the drive cycle thread refused "
                    f"({os.strerror(self.g.rt_errno)}): running it SCHED_OTHER")
        return ""

    def stop(self) -> None:
        if self.started:
            check("srt_dcg_stop", lib.srt_dcg_stop(self.g))
            self.started = False
            for c in self.cycles:
                c.started = False

    def close(self) -> None:
        self.stop()
        for c in self.cycles:
            c.close()

    def wait(self, timeout: float) -> None:
        """Block until the C side has handed something over to any node (or timeout s)."""
        fds = [c.notify_r for c in self.cycles if c.notify_r >= 0]
        try:
            ready, _, _ = select.select(fds, [], [], max(0.0, timeout))
        except (OSError, ValueError):
            return
        for fd in ready:
            try:
                while os.read(fd, 4096):
                    pass
            except BlockingIOError:
                pass


@dataclass
class CSimulatedDrive(SimulatedDrive):
    """SimulatedDrive whose cyclic path runs in a :class:`DriveCycle` (see the module doc).

    Feed it the frames the C side hands over (:meth:`DriveCycle.pop_rx`) through
    :meth:`handle`, and call :meth:`poll` regularly: it turns the C side's events into EMCY
    frames and its telemetry into ``on_step`` records."""

    cycle: DriveCycle | None = None
    _pushed: dict[Any, Any] = field(default_factory=dict, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.cycle is None:
            raise ValueError("CSimulatedDrive needs a DriveCycle")
        super().__post_init__()
        self.cycle.command(lib.SRT_DC_C_LOG, i=int(self.on_step is not None))

    @property
    def cyc(self) -> DriveCycle:
        assert self.cycle is not None
        return self.cycle

    # ------------------------------------------------------------------ C <-> dictionary
    def _pull(self) -> Any:
        """The C side's status; its objects copied into the dictionary."""
        s = self.cyc.snapshot()
        for (index, sub), code in self._c_objects.items():
            var = self.od.var(index, sub)
            var.value = float(s.obj_f[code]) if code in _FLOAT_OBJECTS else int(s.obj_i[code])  # type: ignore[assignment]
        self.state = STATES[s.state]
        self._prev_cw = int(s.prev_cw)
        self._k = int(s.k)
        self._torque = float(s.torque)
        self._limited = bool(s.limited)
        st = s.stats
        for name in ("syncs", "rpdo_received", "rpdo_length_errors", "rpdo_missed",
                     "syncs_lost", "tpdo_sent", "sync_jumps"):
            setattr(self.stats, name, int(getattr(st, name)))
        return s

    @property
    def _c_objects(self) -> dict[tuple[int, int], int]:
        """The C side's objects this dictionary has (a device of --eds may lack some)."""
        return {k: c for k, c in C_OBJECTS.items() if k in self.od}

    def _objects(self) -> dict[int, Value]:
        return {code: self.od.get(i, s) for (i, s), code in self._c_objects.items()}

    def _push_objects(self, before: dict[int, Value] | None) -> None:
        """Send the C side the objects that differ from ``before`` (all if None)."""
        for (index, sub), code in self._c_objects.items():
            v = self.od.get(index, sub)
            if before is not None and before[code] == v:
                continue
            if code == lib.SRT_DC_O_CONTROLWORD and before is not None:
                continue                  # an SDO write of 0x6040 is a command (hook below)
            if code in _FLOAT_OBJECTS:
                self.cyc.command(lib.SRT_DC_C_OBJ, code, 0, float(v))  # type: ignore[arg-type]
            else:
                self.cyc.command(lib.SRT_DC_C_OBJ, code, int(v))  # type: ignore[call-overload]

    def _push_config(self, force: bool = False) -> None:
        """Parameters and PDO layouts the cycle reads, where they changed (or all)."""
        g = self.opt
        sc = self.scaling
        P = lib
        params: list[tuple[int, int, float]] = [
            (P.SRT_DC_P_SYNC_COB, int(g(o.COB_ID_SYNC)) & 0x7FF, 0.0),
            (P.SRT_DC_P_PERIOD_US, self.period_us, 0.0),
            (P.SRT_DC_P_SYNC_OVERFLOW, int(g(o.SYNC_OVERFLOW)), 0.0),
            (P.SRT_DC_P_SYNC_TIMEOUT_US, int(g(o.SYNC_TIMEOUT)), 0.0),
            (P.SRT_DC_P_RPDO_TIMEOUT, int(g(o.RPDO_TIMEOUT)), 0.0),
            (P.SRT_DC_P_KP, 0, float(g(o.CSP_GAINS, 1))),
            (P.SRT_DC_P_KD, 0, float(g(o.CSP_GAINS, 2))),
            (P.SRT_DC_P_TN, 0, float(g(o.CSP_GAINS, 3))),
            (P.SRT_DC_P_IP_PERIOD, 0, ip_period_s(self)),
            (P.SRT_DC_P_MODES, self.supported_modes, 0.0),
            (P.SRT_DC_P_QS_OPTION, int(g(o.QUICK_STOP_OPTION)), 0.0),
            (P.SRT_DC_P_MAX_TORQUE, int(g(o.MAX_TORQUE)), 0.0),
            (P.SRT_DC_P_RAD_PER_COUNT, 0, sc.rad_per_count),
            (P.SRT_DC_P_RATED_TORQUE, 0, sc.rated_torque),
        ]
        for code, iv, fv in params:
            key = ("p", code)
            if force or self._pushed.get(key) != (iv, fv):
                self.cyc.command(P.SRT_DC_C_PARAM, code, iv, fv)
                self._pushed[key] = (iv, fv)
        for tx, comm0, map0, n_pdo in ((False, 0x1400, 0x1600, self.n_rpdo),
                                       (True, 0x1800, 0x1A00, self.n_tpdo)):
            for n in range(n_pdo):
                layout = self._layout(comm0 + n, map0 + n)
                pkey = ("pdo", tx, n)
                if force or self._pushed.get(pkey) != layout:
                    cob, valid, trans, entries, event_ms = layout
                    self.cyc.pdo(tx, n, cob, valid, trans, entries, event_ms)
                    self._pushed[pkey] = layout

    def _layout(self, comm: int, mapping: int
                ) -> tuple[int, bool, int, list[tuple[int, int]], int]:
        cob = int(self.od.get(comm, 1))
        entries = []
        for s in range(1, int(self.od.get(mapping, 0)) + 1):
            index, sub, _ = split_entry(int(self.od.get(mapping, s)))
            var = self.od.var(index, sub)
            entries.append((C_OBJECTS.get((index, sub), lib.SRT_DC_O_NONE),
                            _TYPE_CODE[var.dtype]))
        event_ms = int(self.od.get(comm, 5)) if comm >= 0x1800 and (comm, 5) in self.od else 0
        return cob & 0x7FF, not cob & COB_ID_INVALID, int(self.od.get(comm, 2)), entries, \
            event_ms

    # ------------------------------------------------------------------ overrides
    def _apply_mode(self) -> None:
        """The C side applies 0x6060 (csrc/drivecycle.c apply_mode)."""

    def _on_controlword_sdo(self, var: Variable, value: Value) -> None:
        if self.cycle is not None:
            self.cyc.command(lib.SRT_DC_C_CONTROLWORD, i=int(value))  # type: ignore[call-overload]

    def boot(self, now: float) -> list[Frame]:
        out = super().boot(now)
        self._push_config(force=True)
        self._push_objects(None)
        self.cyc.command(lib.SRT_DC_C_RESET_DEVICE)
        self.cyc.command(lib.SRT_DC_C_NMT, i=int(self.nmt))
        return out

    def _reset_communication(self, now: float) -> list[Frame]:
        out = super()._reset_communication(now)
        self._push_config()
        self.cyc.command(lib.SRT_DC_C_NMT, i=int(self.nmt))
        return out

    def _nmt_changed(self, before: f.NmtState) -> list[Frame]:
        """The C side applied start/stop/pre-operational itself (and any fault); here only
        the mirror of the NMT state for SDO and heartbeat."""
        return []

    def handle(self, can_id: int, data: bytes, now: float) -> list[Frame]:
        """A frame the C side handed over (SDO, NMT, foreign ones)."""
        if can_id == f.COB_NMT:
            return self._on_nmt(data, now)
        if self.nmt == f.NmtState.BOOTUP:
            return []
        if can_id == f.COB_SDO_RX + self.node_id:
            if self.nmt == f.NmtState.STOPPED:
                return []
            self._pull()
            before = self._objects()
            try:
                resp = self.sdo.handle(bytes(data))
            except Exception:  # noqa: BLE001 -- a hook bug must not take the drive down
                resp = f.sdo_abort(0, 0, f.SdoAbort.GENERAL)
            self._push_objects(before)
            self._push_config()
            if resp is None:
                self.stats.frames_dropped += 1 if len(data) != 8 else 0
                return []
            return [(f.COB_SDO_TX + self.node_id, resp)]
        self.stats.frames_foreign += 1
        return []

    def poll(self, now: float) -> list[Frame]:
        """Heartbeat production, the C side's events as EMCY frames, its step log."""
        out: list[Frame] = []
        for kind, reason, code, reg, k, detail in self.cyc.pop_events():
            if kind == lib.SRT_DC_E_FAULT:
                if reason == lib.SRT_DC_R_RPDO_TIMEOUT:
                    self.fault_reason = f"no RPDO for {detail} SYNCs"
                elif reason == lib.SRT_DC_R_SYNC_LOSS:
                    self.fault_reason = f"no SYNC for {detail * 1e-6:.1f} ms"
                else:
                    self.fault_reason = "left NMT operational with the drive enabled"
            elif kind == lib.SRT_DC_E_FAULT_RESET:
                self.fault_reason = ""
            self.stats.emcy_sent += 1
            cob = int(self.od.get(o.COB_ID_EMCY)) & 0x7FF
            out.append((cob, f.Emcy(code, reg, struct.pack("<I", k & 0xFFFFFFFF) + b"\0")
                        .encode()))
        self.drain_log()
        return out + self.heartbeat_due(now)

    def drain_log(self) -> None:
        recs = self.cyc.pop_log()
        if self.on_step is None:
            return
        for r in recs:
            self.on_step(StepRecord(int(r.k), float(r.t), f.NmtState(r.nmt).name,
                                    STATES[r.state].name, int(r.mode), int(r.controlword),
                                    int(r.statusword), float(r.torque_cmd), float(r.motor_q),
                                    float(r.motor_v), float(r.link_q), float(r.link_tip_acc),
                                    int(r.position_counts)))

    def next_deadline(self, now: float) -> float:
        hb_ms = int(self.opt(o.PRODUCER_HEARTBEAT))
        t = now + 0.05
        if hb_ms and self._last_hb is not None:
            t = min(t, self._last_hb + hb_ms * 1e-3)
        return max(t, now)

    def finish(self) -> None:
        """After the C thread stopped: the last records and the final counters."""
        self.drain_log()
        s = self._pull()
        self.stats.frames_dropped += int(s.stats.frames_dropped)
        st = s.stats
        if st.log_lost or st.rx_lost or st.ev_lost or st.send_errors:
            log.warning("drive cycle: %d step records, %d frames, %d events lost (rings "
                        "full), %d TPDO send errors", st.log_lost, st.rx_lost, st.ev_lost,
                        st.send_errors)


def run_drive_c(drive: CSimulatedDrive, stop: threading.Event,
                ready: threading.Event | None = None, priority: int = 0,
                warn: Callable[[str], None] | None = None) -> None:
    """The Python half of ``servo-rt plant --cycle c``: the C thread serves the cycle, this
    loop the frames it hands over, the heartbeat, the EMCYs and the step log."""
    run_drives_c([drive], stop, ready, priority, warn)


def run_drives_c(drives: list[CSimulatedDrive], stop: threading.Event,
                 ready: threading.Event | None = None, priority: int = 0,
                 warn: Callable[[str], None] | None = None,
                 group: DriveCycleGroup | None = None) -> None:
    """:func:`run_drive_c` for the nodes of one bus: one drive on its own C thread, several
    in ``group`` (one C thread for all, on the same fd); one Python thread for their SDO,
    NMT, heartbeats, EMCYs and step logs."""
    if len(drives) > 1 and group is None:
        raise ValueError("several drives on one bus need their DriveCycleGroup")
    server: DriveCycle | DriveCycleGroup = group if group is not None else drives[0].cyc
    cyc = drives[0].cyc          # any node sends on the shared fd
    clock = time.monotonic

    def send(frames: list[Frame]) -> None:
        for cob, data in frames:
            if not cyc.send(cob, data):
                log.warning("send 0x%03X failed: %s", cob, os.strerror(ffi.errno))

    for d in drives:
        send(d.boot(clock()))
    why = server.start(priority)
    if why and warn is not None:
        warn(why)
    if ready is not None:
        ready.set()
    try:
        while not stop.is_set():
            now = clock()
            server.wait(min(min(d.next_deadline(now) for d in drives) - now, 0.05))
            for d in drives:
                for cob, data in d.cyc.pop_rx():
                    send(d.handle(cob, data, clock()))
                send(d.poll(clock()))
    finally:
        server.stop()
        for d in drives:
            send(d.poll(clock()))
            d.finish()


def make_cycle(sock: BusSocket, node_id: int, plant: PlantPort) -> DriveCycle:
    if sock.fd is None:
        raise InputError(f"--cycle c: {sock.why_not}")
    return DriveCycle(sock.fd, node_id, plant, sock.udp)
