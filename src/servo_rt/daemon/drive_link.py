"""One CiA 402 drive in cyclic synchronous torque (CST), as the daemon's loop sees it.

Set-up (NMT reset, boot-up, SDO configuration, PDO mapping, NMT start) happens before the servo
thread starts, with the ``canopen`` library; from then on the servo thread (csrc/servo.c) owns
the cyclic traffic: :meth:`DriveLink.exchange` gives it the drive's PDO layout, scaling and
guards as a :class:`~servo_rt.daemon.exchange.PdoExchange`. The drive applies the RPDO at
the SYNC, steps, and answers; the next cycle reads it: one period of delay. The non-cyclic
frames the servo thread receives come back through :meth:`DriveLink.dispatch`. Units are
converted in one place, :class:`servo_rt.cia402.units.Scaling` (mirrored in C by canio.c and
checked against it by the tests); the axis side (motor or link) comes from the
configuration.
"""
from __future__ import annotations

import logging
import time

import can

from servo_rt.canopen.master import CyclicExchange, Master
from servo_rt.cia402 import objects as o
from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis
from servo_rt.cia402.statemachine import (
    CONTROLWORD,
    Command,
)
from servo_rt.cia402.units import Scaling
from servo_rt.daemon.config import AxisSection, DaemonConfig
from servo_rt.daemon.exchange import LoopLimits, PdoExchange
from servo_rt.errors import InputError

log = logging.getLogger("servo_rt.daemon")

CW_SHUTDOWN = CONTROLWORD[Command.SHUTDOWN]     # -> ready to switch on: no torque


class DriveLink:
    """The CAN side of one axis: set-up by SDO, then SYNC -> TPDOs -> RPDO each tick."""

    def __init__(self, bus: can.BusABC, cfg: DaemonConfig, axis: AxisSection) -> None:
        if axis.mode != "cst":
            raise InputError(f"{cfg.source}: axes[{axis.name}].mode: servo-rt run drives "
                             f"'cst' axes (the drive closes its own loop in 'csp'; not wired yet)")
        self.cfg = cfg
        self.axis = axis
        period = cfg.loop.period_s
        bitrate = cfg.bus_of(axis).bitrate or 1_000_000
        self.master = Master(bus, axis.node_id, heartbeat_timeout=axis.heartbeat_timeout_s)
        self.setup = AxisSetup(mode=o.Mode.CST, period=period, bitrate=bitrate,
                               heartbeat_ms=max(1, int(axis.heartbeat_timeout_s * 1000 / 3)),
                               rpdo_timeout_syncs=max(3, int(0.01 / period)),
                               sync_timeout_us=int(axis.sync_timeout_s * 1e6)
                               or max(2000, int(20 * period * 1e6)))
        self.cia = Cia402Axis(self.master, self.setup)
        self.scaling: Scaling | None = None
        self.cx: CyclicExchange | None = None
        self._emcy: list[str] = []
        self.master.emcy.on_emcy = self._on_emcy
        self._bootups = 0            # boot-ups of the node seen up to the end of the set-up
        self.rebooted = False        # a boot-up came after the set-up: not configured now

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
        self._bootups = self._bootup_count()
        return scaling

    def _bootup_count(self) -> int:
        n = self.master.heartbeat.nodes.get(self.axis.node_id)
        return n.bootups if n is not None else 0

    def new_bootup(self) -> bool:
        """True once for a boot-up of the drive after its set-up (it was reset or rebooted:
        it lost its configuration and is pre-operational); :attr:`rebooted` stays set until
        :meth:`reconfigure`."""
        n = self._bootup_count()
        if n <= self._bootups:
            return False
        self._bootups = n
        self.rebooted = True
        return True

    def reconfigure(self) -> None:
        """Configure a rebooted drive again by SDO (the mainline thread dispatches the replies)
        and start it (NMT start): what :meth:`boot` does after the boot-up."""
        scaling = self.cia.configure()
        self._check_scaling(scaling)
        self.cia.start()
        self._bootups = self._bootup_count()
        self.rebooted = False

    def exchange(self, fd: int, udp: object = None) -> PdoExchange:
        """The drive's cyclic exchange for the servo thread (after :meth:`boot`): its PDO
        layout, scaling and the loop's guards."""
        assert self.scaling is not None and self.cx is not None
        cfg, ax = self.cfg, self.axis
        period = cfg.loop.period_s
        limits = LoopLimits(period_s=period, wait_s=cfg.loop.tpdo_wait * period,
                            feedback_timeout_ticks=cfg.loop.feedback_timeout_ticks,
                            saturation_ticks=ax.limits.saturation_ticks(period),
                            following_error_rad=ax.limits.following_error_rad)
        return PdoExchange(fd, ax.node_id, self.cia.plan, self.scaling, side=ax.side,
                           limits=limits, sync_overflow=self.setup.sync_overflow,
                           sync_index=self.cx.sync_index, udp=udp)  # type: ignore[arg-type]

    def dispatch(self, cob: int, data: bytes, stamp_ns: int) -> None:
        """A non-cyclic frame the servo thread received (SDO, EMCY, heartbeat, boot-up)."""
        self.master.dispatch(can.Message(timestamp=stamp_ns * 1e-9, arbitration_id=cob,
                                         is_extended_id=False, dlc=len(data), data=data))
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
