"""Master side of CiA 402: configure a drive, walk its state machine, command it in CST/CSP."""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

from servo_rt.canopen import frames as f
from servo_rt.canopen.master import CyclicExchange, Master, MasterError, PdoPlan, default_plan
from servo_rt.cia402 import objects as o
from servo_rt.cia402.statemachine import State, controlword_for, state_from_statusword
from servo_rt.cia402.units import Scaling

if TYPE_CHECKING:
    from servo_rt.cia402.layout import AxisDrive

log = logging.getLogger("servo_rt.cia402")


@dataclass
class AxisSetup:
    mode: int = o.Mode.CST
    period: float = 0.0005            # s, SYNC period = 0x1006
    bitrate: int = 1_000_000          # bit/s, for the bus-load check
    heartbeat_ms: int = 50            # 0x1017 of the drive
    rpdo_timeout_syncs: int = 20      # 0x2011 of the drive
    sync_timeout_us: int = 50_000     # 0x2010 of the drive
    link_every: int = 2               # TPDO3 (link data) every n-th SYNC; 0: off
    sync_overflow: int = 240          # 0x1019: SYNC counter 1..240 (lets the drive see lost SYNCs)
    max_load: float = 1.0
    drive: AxisDrive | None = None    # the axis' EDS, PDO plan, SDO writes (None: the bundled
                                      # drive's default plan)
    scaling: Scaling | None = None    # the configuration's, for what the drive has no object of
    mode_timeout: float = 1.0         # s for 0x6061 to confirm a mode change


class Cia402Axis:
    def __init__(self, master: Master, setup: AxisSetup) -> None:
        self.master = master
        self.setup = setup
        self.scaling: Scaling | None = None
        self.plan: PdoPlan = (setup.drive.plan if setup.drive is not None
                              else default_plan(setup.mode, setup.link_every))
        self.cyclic: CyclicExchange | None = None

    def _has(self, index: int, sub: int = 0) -> bool:
        return self.master.node.object_dictionary.get_variable(index, sub) is not None

    def configure(self) -> Scaling:
        """By SDO, in pre-operational: check the device type, heartbeat, watchdogs (the
        simulated drive's 0x2010/0x2011 where the EDS has them), the configured writes, mode
        (waited for), 0x60C2, PDO mapping; read the scaling where the drive has it."""
        m, s = self.master, self.setup
        self._check_device_type()
        m.write(o.PRODUCER_HEARTBEAT, 0, s.heartbeat_ms)
        if self._has(o.RPDO_TIMEOUT):
            m.write(o.RPDO_TIMEOUT, 0, s.rpdo_timeout_syncs)
        if self._has(o.SYNC_TIMEOUT):
            m.write(o.SYNC_TIMEOUT, 0, s.sync_timeout_us)
        if s.drive is not None:
            for info, value in s.drive.writes:
                m.write(info.index, info.sub, value)
        self.set_mode(int(s.mode))
        if s.drive is not None and s.drive.ip_period is not None:
            value, index = s.drive.ip_period
            m.write(o.IP_PERIOD, 1, value)
            m.write(o.IP_PERIOD, 2, index)
        self.scaling = self._scaling()
        self.cyclic = m.configure_pdos(self.plan, s.period, s.bitrate, s.sync_overflow, s.max_load)
        return self.scaling

    def _check_device_type(self) -> None:
        m = self.master
        if not self._has(o.DEVICE_TYPE):
            return
        dt = int(m.read(o.DEVICE_TYPE))
        if dt & 0xFFFF != 402:
            raise MasterError(f"node {m.node_id}: {m.label(o.DEVICE_TYPE)}: the node reports "
                              f"0x{dt:08X} (device profile {dt & 0xFFFF}), not a CiA 402 drive")

    def set_mode(self, mode: int) -> None:
        """Write 0x6060 and wait until 0x6061 shows it (CiA 402: the drive confirms)."""
        m = self.master
        m.write(o.MODES_OF_OPERATION, 0, mode)
        deadline = time.monotonic() + self.setup.mode_timeout
        while True:
            shown = int(m.read(o.MODES_DISPLAY))
            if shown == mode:
                return
            if time.monotonic() > deadline:
                raise MasterError(f"node {m.node_id}: {m.label(o.MODES_DISPLAY)}: the drive "
                                  f"shows mode {shown}, not {mode}, {self.setup.mode_timeout:g} s "
                                  f"after {m.label(o.MODES_OF_OPERATION)} = {mode}")
            time.sleep(0.01)

    def _scaling(self) -> Scaling:
        """0x608F, 0x6091, 0x6076 where the drive has them, else the configuration's."""
        m, cfg = self.master, self.setup.scaling
        missing = [f"0x{i:04X}" for i in (o.ENCODER_RESOLUTION, o.GEAR_RATIO, o.MOTOR_RATED_TORQUE)
                   if not self._has(i, 1 if i != o.MOTOR_RATED_TORQUE else 0)]
        if missing and cfg is None:
            raise MasterError(f"node {m.node_id}: the drive has no {', '.join(missing)}; the "
                              f"configuration must give the scaling")
        counts = (int(m.read(o.ENCODER_RESOLUTION, 1)), int(m.read(o.ENCODER_RESOLUTION, 2))) \
            if self._has(o.ENCODER_RESOLUTION, 1) else None
        gear = (int(m.read(o.GEAR_RATIO, 1)), int(m.read(o.GEAR_RATIO, 2))) \
            if self._has(o.GEAR_RATIO, 1) else None
        rated = int(m.read(o.MOTOR_RATED_TORQUE)) if self._has(o.MOTOR_RATED_TORQUE) else None
        if missing:
            log.info("node %d: no %s in the EDS: the configuration's scaling is used for it",
                     m.node_id, ", ".join(missing))
        if gear is not None and gear[1] == 0:
            raise MasterError(f"node {m.node_id}: {m.label(o.GEAR_RATIO, 2)} is 0")
        return Scaling(
            Scaling.from_objects(*counts, 1, 1, 1000).counts_per_rev if counts
            else cfg.counts_per_rev,  # type: ignore[union-attr]
            gear[0] / gear[1] if gear else cfg.gear_ratio,  # type: ignore[union-attr]
            rated / 1000.0 if rated is not None else cfg.rated_torque)  # type: ignore[union-attr]

    def state(self) -> State | None:
        return state_from_statusword(int(self.master.read(o.STATUSWORD)))

    def goto_by_sdo(self, goal: State, timeout: float = 2.0) -> State:
        """Walk the state machine by SDO writes of the controlword (no SYNC needed)."""
        deadline = time.monotonic() + timeout
        cw = 0
        while True:
            st = self.state()
            if st == goal:
                return st
            if time.monotonic() > deadline:
                raise MasterError(f"drive stuck in {st} on the way to {goal}")
            cw = controlword_for(st, goal, cw)
            self.master.write(o.CONTROLWORD, 0, cw)

    def start(self) -> None:
        self.master.nmt(f.NmtCommand.START)


class CyclicStateWalker:
    """Per tick: the controlword towards a goal state from the last statusword (PDO path)."""

    def __init__(self, goal: State = State.OPERATION_ENABLED) -> None:
        self.goal = goal
        self.cw = 0

    def controlword(self, statusword: int) -> int:
        st = state_from_statusword(statusword)
        if st == self.goal:
            self.cw = 0x000F if self.goal == State.OPERATION_ENABLED else self.cw
            return self.cw
        self.cw = controlword_for(st, self.goal, self.cw)
        return self.cw
