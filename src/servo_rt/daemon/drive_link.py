"""One CiA 402 drive in cyclic synchronous torque (CST), as the daemon's loop sees it.

Set-up (NMT reset, boot-up, SDO configuration, PDO mapping, NMT start) happens before the loop
starts, with the ``canopen`` library; from then on the loop thread owns the bus and each tick
is: :meth:`DriveLink.read` (the TPDOs that answered the previous SYNC, no waiting), then
:meth:`DriveLink.command` (RPDO1: controlword + target torque, then SYNC). The drive applies
the RPDO at that SYNC, steps, and answers; the next tick reads it: one period of delay.  Units are converted in one
place, :class:`servo_rt.cia402.units.Scaling`; the axis side (motor or link) comes from the
configuration.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import can

from servo_rt.canopen.master import CyclicExchange, Master
from servo_rt.cia402 import objects as o
from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis
from servo_rt.cia402.statemachine import SW, State, controlword_for, state_from_statusword
from servo_rt.cia402.units import Scaling
from servo_rt.daemon.config import AxisSection, DaemonConfig
from servo_rt.daemon.fastpath import FastLink, attach_fast_path
from servo_rt.errors import InputError

log = logging.getLogger("servo_rt.daemon")

CW_SHUTDOWN = 0x0006        # -> ready to switch on: no torque
CW_ENABLE = 0x000F          # switch on + enable operation
CW_QUICK_STOP = 0x0002
CW_FAULT_RESET = 0x0080


@dataclass
class Sample:
    """What one tick read from the drive (axis side units)."""

    fresh: bool = False         # position arrived in this cycle
    position: float = 0.0       # rad
    statusword: int = 0
    link_acc: float = float("nan")   # m/s^2, tip accelerometer (TPDO3, manufacturer object)
    link_q: float = float("nan")     # rad, link side


class DriveLink:
    """The CAN side of one axis: set-up by SDO, then SYNC -> TPDOs -> RPDO each tick."""

    def __init__(self, bus: can.BusABC, cfg: DaemonConfig, axis: AxisSection, *,
                 fast: bool | None = None) -> None:
        if axis.mode != "cst":
            raise InputError(f"{cfg.source}: axes[{axis.name}].mode: servo-rt run drives "
                             f"'cst' axes (the drive closes its own loop in 'csp'; not wired yet)")
        self.cfg = cfg
        self.axis = axis
        period = cfg.loop.period_s
        bitrate = cfg.bus.bitrate or 1_000_000
        self.master = Master(bus, axis.node_id, heartbeat_timeout=axis.heartbeat_timeout_s)
        self.setup = AxisSetup(mode=o.Mode.CST, period=period, bitrate=bitrate,
                               heartbeat_ms=max(1, int(axis.heartbeat_timeout_s * 1000 / 3)),
                               rpdo_timeout_syncs=max(3, int(0.01 / period)),
                               sync_timeout_us=int(axis.sync_timeout_s * 1e6)
                               or max(2000, int(20 * period * 1e6)))
        self.cia = Cia402Axis(self.master, self.setup)
        self.scaling: Scaling | None = None
        self.cx: CyclicExchange | None = None
        self.sample = Sample()
        self._emcy: list[str] = []
        self.master.emcy.on_emcy = self._on_emcy
        # C fast path (servo_rt.daemon.fastpath): None = auto (on for SocketCAN), set in boot()
        self._fast_wanted = fast
        self.fastio: FastLink | None = None

    # ---- set-up (before the loop) -----------------------------------------------------------
    def boot(self, timeout: float = 6.0) -> Scaling:
        m = self.master.open()
        m.reset_and_wait_bootup(timeout=timeout, retries=max(1, int(timeout / 1.0)))
        scaling = self.cia.configure()
        self._check_scaling(scaling)
        self.cia.start()
        time.sleep(0.02)
        self.cx = m.start_cyclic()
        self.scaling = scaling
        self._emcy.clear()  # what the drive said while booting is not a fault of the loop
        self.fastio = attach_fast_path(self, self._fast_wanted)  # C fast path (SocketCAN)
        return scaling

    @property
    def fast(self) -> bool:
        """True when the loop uses the C fast path (``self.fastio.cycle``) instead of
        :meth:`read` + :meth:`command`."""
        return self.fastio is not None

    def _check_scaling(self, s: Scaling) -> None:
        ax, src = self.axis, self.cfg.source
        if ax.encoder.side == "motor" and ax.encoder.counts_per_rev != s.counts_per_rev:
            raise InputError(f"{src}: axes[{ax.name}].encoder.counts_per_rev = "
                             f"{ax.encoder.counts_per_rev}, but the drive reports "
                             f"{s.counts_per_rev} counts/rev (0x608F)")
        if abs(ax.gear_ratio - s.gear_ratio) > 1e-9 * s.gear_ratio:
            raise InputError(f"{src}: axes[{ax.name}].gear_ratio = {ax.gear_ratio:g}, but the "
                             f"drive reports {s.gear_ratio:g} (0x6091)")
        if ax.rated_torque_nm and abs(ax.rated_torque_nm - s.rated_torque) > 1e-6:
            raise InputError(f"{src}: axes[{ax.name}].rated_torque_nm = {ax.rated_torque_nm:g} "
                             f"N*m, but the drive reports {s.rated_torque:g} N*m (0x6076)")

    # ---- unit conversion (the one place besides Scaling) ---------------------------------------
    def position_rad(self, counts: int) -> float:
        assert self.scaling is not None
        motor = self.scaling.counts_to_motor_rad(counts)
        return motor if self.axis.side == "motor" else motor / self.scaling.gear_ratio

    def torque_permille(self, tau_axis: float) -> int:
        assert self.scaling is not None
        if self.axis.side == "motor":
            return self.scaling.torque_to_permille(tau_axis)
        return self.scaling.link_torque_to_permille(tau_axis)

    # ---- per tick (loop thread) -----------------------------------------------------------------
    def read(self, deadline: float | None = None) -> Sample:
        """The TPDOs received since the last tick (the answer to the previous SYNC); if the
        position has not come yet, wait for it until ``deadline`` (time.monotonic s)."""
        cx = self.cx
        assert cx is not None
        got = cx.poll(deadline)
        fb = cx.feedback
        s = self.sample
        s.fresh = bool(got & 1)
        s.statusword = fb.statusword
        if s.fresh:
            s.position = self.position_rad(fb.position)
        s.link_acc = fb.link_acc
        s.link_q = fb.link_q
        return s

    def command(self, controlword: int, tau_axis: float) -> None:
        """RPDO1 (controlword, target torque), then the SYNC at which the drive applies it."""
        assert self.cx is not None
        self.cx.send_rpdo(1, controlword, self.torque_permille(tau_axis))
        self.cx.sync()

    def drive_state(self) -> State | None:
        return state_from_statusword(self.sample.statusword)

    def drive_fault(self) -> bool:
        return bool(self.sample.statusword & SW.FAULT)

    def _on_emcy(self, ev) -> None:
        if ev.emcy.error_code:  # 0x0000 is "error reset / no error"
            self._emcy.append(f"0x{ev.emcy.error_code:04X}")

    def new_emcy(self) -> list[str]:
        """EMCY error codes received since the last call (0x0000 'no error' left out)."""
        if not self._emcy:
            return []
        out, self._emcy = self._emcy, []
        return out

    def heartbeat_lost(self) -> bool:
        return self.axis.node_id in self.master.check_heartbeat()

    @staticmethod
    def controlword_towards(statusword: int, goal: State, previous: int) -> int:
        return controlword_for(state_from_statusword(statusword), goal, previous)

    def close(self) -> None:
        """After the loop: leave the drive without torque and stop it (NMT stop)."""
        try:
            if self.cx is not None:
                for _ in range(3):
                    self.cx.send_rpdo(1, CW_SHUTDOWN, 0)
                    self.cx.sync()
                    time.sleep(self.setup.period)
            from servo_rt.canopen import frames as f

            self.master.nmt(f.NmtCommand.ENTER_PRE_OPERATIONAL)
        except can.CanError as exc:
            log.warning("drive %d: could not switch off cleanly: %s", self.axis.node_id, exc)
        finally:
            self.master.close()
