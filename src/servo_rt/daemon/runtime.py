"""The servo daemon: the supervisor that starts, watches and stops the C servo thread.

Threads (docs/threads.md has the whole picture):

* **servo thread** (C, csrc/servo.c; SCHED_FIFO, pinned, memory locked, where permitted): the
  whole cycle of every axis, every period: wait for the deadline -> read the TPDOs -> queue
  -> feed-forward -> PID -> guards -> RPDOs -> SYNC -> status and telemetry. It never takes
  the GIL; faults are decided there, in the cycle they happen.
* **control thread** (:class:`~servo_rt.daemon.server.ControlServer`): requests, planning,
  segment pushes and commands (:class:`~servo_rt.daemon.motion.MotionControl`).
* **mainline thread** (:meth:`Daemon._mainline`, normal priority, every ~2 ms): the non-cyclic
  frames the servo thread received go to the CANopen master (SDO, EMCY, heartbeat); EMCY and
  heartbeat loss become FAULT commands; the status block becomes state-machine events (move
  done, stop done, the fault and its reason); telemetry goes to the ring and the recording.
* **main thread**: set-up, signals, the systemd watchdog, the controlled shutdown.
* **transport threads** (only for a python-can interface without a socket): bytes between the
  bus and the servo thread (:mod:`servo_rt.daemon.transport`).

:func:`run_daemon` is the one way to run it (``servo-rt run`` and ``servo-rt bench daemon``).
"""
from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.cia402.statemachine import State as DriveState
from servo_rt.cia402.statemachine import state_from_statusword
from servo_rt.core import Axis, lib
from servo_rt.daemon.config import DaemonConfig
from servo_rt.daemon.drive_link import DriveLink
from servo_rt.daemon.exchange import PdoExchange
from servo_rt.daemon.motion import Joint, MotionControl, MoveOptions, feedforward_of, joint_of
from servo_rt.daemon.protocol import Limits, Waypoint
from servo_rt.daemon.recorder import Recorder
from servo_rt.daemon.rt import CpuDmaLatency, keep_off_cpu
from servo_rt.daemon.sdnotify import LoopWatchdog, SdNotifier
from servo_rt.daemon.servo import ServoSettings, ServoThread, fault_name
from servo_rt.daemon.state import CommandRefused, FaultReason, State, StateMachine
from servo_rt.daemon.telemetry import TelemetryRing
from servo_rt.daemon.transport import BusEndpoint, bus_endpoint
from servo_rt.errors import InputError, ServoRtError

log = logging.getLogger("servo_rt.daemon")

STATUS = {0: "ok", 1: "hold", 2: "starved", 3: "waiting"}
MAINLINE_S = 0.002          # period of the mainline thread (s)
LINK_CHECK_S = 0.004        # EMCY and heartbeat checked this often (s)
EMCY_WAIT_S = 0.05          # a drive fault is reported with its EMCY, awaited this long (s)


@dataclass
class AxisLink:
    """One joint's drive: its link (boot, frames), its exchange for the servo thread."""

    joint: Joint
    link: DriveLink
    bus: str
    exchange: PdoExchange | None = None
    emcy_detail: str = ""
    reboot_detail: str = ""                      # a boot-up seen while operational
    fault_pending_since: float | None = None     # a drive fault waiting for its EMCY


class Daemon:
    """A robot of one or more joints on one or more CAN buses, through the C servo thread;
    the control server's Controller."""

    def __init__(self, cfg: DaemonConfig, bus: Any, *, record: str | None = None,
                 record_timing: int = 0, fast: bool | None = None) -> None:
        """``bus``: the python-can bus (one bus), or bus name -> bus (``[[buses]]``)."""
        self.cfg = cfg
        self.buses: dict[str, Any] = dict(bus) if isinstance(bus, Mapping) else \
            {cfg.bus.name: bus}
        missing = [b.name for b in cfg.buses if b.name not in self.buses]
        if missing:
            raise InputError(f"{cfg.source}: buses: no python-can bus given for "
                             f"{', '.join(missing)}")
        self.record_timing = record_timing  # per-tick SYNC-out samples kept (bench daemon)
        self.period = cfg.loop.period_s
        self.joints = [joint_of(ax, self.period) for ax in cfg.axes]
        self.links = [AxisLink(j, DriveLink(self.buses[cfg.bus_of(j.cfg).name], cfg, j.cfg),
                               cfg.bus_of(j.cfg).name) for j in self.joints]
        self._route = {(al.bus, al.joint.cfg.node_id): al.link for al in self.links}
        self.sm = StateMachine()
        self.lock = threading.RLock()          # state-machine transitions: commands and events
        self.motion = MotionControl(cfg, self.joints, self.sm, self.lock)
        self._fast = fast
        ring_n = max(1, int(cfg.telemetry.ring_s / self.period))
        self.ring = TelemetryRing(ring_n)
        path = record if record is not None else cfg.telemetry.file
        # the servo thread's axis indices follow the configuration's order (add_axis)
        self.recorder = Recorder(Path(path), cfg.telemetry.decimation,
                                 [j.name for j in self.joints]) if path else None
        self.servo: ServoThread | None = None
        self.endpoints: dict[str, BusEndpoint] = {}
        self._bus_index: dict[str, int] = {}
        self.counters: dict[str, int] = {"samples_lost": 0, "frames_lost": 0}
        self._mainline_thread: threading.Thread | None = None
        self._stop_mainline = threading.Event()
        self._dma: CpuDmaLatency | None = None
        self._shutdown = threading.Event()
        self.warnings: list[str] = []

    # the first joint, for the callers of a one-axis daemon
    @property
    def axis(self) -> Axis:
        return self.joints[0].axis

    @property
    def link(self) -> DriveLink:
        return self.links[0].link

    @property
    def ax_cfg(self) -> Any:
        return self.cfg.axes[0]

    @property
    def endpoint(self) -> BusEndpoint | None:
        return self.endpoints.get(self.cfg.bus.name)

    # ================================================================ Controller
    def limits(self) -> Mapping[str, Limits]:
        return self.motion.limits()

    def enable(self, axis: str | None, timeout: float = 2.0) -> dict[str, Any]:
        return self.motion.enable(axis, timeout)

    def disable(self, axis: str | None) -> dict[str, Any]:
        return self.motion.disable(axis)

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None,
             joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        return self.motion.move(axis, waypoints, options, joints)

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None,
               joints: Mapping[str, Sequence[Waypoint]] | None = None) -> dict[str, Any]:
        return self.motion.append(axis, waypoints, options, joints)

    def stop(self, axis: str | None) -> dict[str, Any]:
        return self.motion.stop(axis)

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        return self.motion.quick_stop(axis)

    def fault_reset(self, axis: str | None) -> dict[str, Any]:
        for al in self.links:
            if al.link.rebooted and self.sm.state is State.FAULT:
                self._reconfigure(al)
        reply = self.motion.fault_reset(axis)
        for al in self.links:
            al.emcy_detail = al.reboot_detail = ""
            al.fault_pending_since = None
        return reply

    def _reconfigure(self, al: AxisLink) -> None:
        """A drive that rebooted gets no torque before it is configured again."""
        from canopen.sdo.exceptions import SdoError

        from servo_rt.canopen.master import MasterError

        node = al.joint.cfg.node_id
        try:
            al.link.reconfigure()
        except (MasterError, SdoError, InputError, TimeoutError, OSError) as exc:
            raise CommandRefused(f"fault-reset: drive {node} ({al.joint.name}) rebooted and "
                                 f"could not be configured again: {exc}") from None
        log.info("drive %d (%s) rebooted: configured again", node, al.joint.name)

    def telemetry(self) -> TelemetryRing | None:
        return self.ring

    def status(self) -> dict[str, Any]:
        snap = self.sm.snapshot.as_dict()
        servo = self.servo
        if servo is None:
            return {**snap, "t": 0.0, "axes": {}, "loop": {}, "counters": dict(self.counters)}
        st = servo.status()
        axes: dict[str, Any] = {}
        stale = missing = 0
        for al in self.links:
            j = al.joint
            a = st.ax[j.index]
            stale += int(a.stale_ticks)
            missing += int(a.missing) if a.fault else 0
            axes[j.name] = {
                "position": float(a.meas), "reference": float(a.ref.q),
                "velocity_ref": float(a.ref.v), "following_error": float(a.error),
                "torque": float(a.tau), "torque_ff": float(a.tau_ff),
                "queue_depth": int(a.depth), "starved": int(a.tick_status) == lib.SRT_STARVED,
                "feedforward": bool(a.ff_enabled), "side": j.cfg.side, "bus": al.bus,
                "node_id": j.cfg.node_id, "stale_ticks": int(a.stale_ticks),
                "drive": {"state": str(state_from_statusword(a.statusword)),
                          "statusword": int(a.statusword), "enabled": bool(a.engaged)},
                "fault": fault_name(int(a.fault)) if a.fault else None,
                "units": {"position": "rad", "torque": "N*m"}}
        first = st.ax[self.joints[0].index]
        loop = servo.snapshot()
        loop["exchange"] = "; ".join(f"{name}: {ep.how}" if len(self.endpoints) > 1 else ep.how
                                     for name, ep in self.endpoints.items())
        buses = {}
        for name, b in self._bus_index.items():
            cb = servo.cdata.bus[b]
            buses[name] = {"frames_in": int(cb.frames_in), "frames_out": int(cb.frames_out),
                           "dropped": int(cb.dropped), "own": int(cb.own),
                           "send_errors": int(cb.send_errors)}
        cs = self.links[0].exchange.stats if self.links[0].exchange is not None else None
        return {**snap,
                "t": float(st.t),
                "drive": {"state": str(state_from_statusword(first.statusword)),
                          "statusword": int(first.statusword), "enabled": bool(first.engaged)},
                "axes": axes,
                "loop": loop,
                "counters": {**self.counters, **self.motion.counters,
                             "feedback_missing": stale + missing, "stale_ticks": stale,
                             "commands": int(st.cmds)},
                "bus": {"cycles": int(cs.cycles), "complete": int(cs.complete),
                        "incomplete": int(cs.incomplete), "tpdos": int(cs.tpdos),
                        "other_frames": int(st.frames_rx), "dropped": int(cs.dropped),
                        "send_errors": int(st.send_errors)} if cs is not None else {},
                "buses": buses}

    # ================================================================ the mainline thread
    def _mainline(self) -> None:
        servo = self.servo
        assert servo is not None
        next_link = 0.0
        watching = False
        while not self._stop_mainline.wait(MAINLINE_S):
            if not watching:
                if not servo.running:
                    continue          # it locks the memory first; nobody reads the buses
                # the drives' heartbeats reach the masters again from the servo thread's
                # first cycle on: their timeouts count from now, not from the boot
                now = time.monotonic()
                for al in self.links:
                    al.link.master.heartbeat.restart(now)
                watching = True
            try:
                self._dispatch_frames(servo)
                now = time.monotonic()
                if now >= next_link:
                    next_link = now + LINK_CHECK_S
                    self._link_faults()
                self._telemetry(servo.samples())
                self._events(servo.status())
            except Exception:                 # keep watching: the servo thread runs on
                log.exception("mainline thread")

    def _dispatch_frames(self, servo: ServoThread) -> None:
        """The non-cyclic frames the servo thread received, to the link of their bus and
        node (SDO replies, EMCY, heartbeat, boot-up)."""
        names = {b: name for name, b in self._bus_index.items()}
        for b, cob, data, stamp in servo.frames():
            link = self._route.get((names.get(b, ""), cob & 0x7F))
            if link is not None:
                link.dispatch(cob, data, stamp)

    def _link_faults(self) -> None:
        """EMCY and heartbeat loss: FAULT commands to the servo thread (it zeroes the torque
        of the whole fault group in the next cycle)."""
        assert self.servo is not None
        for al in self.links:
            node = al.joint.cfg.node_id
            codes = al.link.new_emcy()
            if codes:
                # each code once, with its count: a storm of EMCYs is one line
                said = ", ".join(c if codes.count(c) == 1 else f"{c} (x{codes.count(c)})"
                                 for c in dict.fromkeys(codes))
                al.emcy_detail = f"EMCY {said} from node {node}"
                al.fault_pending_since = None
                if self.sm.state is not State.FAULT:
                    self.servo.post("fault", al.joint.index, lib.SRT_FAULT_EMCY)
            if al.link.new_bootup():
                al.reboot_detail = f"boot-up from node {node} while operational (the drive " \
                                   f"rebooted: not configured)"
                if self.sm.state is not State.FAULT:
                    self.servo.post("fault", al.joint.index, lib.SRT_FAULT_EXTERNAL)
            if self.sm.state is not State.FAULT and al.link.heartbeat_lost():
                self.servo.post("fault", al.joint.index, lib.SRT_FAULT_HEARTBEAT)

    def _telemetry(self, s: np.ndarray) -> None:
        if not len(s):
            return
        k = s["index"]
        t = k * self.period
        status = s["tick_status"]
        first = s["axis"] == self.joints[0].index      # the subscribe ring: joint 1
        for i in np.flatnonzero(first):
            self.ring.push(int(k[i]), float(t[i]), float(s["ref_q"][i]), float(s["meas"][i]),
                           float(s["error"][i]), float(s["tau"][i]), int(status[i]))
        if self.recorder is not None:
            self.recorder.push_samples(s, t, self.sm.state)

    def _events(self, st: Any) -> None:
        """The status block as state-machine events (a copy taken after the last command the
        control thread posted, and after its last push)."""
        m = self.motion
        with self.lock:
            # under the lock: a command posted after ``st`` was copied (a fault-reset) has
            # raised min_gen, and ``st`` is then stale
            if int(st.cmd_gen) < m.min_gen:
                return
            state = self.sm.state
            faulted = [al for al in self.links if st.ax[al.joint.index].fault]
            if faulted and state is not State.FAULT:
                origin = self._origin(st, faulted[0])
                if self._wait_for_emcy(st, origin):
                    return
                reason, detail = self._fault_of(st, origin)
                a = st.ax[origin.joint.index]
                log.error("FAULT %s: %s (cycle %d)", reason.value, detail, int(a.fault_tick))
                self.sm.fault(reason, detail)
                m._forget_plans()
                return
            modes = [int(st.ax[j.index].mode) for j in self.joints]
            if state is State.MOVING and int(st.cycles) > m.push_cycles and all(
                    mode == lib.SRT_AX_RUN and st.ax[j.index].engaged and
                    int(st.ax[j.index].tick_status) == lib.SRT_HOLD and st.ax[j.index].depth == 0
                    for mode, j in zip(modes, self.joints)):
                self.sm.motion_done()
            elif state is State.STOPPING:
                quick = self.sm.snapshot.quick
                want = lib.SRT_AX_OFF if quick else lib.SRT_AX_RUN
                if all(mode == want for mode in modes):
                    self.sm.stopped()

    def _origin(self, st: Any, al: AxisLink) -> AxisLink:
        """The joint whose fault latched ``al`` (itself, unless it was stopped by its group)."""
        a = st.ax[al.joint.index]
        if int(a.fault) == lib.SRT_FAULT_GROUP:
            for other in self.links:
                if other.joint.index == int(a.fault_axis):
                    return other
        return al

    def _wait_for_emcy(self, st: Any, al: AxisLink) -> bool:
        """A drive fault is reported with the drive's EMCY, which says why (it comes with the
        fault bit or a few ms later; an EMCY the servo thread latched on reaches this thread
        through the frame ring): True while it is awaited (at most EMCY_WAIT_S). The torque
        is already zero: the servo thread latched the fault in its cycle."""
        if fault_name(int(st.ax[al.joint.index].fault)) not in ("drive-fault", "emcy") \
                or al.emcy_detail:
            return False
        now = time.monotonic()
        if al.fault_pending_since is None:
            al.fault_pending_since = now
        if now - al.fault_pending_since < EMCY_WAIT_S:
            self._link_faults()
            return not al.emcy_detail
        return False

    def _fault_of(self, st: Any, al: AxisLink) -> tuple[FaultReason, str]:
        j = al.joint
        a = st.ax[j.index]
        code = int(a.fault)
        name = fault_name(code)
        lim = j.cfg.limits
        value = float(a.fault_value)         # latched in the cycle of the fault
        if code == lib.SRT_FAULT_EXTERNAL and al.reboot_detail:
            name, detail = "drive-rebooted", al.reboot_detail
        elif name == "feedback-lost":
            detail = f"no TPDO for {int(value)} ticks"
        elif name == "following-error":
            detail = f"|{value:.6g}| rad > {lim.following_error_rad:g} rad"
        elif name == "torque-saturated":
            detail = (f"torque saturated at {lim.torque_nm:g} N*m for "
                      f"{lim.saturation_ticks(self.period) * self.period:g} s")
        elif name == "drive-fault":
            why = f"; {al.emcy_detail}" if al.emcy_detail else ""   # the drive says why
            detail = f"drive statusword 0x{int(value):04X} (fault bit){why}"
        elif name == "emcy":
            detail = al.emcy_detail or "EMCY"
        elif name == "heartbeat-lost":
            detail = (f"no heartbeat from node {j.cfg.node_id} within "
                      f"{j.cfg.heartbeat_timeout_s:g} s")
        elif name == "overrun":
            detail = f"{int(value)} overruns in a row"
        else:
            detail = f"servo thread: {name} (code {code}, guard {int(a.guard)})"
            name = "internal"
        if len(self.joints) > 1:
            detail = f"joint {j.name}: {detail}"
        return FaultReason(name), detail

    # ================================================================ life cycle (main thread)
    def start(self, *, boot_timeout: float = 6.0,
              before_loop: Callable[[], None] | None = None) -> None:
        """Boot the drives, then start the servo thread. ``before_loop`` runs in between:
        start there every Python thread the daemon needs (the control server), before the
        servo thread locks the process' memory (mlockall: a thread started after it
        populates its whole stack first)."""
        lp = self.cfg.loop
        self._dma = CpuDmaLatency(0) if lp.rt_priority else None
        from canopen.sdo.exceptions import SdoError

        from servo_rt.canopen.master import MasterError

        for al in self.links:                 # one after the other: one receiver per bus
            try:
                scaling = al.link.boot(boot_timeout)
            except (MasterError, TimeoutError, SdoError) as exc:
                for other in self.links:        # their receive threads: the buses close next
                    other.link.master.close()
                b = self.cfg.bus_of(al.joint.cfg)
                raise InputError(f"drive {al.joint.cfg.node_id} ({al.joint.name}) on "
                                 f"{b.interface}:{b.channel}: {exc}") from None
            log.info("drive %d (%s) booted in %s (%s): %d counts/rev, gear %g, rated torque "
                     "%g N*m", al.joint.cfg.node_id, al.joint.name, al.joint.cfg.mode,
                     al.link.drive.desc.name, scaling.counts_per_rev, scaling.gear_ratio,
                     scaling.rated_torque)
        servo = self.servo = ServoThread(ServoSettings(
            period_s=lp.period_s, overrun=lp.overrun, rt_priority=lp.rt_priority, cpu=lp.cpu,
            mlockall=lp.mlockall, overrun_fault_after=lp.overrun_fault_after,
            tpdo_wait_s=lp.tpdo_wait * lp.period_s, compute_ahead=lp.compute_ahead,
            wake_early_s=lp.wake_early_us * 1e-6, record=self.record_timing))
        for b in self.cfg.buses:
            ep = self.endpoints[b.name] = bus_endpoint(self.buses[b.name], lp.exchange,
                                                       self.cfg.source, self._fast)
            first = next((al for al in self.links if al.bus == b.name), None)
            udp = (ep.udp.family, ep.udp.address_bytes(), ep.udp.port) if ep.udp else None
            sync = first.link if first is not None else None
            self._bus_index[b.name] = servo.add_bus(
                ep.fd, sync_overflow=sync.setup.sync_overflow if sync else 0,
                sync_index=sync.cx.sync_index if sync and sync.cx else 0, udp=udp)
        for al in self.links:
            ep = self.endpoints[al.bus]
            al.exchange = al.link.exchange(ep.fd, ep.udp)
            lim = al.joint.cfg.limits
            al.joint.index = servo.add_axis(
                al.exchange.io, al.joint.axis.cdata, self._bus_index[al.bus],
                group=al.joint.cfg.fault_group, stop_acc=lim.acceleration_rad_s2,
                stop_jerk=lim.jerk_rad_s3, q_min=lim.position_min_rad,
                q_max=lim.position_max_rad)
        self.motion.servo = servo
        if before_loop is not None:
            before_loop()
        if lp.cpu >= 0:
            # the servo thread gets lp.cpu to itself: this thread and those it starts from now
            # on keep off it
            w = keep_off_cpu(lp.cpu)
            if w:
                log.warning("real-time set-up: %s", w)
        if lp.switch_interval_s > 0:
            # bounds how long the mainline thread (EMCY -> FAULT) waits behind the control
            # thread for the GIL; the servo thread itself never takes it
            sys.setswitchinterval(lp.switch_interval_s)
        for ep in self.endpoints.values():
            if ep.transport is not None:
                ep.transport.start()
        self._mainline_thread = threading.Thread(target=self._mainline, name="servo-rt-mainline",
                                                 daemon=True)
        self._mainline_thread.start()
        servo.start()
        # it locks the memory first (mlockall: 0.1-0.4 s here, seconds in an emulated VM)
        end = time.monotonic() + 60.0
        while not servo.running and not servo.ended and time.monotonic() < end:
            time.sleep(0.001)
        if not servo.running:
            errno_ = int(servo.cdata.thread_errno)
            why = f"errno {errno_}" if errno_ else ("not running after 60 s (locking the "
                                                    "memory on a slow machine? [loop] "
                                                    "mlockall = false)")
            raise ServoRtError(f"the servo thread did not start: {why}")
        self.warnings = servo.warnings()
        for w in self.warnings:
            log.warning("real-time set-up: %s", w)
        for name, ep in self.endpoints.items():
            log.info("servo thread on: %s, %s, %g Hz", ep.how,
                     ", ".join(f"node {al.joint.cfg.node_id} ({al.joint.name})"
                               for al in self.links if al.bus == name), 1 / lp.period_s)

    @property
    def ticks(self) -> int:
        return int(self.servo.status().cycles) if self.servo is not None else 0

    def request_shutdown(self, *_: object) -> None:
        self._shutdown.set()

    def wait(self, notifier: SdNotifier | None = None) -> None:
        """Block until SIGTERM/SIGINT (or request_shutdown), petting the watchdog."""
        wd = LoopWatchdog(notifier, lambda: self.ticks) \
            if notifier is not None and notifier.enabled else None
        while not self._shutdown.wait(0.1):
            if wd is not None:
                wd.check()
            if self.servo is not None and self.servo.ended:
                log.error("the servo thread ended (errno %d)", int(self.servo.cdata.thread_errno))
                break

    def _axes_now(self) -> list[Any]:
        assert self.servo is not None
        st = self.servo.status()
        return [st.ax[j.index] for j in self.joints]

    def shutdown(self, timeout: float = 10.0) -> None:
        """Controlled stop: a smooth stop if moving, then the drives disabled, then flush."""
        servo = self.servo
        if servo is not None and servo.running:
            if self.sm.state is State.MOVING:
                log.info("shutdown: stopping the move")
                self.stop(None)
            deadline = time.monotonic() + timeout
            while self.sm.state in (State.MOVING, State.STOPPING) and time.monotonic() < deadline:
                time.sleep(0.005)
            # let the arm settle on the held reference before the torque goes off
            settle_end = time.monotonic() + 1.0
            q_prev = [float(a.meas) for a in self._axes_now()]
            while self.sm.state is State.ENABLED and time.monotonic() < settle_end:
                time.sleep(0.01)
                now = self._axes_now()
                q = [float(a.meas) for a in now]
                moved = max(abs(x - y) for x, y in zip(q, q_prev))
                q_prev = q
                if moved < 1e-3 and max(abs(float(a.error)) for a in now) < 1e-3:
                    break
            if self.sm.state is not State.FAULT:
                self.disable(None)
            t_end = time.monotonic() + 0.2
            while any(state_from_statusword(a.statusword) is DriveState.OPERATION_ENABLED
                      for a in self._axes_now()) and time.monotonic() < t_end:
                time.sleep(0.005)
        if servo is not None:
            servo.stop()
        self._stop_mainline.set()
        if self._mainline_thread is not None:
            self._mainline_thread.join(2.0)
        if servo is not None:
            self._dispatch_frames(servo)
            self._telemetry(servo.samples())
            st = servo.status()
            self.counters["samples_lost"] = int(st.tel_lost)
            self.counters["frames_lost"] = int(st.frames_lost)
            for al in self.links:
                if al.link.cx is not None and al.bus in self._bus_index:
                    al.link.cx.sync_index = int(servo.cdata.bus[self._bus_index[al.bus]]
                                                .sync_index)
        for ep in self.endpoints.values():
            ep.close()
        for al in self.links:
            al.link.close()
        if self._dma is not None:
            self._dma.close()
        if self.recorder is not None:
            path = self.recorder.save()
            ticks = int(servo.cdata.loop.ticks) if servo is not None else 0
            # the soak (servo_rt.soak) checks rows == ticks: every tick accounted for
            log.info("telemetry written to %s: %d rows, %d loop ticks", path,
                     self.recorder.rows, ticks)


def install_signal_handlers(daemon: Daemon) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, daemon.request_shutdown)


def run_daemon(cfg: DaemonConfig, *, record: str | None = None, boot_timeout: float = 6.0,
               notifier: SdNotifier | None = None, record_timing: int = 0,
               fast: bool | None = None, allow_network: bool = True,
               started: Callable[[Daemon, Any], None] | None = None,
               stopping: Callable[[Daemon], None] | None = None) -> Daemon:
    """The daemon from a checked configuration until SIGTERM/SIGINT: the bus, the drive's
    boot, the control server, the servo thread, the controlled shutdown. ``started(daemon,
    server)`` runs once it is ready, ``stopping(daemon)`` before the shutdown (benchmarks);
    returns the stopped daemon (its status, counters and samples stay readable)."""
    from dataclasses import replace

    from servo_rt.bus import open_bus
    from servo_rt.daemon.server import ControlServer

    buses: dict[str, Any] = {}
    try:
        for b in cfg.buses:
            bcfg = b if allow_network else replace(b, allow_network=False)
            buses[b.name] = open_bus(bcfg.bus_config())
    except BaseException:
        for bus in buses.values():
            bus.shutdown()
        raise
    daemon = Daemon(cfg, buses, record=record, record_timing=record_timing, fast=fast)
    install_signal_handlers(daemon)
    server = ControlServer(daemon, cfg.control.socket, mode=cfg.control.mode,
                           group=cfg.control.group, max_line_bytes=cfg.control.max_line_bytes,
                           max_clients=cfg.control.max_clients,
                           allow_users=cfg.control.allow_users,
                           allow_groups=cfg.control.allow_groups)
    try:
        # the control thread starts before the servo thread locks the memory
        daemon.start(boot_timeout=boot_timeout, before_loop=server.start)
        if notifier is not None:
            notifier.ready(f"servo thread at {1 / cfg.loop.period_s:g} Hz, socket "
                           f"{cfg.control.socket}")
        log.info("ready: %s, control socket %s", cfg.source, cfg.control.socket)
        print(f"servo-rt: ready (control socket {cfg.control.socket})", flush=True)
        if started is not None:
            started(daemon, server)
        try:
            daemon.wait(notifier)
        finally:
            if notifier is not None:
                notifier.stopping("stopping")
            if stopping is not None:
                stopping(daemon)
            log.info("shutting down: %s", daemon.sm.state.value)
            daemon.shutdown()
    finally:
        server.stop()          # safe if it never started
        for bus in buses.values():
            bus.shutdown()
    st = daemon.sm.snapshot
    log.info("stopped in state %s%s", st.state.value,
             f" ({st.reason.value}: {st.detail})" if st.reason else "")
    return daemon


__all__ = [
    "STATUS",
    "Daemon",
    "MoveOptions",
    "feedforward_of",
    "install_signal_handlers",
    "run_daemon",
]
