"""The simulated CiA 402 drive as a pure function of the frames it receives.

``SimulatedDrive.handle(can_id, data, now)`` and ``poll(now)`` return the frames to send;
the process around it (:mod:`servo_rt.drive.process`) only moves frames between the bus
and this object. The physics advances exactly one communication cycle period (0x1006) per
SYNC, so the run depends on the sequence of frames, not on when the process is scheduled.
Only the watchdogs that are defined in wall time (SYNC loss, heartbeat production) use
``now``.
"""
from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass, field

from servo_rt.canopen import frames as f
from servo_rt.canopen.od import ObjectDictionary, SdoAbortError, Value, Variable
from servo_rt.canopen.pdo import COB_ID_INVALID, PdoMapping, split_entry
from servo_rt.canopen.sdo_server import SdoServer
from servo_rt.cia402 import objects as o
from servo_rt.cia402.statemachine import (
    SW,
    State,
    apply_command,
    decode_command,
    statusword_for,
)
from servo_rt.cia402.units import Scaling
from servo_rt.core.ffi import ffi, lib
from servo_rt.drive.config import DriveConfig
from servo_rt.drive.od import make_od, pdo_counts
from servo_rt.drive.plant_port import Measurements, PlantPort

Frame = tuple[int, bytes]


@dataclass
class DriveStats:
    syncs: int = 0
    frames_dropped: int = 0      # malformed frames addressed to us (wrong length, bad NMT ...)
    frames_foreign: int = 0      # COB-IDs this node does not consume
    rpdo_received: int = 0
    rpdo_length_errors: int = 0
    rpdo_missed: int = 0         # SYNC cycles in Operation enabled without a new RPDO
    syncs_lost: int = 0          # gaps in the SYNC counter: periods stepped without a SYNC
    sync_jumps: int = 0          # counter gaps longer than the SYNC watchdog: resynchronised
    tpdo_sent: int = 0
    emcy_sent: int = 0


@dataclass
class StepRecord:
    """True state at SYNC number ``k`` (time k * dt) and the torque applied from then on."""
    k: int
    t: float                 # s
    nmt: str
    state: str
    mode: int
    controlword: int
    statusword: int
    torque_cmd: float        # N*m motor side, applied over [t, t + dt)
    motor_q: float           # rad, motor side
    motor_v: float           # rad/s, motor side
    link_q: float            # rad, link side
    link_tip_acc: float      # m/s^2
    position_counts: int


@dataclass
class _Pdo:
    cob_id: int
    valid: bool
    trans_type: int
    layout: struct.Struct
    vars: list[Variable]
    pending: bytes | None = None     # RPDO data received since the last SYNC; TPDO: last sent
    event_ms: int = 0                # TPDO (254/255): event timer 0x1800:5, ms (0: off)
    sent_k: int = 0                  # TPDO (254/255): the SYNC count when it last went out


@dataclass
class SimulatedDrive:
    node_id: int
    cfg: DriveConfig
    plant: PlantPort
    on_step: Callable[[StepRecord], None] | None = None
    stats: DriveStats = field(default_factory=DriveStats)
    _emcyq: list[Frame] = field(default_factory=list, init=False, repr=False)

    def __post_init__(self) -> None:
        f.check_node_id(self.node_id)
        self.od: ObjectDictionary = make_od(self.node_id, self.cfg)
        self.n_rpdo, self.n_tpdo = pdo_counts(self.od)
        self._fallback = fallback_values(self.cfg)
        self.sdo = SdoServer(self.od)
        self.nmt = f.NmtState.BOOTUP
        self.state = State.NOT_READY_TO_SWITCH_ON
        self._prev_cw = 0
        self._rpdos: list[_Pdo] = []
        self._tpdos: list[_Pdo] = []
        self._by_cob: dict[int, _Pdo] = {}
        self._k = 0                     # SYNCs consumed since reset (physics steps)
        self._sync_ref: float | None = None   # last SYNC (or arming) time for the watchdog
        self._last_hb: float | None = None
        self._last_counter: int | None = None
        self._fresh_rpdo = False
        self._missed = 0
        self._torque = 0.0
        self._limited = False
        self._meas: Measurements = self.plant.reset()
        self._loop = ffi.new("srt_dloop *")    # the drive's loops (csrc/dloop_cdef.h)
        self._loop_in = ffi.new("srt_dloop_in *")
        gains = ffi.new("srt_dloop_gains *")
        if lib.srt_dloop_init(self._loop, gains, 0.0) != lib.SRT_OK:
            raise ValueError("srt_dloop_init")
        self._install_hooks()
        self.fault_reason = ""

    # ------------------------------------------------------------------ set-up
    def opt(self, index: int, sub: int = 0) -> Value:
        """An object the drive reads that its dictionary may lack (a device of ``--eds``
        without it): the object's value, else the configuration's (:func:`fallback_values`)."""
        if (index, sub) in self.od:
            return self.od.get(index, sub)
        return self._fallback.get((index, sub), 0)

    def set_opt(self, index: int, sub: int, value: Value) -> None:
        """Set an object if the dictionary has it."""
        if (index, sub) in self.od:
            self.od.set(index, sub, value)

    @property
    def period_us(self) -> int:
        """The physics step per SYNC: 0x1006 in us, the configuration's period_us while 0x1006
        is 0 (a device whose EDS leaves it unset until the master writes it)."""
        return int(self.od.get(o.COMM_CYCLE_PERIOD)) or self.cfg.period_us

    @property
    def supported_modes(self) -> int:
        """0x6502 bits of the modes 0x6060 may select: the dictionary's that this drive runs."""
        return int(self.opt(o.SUPPORTED_MODES)) & o.SUPPORTED_MODES_BITS

    @property
    def scaling(self) -> Scaling:
        g = self.opt
        return Scaling.from_objects(int(g(o.ENCODER_RESOLUTION, 1)), int(g(o.ENCODER_RESOLUTION, 2)),
                                    int(g(o.GEAR_RATIO, 1)), int(g(o.GEAR_RATIO, 2)),
                                    int(g(o.MOTOR_RATED_TORQUE)))

    def _install_hooks(self) -> None:
        od = self.od
        od.var(o.MODES_OF_OPERATION).hook = self._on_mode
        od.var(o.CONTROLWORD).hook = self._on_controlword_sdo
        if (o.PRODUCER_HEARTBEAT, 0) in od:
            od.var(o.PRODUCER_HEARTBEAT).hook = self._on_heartbeat_time
        for n in range(self.n_rpdo):
            self._pdo_hooks(0x1400 + n, 0x1600 + n, rx=True)
        for n in range(self.n_tpdo):
            self._pdo_hooks(0x1800 + n, 0x1A00 + n, rx=False)

    def _pdo_hooks(self, comm: int, mapping: int, rx: bool) -> None:
        od = self.od

        def cob_hook(var: Variable, value: Value) -> None:
            old = int(var.value)
            if not old & COB_ID_INVALID and not int(value) & COB_ID_INVALID \
                    and (old & 0x7FF) != (int(value) & 0x7FF):
                raise SdoAbortError(f.SdoAbort.INVALID_VALUE, "change COB-ID of a valid PDO")
            if int(value) & 0x2000_0000:
                raise SdoAbortError(f.SdoAbort.INVALID_VALUE, "29-bit COB-IDs unsupported")
            var.value = int(value)  # type: ignore[assignment]
            self._build_pdos()

        def type_hook(var: Variable, value: Value) -> None:
            if not (int(value) <= 240 or int(value) >= 254):
                raise SdoAbortError(f.SdoAbort.INVALID_VALUE, f"transmission type {value}")
            var.value = int(value)  # type: ignore[assignment]
            self._build_pdos()

        def count_hook(var: Variable, value: Value) -> None:
            if not int(od.get(comm, 1)) & COB_ID_INVALID:
                raise SdoAbortError(f.SdoAbort.DEVICE_STATE, "PDO valid: disable it first")
            bits = 0
            for s in range(1, int(value) + 1):   # type: ignore[call-overload]
                _, _, nbits = split_entry(int(od.get(mapping, s)))
                if nbits == 0:
                    raise SdoAbortError(f.SdoAbort.PARAMETER_INCOMPATIBLE, f"entry {s} empty")
                bits += nbits
            if bits > 64:
                raise SdoAbortError(f.SdoAbort.PDO_LENGTH, f"{bits} bits")
            var.value = int(value)  # type: ignore[assignment]
            self._build_pdos()

        def entry_hook(var: Variable, value: Value) -> None:
            if int(od.get(mapping, 0)) != 0 or not int(od.get(comm, 1)) & COB_ID_INVALID:
                raise SdoAbortError(f.SdoAbort.DEVICE_STATE, "set sub 0 to 0 and disable first")
            index, sub, nbits = split_entry(int(value))   # type: ignore[call-overload]
            target = od.var(index, sub)          # NO_OBJECT / NO_SUBINDEX
            ok = target.pdo_mappable and (target.writable if rx else target.readable)
            if not ok or nbits != PdoMapping.from_od(od, [(index, sub)]).size * 8:
                raise SdoAbortError(f.SdoAbort.NOT_MAPPABLE, f"0x{index:04X}:{sub}")

        def rebuild_hook(var: Variable, value: Value) -> None:
            var.value = value
            self._build_pdos()

        od.var(comm, 1).hook = cob_hook
        od.var(comm, 2).hook = type_hook
        if not rx and (comm, 5) in od:
            od.var(comm, 5).hook = rebuild_hook     # the event timer
        od.var(mapping, 0).hook = count_hook
        for s in od.objects[mapping].subs:
            if s:
                od.var(mapping, s).hook = entry_hook

    def _build_pdos(self, keep: bool = True) -> None:
        def build(comm: int, mapping: int) -> _Pdo:
            cob = int(self.od.get(comm, 1))
            entries = [split_entry(int(self.od.get(mapping, s)))
                       for s in range(1, int(self.od.get(mapping, 0)) + 1)]
            layout = PdoMapping.from_od(self.od, [(i, s) for i, s, _ in entries])
            event = int(self.od.get(comm, 5)) if comm >= 0x1800 and (comm, 5) in self.od else 0
            return _Pdo(cob & 0x7FF, not cob & COB_ID_INVALID, int(self.od.get(comm, 2)),
                        layout.struct, [self.od.var(i, s) for i, s, _ in entries],
                        event_ms=event)

        old = self._tpdos if keep else []
        self._rpdos = [build(0x1400 + n, 0x1600 + n) for n in range(self.n_rpdo)]
        self._tpdos = [build(0x1800 + n, 0x1A00 + n) for n in range(self.n_tpdo)]
        for new, was in zip(self._tpdos, old):     # an unchanged TPDO keeps what it last sent
            if (new.cob_id, new.valid, new.trans_type, new.event_ms,
                    [(v.index, v.sub) for v in new.vars]) == (
                    was.cob_id, was.valid, was.trans_type, was.event_ms,
                    [(v.index, v.sub) for v in was.vars]):
                new.pending, new.sent_k = was.pending, was.sent_k
        self._by_cob = {p.cob_id: p for p in self._rpdos if p.valid}

    def _on_mode(self, var: Variable, value: Value) -> None:
        mode = int(value)  # type: ignore[call-overload]
        if not 1 <= mode <= 10 or not self.supported_modes & o.mode_bit(mode):
            ok = [m for m in range(1, 11) if self.supported_modes & o.mode_bit(m)]
            raise SdoAbortError(f.SdoAbort.INVALID_VALUE,
                                f"mode {value} (supported: {', '.join(map(str, ok))})")
        var.value = mode
        if not self._torque_on:
            self._apply_mode()

    def _apply_mode(self) -> None:
        """0x6060 -> 0x6061 once the drive runs it (csrc/drivecycle.c apply_mode): at a SYNC
        while the loops run, at once with the power stage off."""
        want = int(self.od.get(o.MODES_OF_OPERATION))
        if want == int(self.od.get(o.MODES_DISPLAY)) or not 1 <= want <= 10 \
                or not self.supported_modes & o.mode_bit(want):
            return
        self.od.set(o.MODES_DISPLAY, 0, want)
        lib.srt_dloop_reset(self._loop, self._meas.motor_q)

    def _on_controlword_sdo(self, var: Variable, value: Value) -> None:
        self._controlword(int(value))  # type: ignore[call-overload]

    def _on_heartbeat_time(self, var: Variable, value: Value) -> None:
        self._last_hb = None      # restart production with the new period

    # ------------------------------------------------------------------ boot
    def boot(self, now: float) -> list[Frame]:
        """Power-on / reset node: defaults, plant reset, boot-up message, pre-operational."""
        self.od.reset()
        self.sdo.reset()
        self._build_pdos(keep=False)
        self.state = State.SWITCH_ON_DISABLED        # transition 1 is automatic
        self._prev_cw = 0
        self._k = 0
        self._sync_ref = None
        self._last_counter = None
        self._last_hb = now
        self._torque = 0.0
        self._meas = self.plant.reset()
        self._update_actuals()
        self.nmt = f.NmtState.PRE_OPERATIONAL
        return [(f.COB_HEARTBEAT + self.node_id, f.encode_heartbeat(f.NmtState.BOOTUP))]

    def _reset_communication(self, now: float) -> list[Frame]:
        self.od.reset(0x1000, 0x1FFF)
        self.sdo.reset()
        self._build_pdos()
        self._last_hb = now
        self.nmt = f.NmtState.PRE_OPERATIONAL
        return [(f.COB_HEARTBEAT + self.node_id, f.encode_heartbeat(f.NmtState.BOOTUP))]

    # ------------------------------------------------------------------ receive
    def handle(self, can_id: int, data: bytes, now: float) -> list[Frame]:
        """One received frame; returns the frames to send. Never raises for bad input."""
        nid = self.node_id
        if can_id == f.COB_NMT:
            return self._on_nmt(data, now)
        if self.nmt == f.NmtState.BOOTUP:
            return []
        if can_id == int(self.od.get(o.COB_ID_SYNC)) & 0x7FF:
            if self.nmt == f.NmtState.STOPPED:
                return []
            try:
                counter = f.decode_sync(bytes(data))
            except f.FrameError:
                self.stats.frames_dropped += 1
                return []
            return self._on_sync(now, counter)
        if can_id == f.COB_SDO_RX + nid:
            if self.nmt == f.NmtState.STOPPED:
                return []
            try:
                resp = self.sdo.handle(bytes(data))
            except Exception:  # noqa: BLE001 -- a hook bug must not take the drive down
                resp = f.sdo_abort(0, 0, f.SdoAbort.GENERAL)
            if resp is None:
                self.stats.frames_dropped += 1 if len(data) != 8 else 0
                return self._drain_emcy()
            return [(f.COB_SDO_TX + nid, resp)] + self._drain_emcy()
        pdo = self._by_cob.get(can_id)
        if pdo is not None:
            if self.nmt != f.NmtState.OPERATIONAL:
                return []
            if len(data) < pdo.layout.size:
                self.stats.rpdo_length_errors += 1
                return [self._emcy(f.EMCY_PDO_LENGTH, f.ERR_REG_COMMUNICATION, clear=True)]
            self.stats.rpdo_received += 1
            if pdo.trans_type >= 254:       # event-driven: act at once
                self._apply_rpdo(pdo, bytes(data))
            else:
                pdo.pending = bytes(data[: pdo.layout.size])
            return self._drain_emcy()
        self.stats.frames_foreign += 1
        return []

    def _on_nmt(self, data: bytes, now: float) -> list[Frame]:
        try:
            cmd, target = f.decode_nmt(bytes(data))
        except f.FrameError:
            self.stats.frames_dropped += 1
            return []
        if target not in (0, self.node_id):
            return []
        if cmd == f.NmtCommand.RESET_NODE:
            return self.boot(now)
        if cmd == f.NmtCommand.RESET_COMMUNICATION:
            return self._reset_communication(now)
        before = self.nmt
        self.nmt = {
            f.NmtCommand.START: f.NmtState.OPERATIONAL,
            f.NmtCommand.STOP: f.NmtState.STOPPED,
            f.NmtCommand.ENTER_PRE_OPERATIONAL: f.NmtState.PRE_OPERATIONAL,
        }[cmd]
        return self._nmt_changed(before)

    def _nmt_changed(self, before: f.NmtState) -> list[Frame]:
        """The cyclic side of an NMT state change: leaving Operational with torque on is a
        fault; entering it restarts the RPDO and SYNC watchdogs."""
        if before == f.NmtState.OPERATIONAL and self.nmt != before and self._torque_on:
            self._fault(f.EMCY_COMMUNICATION, "left NMT operational with the drive enabled")
        if self.nmt == f.NmtState.OPERATIONAL and before != self.nmt:
            self._missed = 0
            self._sync_ref = None
        return self._drain_emcy()

    # ------------------------------------------------------------------ CiA 402
    @property
    def _torque_on(self) -> bool:
        return self.state in (State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE)

    def _controlword(self, cw: int) -> None:
        self.od.set(o.CONTROLWORD, 0, cw)
        cmd = decode_command(cw, self._prev_cw)
        self._prev_cw = cw
        qs_option = int(self.od.get(o.QUICK_STOP_OPTION))
        new = apply_command(self.state, cmd, quick_stop_stays=qs_option >= 5)
        if new == State.SWITCH_ON_DISABLED and self.state == State.FAULT:
            self.od.set(o.ERROR_CODE, 0, 0)
            self.od.set(o.ERROR_REGISTER, 0, 0)
            self.fault_reason = ""
            self._queue_emcy(f.EMCY_NO_ERROR, 0)
        if new == State.OPERATION_ENABLED and self.state != new:
            self._missed = 0
            self._sync_ref = None        # the SYNC watchdog starts with the next poll
            lib.srt_dloop_reset(self._loop, self._meas.motor_q)
        self.state = new
        self._update_statusword()

    def _fault(self, code: int, reason: str) -> None:
        """Fault reaction: torque off at once, statusword fault, EMCY."""
        if self.state == State.FAULT:
            return
        self.state = State.FAULT          # fault reaction (torque off) completes at once
        self._torque = 0.0
        self.fault_reason = reason
        reg = f.ERR_REG_GENERIC | (f.ERR_REG_COMMUNICATION if code & 0xF000 == 0x8000 else 0)
        self.od.set(o.ERROR_CODE, 0, code)
        self.od.set(o.ERROR_REGISTER, 0, reg)
        self._queue_emcy(code, reg)
        self._update_statusword()

    def _queue_emcy(self, code: int, reg: int) -> None:
        self._emcyq.append(self._emcy(code, reg))

    def _emcy(self, code: int, reg: int, clear: bool = False) -> Frame:
        self.stats.emcy_sent += 1
        cob = int(self.od.get(o.COB_ID_EMCY)) & 0x7FF
        return (cob, f.Emcy(code, reg if not clear else int(self.od.get(o.ERROR_REGISTER)) | reg,
                            struct.pack("<I", self._k & 0xFFFFFFFF) + b"\0").encode())

    def _drain_emcy(self) -> list[Frame]:
        if not self._emcyq:
            return []
        q, self._emcyq = self._emcyq, []
        return q

    def _update_statusword(self) -> None:
        extra = int(SW.REMOTE)
        if self.state == State.OPERATION_ENABLED and (
                int(self.od.get(o.MODES_DISPLAY)) != o.Mode.IP
                or self._prev_cw & lib.SRT_CW_IP_ENABLE):
            extra |= SW.FOLLOWS_COMMAND          # bit 12; in IP: ip mode active
        if self._limited:
            extra |= SW.INTERNAL_LIMIT
        self.od.set(o.STATUSWORD, 0, statusword_for(self.state, extra))

    def _update_actuals(self) -> None:
        sc, m = self.scaling, self._meas
        self.od.set(o.POSITION_ACTUAL, 0, sc.motor_rad_to_counts(m.motor_q))
        self.od.set(o.VELOCITY_ACTUAL, 0, sc.motor_rad_s_to_counts_per_s(m.motor_v))
        self.od.set(o.TORQUE_ACTUAL, 0, sc.torque_to_permille(m.torque))
        self.set_opt(o.LINK_STATE, 1, float(m.link_q))
        self.set_opt(o.LINK_STATE, 2, float(m.link_tip_acc))
        self._update_statusword()

    def _apply_rpdo(self, pdo: _Pdo, data: bytes) -> None:
        values = pdo.layout.unpack_from(data)
        for var, value in zip(pdo.vars, values):
            if var.index == o.CONTROLWORD:
                continue
            var.value = value
        for var, value in zip(pdo.vars, values):
            if var.index == o.CONTROLWORD:
                self._controlword(int(value))
        if not self._torque_on:
            self._apply_mode()
        self._fresh_rpdo = True

    def _torque_command(self) -> float:
        """Motor torque (N*m) for the next period from mode, state and targets."""
        sc, g = self.scaling, self.opt
        self._limited = False
        if not self._torque_on:
            return 0.0
        limit = sc.permille_to_torque(int(g(o.MAX_TORQUE)))
        if self.state == State.QUICK_STOP_ACTIVE:
            tau = -float(g(o.CSP_GAINS, 2)) * self._meas.motor_v   # brake on the kd gain
        else:
            gains = self._loop.g
            gains.kp, gains.kd, gains.tn = (float(g(o.CSP_GAINS, s)) for s in (1, 2, 3))
            rpc = sc.rad_per_count
            x = self._loop_in
            x.mode = int(g(o.MODES_DISPLAY))
            x.ip_enable = int(bool(self._prev_cw & lib.SRT_CW_IP_ENABLE))
            x.q_t = int(g(o.TARGET_POSITION)) * rpc
            x.v_t = int(g(o.TARGET_VELOCITY)) * rpc
            x.tau_t = sc.permille_to_torque(int(g(o.TARGET_TORQUE)))
            x.v_ff = int(g(o.VELOCITY_OFFSET)) * rpc
            x.tau_ff = sc.permille_to_torque(int(g(o.TORQUE_OFFSET)))
            x.ip_x = int(g(o.IP_DATA, 1)) * rpc
            x.ip_period = ip_period_s(self)
            x.q, x.v, x.limit = self._meas.motor_q, self._meas.motor_v, limit
            tau = float(lib.srt_dloop_torque(self._loop, x,
                                             self.period_us * 1e-6))
        if abs(tau) > limit:
            self._limited = True
            tau = limit if tau > 0 else -limit
        return tau

    # ------------------------------------------------------------------ SYNC
    def _catch_up(self, counter: int | None) -> None:
        """SYNCs lost on the way (UDP) show as a gap in the SYNC counter (0x1019 >= 2): the
        physics still advances one period per SYNC the master sent, with the torque held. A
        gap longer than half the counter's range or than the SYNC watchdog allows is a counter
        out of step (corrupted, restarted, gone back), not lost SYNCs: taken as the new count,
        nothing stepped."""
        overflow = int(self.opt(o.SYNC_OVERFLOW))
        last, self._last_counter = self._last_counter, counter
        if counter is None or last is None or overflow < 2:
            return
        missing = (counter - last - 1) % overflow
        timeout_us = int(self.opt(o.SYNC_TIMEOUT))
        if missing > overflow // 2 or (timeout_us and missing * self.period_us > timeout_us):
            self.stats.sync_jumps += 1
            return
        dt = self.period_us * 1e-6
        for _ in range(missing):
            self.stats.syncs_lost += 1
            self._log_step(dt)
            self._meas = self.plant.step(self._torque, dt)
            self._k += 1
        if missing:
            self._update_actuals()

    def _log_step(self, dt: float) -> None:
        if self.on_step is not None:
            m = self._meas
            self.on_step(StepRecord(self._k, self._k * dt, self.nmt.name, self.state.name,
                                    int(self.od.get(o.MODES_DISPLAY)), self._prev_cw,
                                    int(self.od.get(o.STATUSWORD)), self._torque, m.motor_q,
                                    m.motor_v, m.link_q, m.link_tip_acc,
                                    int(self.od.get(o.POSITION_ACTUAL))))

    def _tpdo_due(self, pdo: _Pdo) -> bytes | None:
        """The TPDO's data if it goes out at this SYNC (csrc/drivecycle.c send_tpdo):
        synchronous every trans_type SYNCs, event-driven (254/255) when its data changed
        since it last went out, once after it was configured, and when its event timer
        0x1800:5 expired (in SYNC periods)."""
        tt = pdo.trans_type
        sync = 1 <= tt <= 240 and self._k % tt == 0
        if not pdo.valid or (not sync and tt < 254):
            return None
        data = pdo.layout.pack(*[v.value for v in pdo.vars])
        if not sync:
            timer = pdo.event_ms and (self._k - pdo.sent_k) * self.period_us >= \
                pdo.event_ms * 1000
            if data == pdo.pending and not timer:
                return None
            pdo.pending, pdo.sent_k = data, self._k     # TPDO: what it last sent, when
        return data

    def _on_sync(self, now: float, counter: int | None = None) -> list[Frame]:
        self.stats.syncs += 1
        self._sync_ref = now
        self._catch_up(counter)
        out: list[Frame] = []
        operational = self.nmt == f.NmtState.OPERATIONAL
        if operational:
            self._fresh_rpdo = False
            for pdo in self._rpdos:
                if pdo.pending is not None and pdo.trans_type <= 240:
                    self._apply_rpdo(pdo, pdo.pending)
                    pdo.pending = None
            if self.state == State.OPERATION_ENABLED:
                if self._fresh_rpdo:
                    self._missed = 0
                else:
                    self._missed += 1
                    self.stats.rpdo_missed += 1
                    limit = int(self.opt(o.RPDO_TIMEOUT))
                    if limit and self._missed > limit:
                        self._fault(f.EMCY_RPDO_TIMEOUT, f"no RPDO for {self._missed} SYNCs")
        if self.state == State.QUICK_STOP_ACTIVE and abs(self._meas.motor_v) < 1e-3 \
                and int(self.od.get(o.QUICK_STOP_OPTION)) < 5:
            self.state = State.SWITCH_ON_DISABLED       # quick stop completed (option 1..4)
        self._update_statusword()
        # Sample at SYNC and send the synchronous TPDOs (state at time k * dt).
        if operational:
            for pdo in self._tpdos:
                data = self._tpdo_due(pdo)
                if data is not None:
                    out.append((pdo.cob_id, data))
                    self.stats.tpdo_sent += 1
        # Step the physics exactly one communication cycle period.
        dt = self.period_us * 1e-6
        self._apply_mode()
        self._torque = self._torque_command()
        self._log_step(dt)
        self._meas = self.plant.step(self._torque, dt)
        self._k += 1
        self._update_actuals()
        return out + self._drain_emcy()

    # ------------------------------------------------------------------ time
    def heartbeat_due(self, now: float) -> list[Frame]:
        """The heartbeat frame if one is due (0x1017), else nothing."""
        if self.nmt == f.NmtState.BOOTUP:
            return []
        hb_ms = int(self.opt(o.PRODUCER_HEARTBEAT))
        if hb_ms and (self._last_hb is None or now - self._last_hb >= hb_ms * 1e-3):
            self._last_hb = now
            return [(f.COB_HEARTBEAT + self.node_id, f.encode_heartbeat(self.nmt))]
        return []

    def poll(self, now: float) -> list[Frame]:
        """Wall-time duties: heartbeat production, SYNC loss watchdog."""
        if self.nmt == f.NmtState.BOOTUP:
            return []
        out = self.heartbeat_due(now)
        timeout_us = int(self.opt(o.SYNC_TIMEOUT))
        if timeout_us and self._torque_on and self.nmt == f.NmtState.OPERATIONAL:
            if self._sync_ref is None:
                self._sync_ref = now
            elif now - self._sync_ref > timeout_us * 1e-6:
                self._fault(f.EMCY_SYNC_LOSS,
                            f"no SYNC for {1e3 * (now - self._sync_ref):.1f} ms")
        return out + self._drain_emcy()

    def next_deadline(self, now: float) -> float:
        """Latest time the process should call poll() again (s, same clock as now)."""
        hb_ms = int(self.opt(o.PRODUCER_HEARTBEAT))
        t = now + 0.05
        if hb_ms and self._last_hb is not None:
            t = min(t, self._last_hb + hb_ms * 1e-3)
        timeout_us = int(self.opt(o.SYNC_TIMEOUT))
        if timeout_us and self._torque_on:
            t = min(t, now + timeout_us * 1e-6 / 4)
        return max(t, now)


def fallback_values(cfg: DriveConfig) -> dict[tuple[int, int], Value]:
    """What the drive uses for an object its dictionary lacks (``--eds`` of a device without
    the manufacturer objects or the scaling objects): the configuration's value."""
    return {
        (o.SYNC_TIMEOUT, 0): cfg.sync_timeout_us, (o.RPDO_TIMEOUT, 0): cfg.rpdo_timeout_syncs,
        (o.CSP_GAINS, 1): cfg.csp_kp, (o.CSP_GAINS, 2): cfg.csp_kd, (o.CSP_GAINS, 3): cfg.csp_tn,
        (o.ENCODER_RESOLUTION, 1): cfg.encoder_counts, (o.ENCODER_RESOLUTION, 2): 1,
        (o.GEAR_RATIO, 1): cfg.gear_motor_revs, (o.GEAR_RATIO, 2): cfg.gear_shaft_revs,
        (o.MOTOR_RATED_TORQUE, 0): cfg.rated_torque_mNm,
        (o.MAX_TORQUE, 0): cfg.max_torque_permille, (o.QUICK_STOP_OPTION, 0): 2,
        (o.SUPPORTED_MODES, 0): o.SUPPORTED_MODES_BITS, (o.MODES_DISPLAY, 0): o.Mode.CST,
    }


def ip_period_s(drive: SimulatedDrive) -> float:
    """0x60C2 in s (value * 10^index; 0: one SYNC period)."""
    return float(int(drive.opt(o.IP_PERIOD, 1)) * 10.0 ** int(drive.opt(o.IP_PERIOD, 2)))
