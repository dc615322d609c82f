"""Master side of CiA 402: configure a drive, walk its state machine, command it in CST/CSP."""
from __future__ import annotations

import time
from dataclasses import dataclass

from servo_rt.canopen import frames as f
from servo_rt.canopen.master import CyclicExchange, Master, MasterError, PdoPlan, default_plan
from servo_rt.cia402 import objects as o
from servo_rt.cia402.statemachine import State, controlword_for, state_from_statusword
from servo_rt.cia402.units import Scaling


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


class Cia402Axis:
    def __init__(self, master: Master, setup: AxisSetup) -> None:
        self.master = master
        self.setup = setup
        self.scaling: Scaling | None = None
        self.plan: PdoPlan = default_plan(setup.mode, setup.link_every)
        self.cyclic: CyclicExchange | None = None

    def configure(self) -> Scaling:
        """By SDO, in pre-operational: heartbeat, watchdogs, mode, PDO mapping; read scaling."""
        m, s = self.master, self.setup
        m.write(o.PRODUCER_HEARTBEAT, 0, s.heartbeat_ms)
        m.write(o.RPDO_TIMEOUT, 0, s.rpdo_timeout_syncs)
        m.write(o.SYNC_TIMEOUT, 0, s.sync_timeout_us)
        m.write(o.MODES_OF_OPERATION, 0, int(s.mode))
        if int(m.read(o.MODES_DISPLAY)) != int(s.mode):
            raise MasterError(f"drive did not take mode {s.mode}")
        self.scaling = Scaling.from_objects(
            int(m.read(o.ENCODER_RESOLUTION, 1)), int(m.read(o.ENCODER_RESOLUTION, 2)),
            int(m.read(o.GEAR_RATIO, 1)), int(m.read(o.GEAR_RATIO, 2)),
            int(m.read(o.MOTOR_RATED_TORQUE)))
        self.cyclic = m.configure_pdos(self.plan, s.period, s.bitrate, s.sync_overflow, s.max_load)
        return self.scaling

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
