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
import math
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.cia402.statemachine import State as DriveState
from servo_rt.cia402.statemachine import state_from_statusword
from servo_rt.core import Axis, lib
from servo_rt.daemon.config import DaemonConfig
from servo_rt.daemon.drive_link import DriveLink
from servo_rt.daemon.exchange import PdoExchange
from servo_rt.daemon.motion import MotionControl, MoveOptions, feedforward_of
from servo_rt.daemon.protocol import Limits, Waypoint
from servo_rt.daemon.recorder import Recorder
from servo_rt.daemon.rt import CpuDmaLatency, keep_off_cpu
from servo_rt.daemon.sdnotify import LoopWatchdog, SdNotifier
from servo_rt.daemon.servo import ServoSettings, ServoThread, fault_name
from servo_rt.daemon.state import FaultReason, State, StateMachine
from servo_rt.daemon.telemetry import TelemetryRing
from servo_rt.daemon.transport import BusEndpoint, bus_endpoint
from servo_rt.errors import InputError

log = logging.getLogger("servo_rt.daemon")

STATUS = {0: "ok", 1: "hold", 2: "starved", 3: "waiting"}
MAINLINE_S = 0.002          # period of the mainline thread (s)
LINK_CHECK_S = 0.004        # EMCY and heartbeat checked this often (s)
EMCY_WAIT_S = 0.05          # a drive fault is reported with its EMCY, awaited this long (s)


class Daemon:
    """One axis over CAN through the C servo thread; the control server's Controller."""

    def __init__(self, cfg: DaemonConfig, bus: Any, *, record: str | None = None,
                 record_timing: int = 0, fast: bool | None = None) -> None:
        if len(cfg.axes) != 1:
            raise InputError(f"{cfg.source}: axes: servo-rt run drives one axis per process "
                             f"(found {len(cfg.axes)}); run one daemon per axis")
        self.cfg = cfg
        self.bus = bus
        self.record_timing = record_timing  # per-tick SYNC-out samples kept (bench daemon)
        self.ax_cfg = ax = cfg.axes[0]
        self.period = cfg.loop.period_s
        ff = feedforward_of(ax)
        self.axis = Axis(ax.pid_params(self.period), ff,
                         ff_enabled=bool(ax.feedforward.enabled and ff is not None),
                         ref_mode="motor" if ax.feedforward.reference == "motor" else "load")
        self.link = DriveLink(bus, cfg, ax)
        self.sm = StateMachine()
        self.lock = threading.RLock()          # state-machine transitions: commands and events
        self.motion = MotionControl(cfg, ax, self.axis, self.sm, self.lock)
        self._fast = fast
        ring_n = max(1, int(cfg.telemetry.ring_s / self.period))
        self.ring = TelemetryRing(ring_n)
        path = record if record is not None else cfg.telemetry.file
        self.recorder = Recorder(Path(path), cfg.telemetry.decimation) if path else None
        self.servo: ServoThread | None = None
        self.endpoint: BusEndpoint | None = None
        self.exchange: PdoExchange | None = None
        self._status: Any = None               # the last status copy (mainline thread)
        self._emcy_detail = ""
        self._hb_from = math.inf                 # heartbeat checked from then on (monotonic s)
        self._fault_pending_since: float | None = None   # a drive fault waiting for its EMCY
        self.counters: dict[str, int] = {"samples_lost": 0, "frames_lost": 0}
        self._mainline_thread: threading.Thread | None = None
        self._stop_mainline = threading.Event()
        self._dma: CpuDmaLatency | None = None
        self._shutdown = threading.Event()
        self.warnings: list[str] = []

    # ================================================================ Controller
    def limits(self) -> Mapping[str, Limits]:
        return self.motion.limits()

    def enable(self, axis: str | None, timeout: float = 2.0) -> dict[str, Any]:
        return self.motion.enable(axis, timeout)

    def disable(self, axis: str | None) -> dict[str, Any]:
        return self.motion.disable(axis)

    def move(self, axis: str | None, waypoints: Sequence[Waypoint],
             options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        return self.motion.move(axis, waypoints, options)

    def append(self, axis: str | None, waypoints: Sequence[Waypoint],
               options: Mapping[str, Any] | None = None) -> dict[str, Any]:
        return self.motion.append(axis, waypoints, options)

    def stop(self, axis: str | None) -> dict[str, Any]:
        return self.motion.stop(axis)

    def quick_stop(self, axis: str | None) -> dict[str, Any]:
        return self.motion.quick_stop(axis)

    def fault_reset(self, axis: str | None) -> dict[str, Any]:
        reply = self.motion.fault_reset(axis)
        self._emcy_detail = ""
        self._fault_pending_since = None
        return reply

    def telemetry(self) -> TelemetryRing | None:
        return self.ring

    def status(self) -> dict[str, Any]:
        snap = self.sm.snapshot.as_dict()
        servo = self.servo
        if servo is None:
            return {**snap, "t": 0.0, "axes": {}, "loop": {}, "counters": dict(self.counters)}
        st = servo.status()
        a = st.ax[0]
        drive = state_from_statusword(a.statusword)
        loop = servo.snapshot()
        loop["exchange"] = self.endpoint.how if self.endpoint is not None else ""
        cs = self.exchange.stats if self.exchange is not None else None
        return {**snap,
                "t": float(st.t),
                "drive": {"state": str(drive), "statusword": int(a.statusword),
                          "enabled": bool(a.engaged)},
                "axes": {self.ax_cfg.name: {
                    "position": float(a.meas), "reference": float(a.ref.q),
                    "velocity_ref": float(a.ref.v), "following_error": float(a.error),
                    "torque": float(a.tau), "torque_ff": float(a.tau_ff),
                    "queue_depth": int(a.depth), "starved": int(a.tick_status) == lib.SRT_STARVED,
                    "feedforward": bool(a.ff_enabled), "side": self.ax_cfg.side,
                    "stale_ticks": int(a.stale_ticks),
                    "units": {"position": "rad", "torque": "N*m"}}},
                "loop": loop,
                "counters": {**self.counters, **self.motion.counters,
                             "feedback_missing": int(a.stale_ticks) + (int(a.missing) if
                                                                       a.fault else 0),
                             "stale_ticks": int(a.stale_ticks),
                             "commands": int(st.cmds)},
                "bus": {"cycles": int(cs.cycles), "complete": int(cs.complete),
                        "incomplete": int(cs.incomplete), "tpdos": int(cs.tpdos),
                        "other_frames": int(st.frames_rx), "dropped": int(cs.dropped),
                        "send_errors": int(st.send_errors)} if cs is not None else {}}

    # ================================================================ the mainline thread
    def _mainline(self) -> None:
        servo = self.servo
        assert servo is not None
        next_link = 0.0
        while not self._stop_mainline.wait(MAINLINE_S):
            try:
                for _, cob, data, stamp in servo.frames():
                    self.link.dispatch(cob, data, stamp)
                now = time.monotonic()
                if now >= next_link:
                    next_link = now + LINK_CHECK_S
                    self._link_faults()
                self._telemetry(servo.samples())
                self._events(servo.status())
            except Exception:                 # keep watching: the servo thread runs on
                log.exception("mainline thread")

    def _link_faults(self) -> None:
        """EMCY and heartbeat loss: FAULT commands to the servo thread (it zeroes the torque
        of the whole fault group in the next cycle)."""
        assert self.servo is not None
        codes = self.link.new_emcy()
        if codes:
            self._emcy_detail = f"EMCY {', '.join(codes)} from node {self.ax_cfg.node_id}"
            self._fault_pending_since = None
            if self.sm.state is not State.FAULT:
                self.servo.post("fault", 0, lib.SRT_FAULT_EMCY)
        if self.sm.state is not State.FAULT and time.monotonic() >= self._hb_from and \
                self.link.heartbeat_lost():
            self.servo.post("fault", 0, lib.SRT_FAULT_HEARTBEAT)

    def _telemetry(self, s: np.ndarray) -> None:
        if not len(s):
            return
        k = s["index"]
        t = k * self.period
        status = s["tick_status"]
        for i in range(len(s)):
            self.ring.push(int(k[i]), float(t[i]), float(s["ref_q"][i]), float(s["meas"][i]),
                           float(s["error"][i]), float(s["tau"][i]), int(status[i]))
        if self.recorder is not None:
            self.recorder.push_samples(s, t, self.sm.state)

    def _events(self, st: Any) -> None:
        """The status block as state-machine events (a copy taken after the last command the
        control thread posted, and after its last push)."""
        self._status = st
        a = st.ax[0]
        m = self.motion
        link = self.link
        link.sample.statusword = int(a.statusword)
        link.sample.fresh = bool(a.fresh)
        link.sample.position = float(a.meas)
        if int(st.cmd_gen) < m.min_gen:
            return
        with self.lock:
            state = self.sm.state
            if a.fault and state is not State.FAULT:
                if self._wait_for_emcy(st):
                    return
                reason, detail = self._fault_of(st, 0)
                log.error("FAULT %s: %s (cycle %d)", reason.value, detail, int(a.fault_tick))
                self.sm.fault(reason, detail)
                m._planner = None
                m._plan_end = None
                return
            mode = int(a.mode)
            if state is State.MOVING and mode == lib.SRT_AX_RUN and a.engaged and \
                    int(a.tick_status) == lib.SRT_HOLD and a.depth == 0 and \
                    int(st.cycles) > m.push_cycles:
                self.sm.motion_done()
            elif state is State.STOPPING:
                quick = self.sm.snapshot.quick
                if (not quick and mode == lib.SRT_AX_RUN) or (quick and mode == lib.SRT_AX_OFF):
                    self.sm.stopped()

    def _wait_for_emcy(self, st: Any) -> bool:
        """A drive fault is reported with the drive's EMCY, which says why (it comes with the
        fault bit or a few ms later): True while it is awaited (at most EMCY_WAIT_S). The
        torque is already zero: the servo thread latched the fault in its cycle."""
        a = st.ax[0]
        origin = st.ax[int(a.fault_axis)] if int(a.fault) == lib.SRT_FAULT_GROUP and \
            0 <= int(a.fault_axis) < int(st.n_axes) else a
        if fault_name(int(origin.fault)) != "drive-fault" or self._emcy_detail:
            return False
        now = time.monotonic()
        if self._fault_pending_since is None:
            self._fault_pending_since = now
        if now - self._fault_pending_since < EMCY_WAIT_S:
            self._link_faults()
            return not self._emcy_detail
        return False

    def _fault_of(self, st: Any, i: int) -> tuple[FaultReason, str]:
        a = st.ax[i]
        code = int(a.fault)
        if code == lib.SRT_FAULT_GROUP and 0 <= int(a.fault_axis) < int(st.n_axes):
            reason, detail = self._fault_of(st, int(a.fault_axis))
            return reason, f"axis {int(a.fault_axis)}: {detail}"
        name = fault_name(code)
        lim = self.ax_cfg.limits
        node = self.ax_cfg.node_id
        value = float(a.fault_value)         # latched in the cycle of the fault
        if name == "feedback-lost":
            detail = f"no TPDO for {int(value)} ticks"
        elif name == "following-error":
            detail = f"|{value:.6g}| rad > {lim.following_error_rad:g} rad"
        elif name == "torque-saturated":
            detail = (f"torque saturated at {lim.torque_nm:g} N*m for "
                      f"{lim.saturation_ticks(self.period) * self.period:g} s")
        elif name == "drive-fault":
            why = f"; {self._emcy_detail}" if self._emcy_detail else ""   # the drive says why
            detail = f"drive statusword 0x{int(value):04X} (fault bit){why}"
        elif name == "emcy":
            detail = self._emcy_detail or "EMCY"
        elif name == "heartbeat-lost":
            detail = (f"no heartbeat from node {node} within "
                      f"{self.ax_cfg.heartbeat_timeout_s:g} s")
        elif name == "overrun":
            detail = f"{int(value)} overruns in a row"
        else:
            detail = f"servo thread: {name} (code {code}, guard {int(a.guard)})"
            name = "internal"
        return FaultReason(name), detail

    # ================================================================ life cycle (main thread)
    def start(self, *, boot_timeout: float = 6.0,
              before_loop: Callable[[], None] | None = None) -> None:
        """Boot the drive, then start the servo thread. ``before_loop`` runs in between: start
        there every Python thread the daemon needs (the control server), before the servo
        thread locks the process' memory (mlockall: a thread started after it populates its
        whole stack first)."""
        lp = self.cfg.loop
        self._dma = CpuDmaLatency(0) if lp.rt_priority else None
        scaling = self.link.boot(boot_timeout)
        log.info("drive %d booted: %d counts/rev, gear %g, rated torque %g N*m",
                 self.ax_cfg.node_id, scaling.counts_per_rev, scaling.gear_ratio,
                 scaling.rated_torque)
        ep = self.endpoint = bus_endpoint(self.bus, lp.exchange, self.cfg.source, self._fast)
        self.exchange = self.link.exchange(ep.fd, ep.udp)
        servo = self.servo = ServoThread(ServoSettings(
            period_s=lp.period_s, overrun=lp.overrun, rt_priority=lp.rt_priority, cpu=lp.cpu,
            mlockall=lp.mlockall, overrun_fault_after=lp.overrun_fault_after,
            tpdo_wait_s=lp.tpdo_wait * lp.period_s, record=self.record_timing))
        udp = (ep.udp.family, ep.udp.address_bytes(), ep.udp.port) if ep.udp else None
        b = servo.add_bus(ep.fd, sync_overflow=self.link.setup.sync_overflow,
                          sync_index=self.exchange.sync_index, udp=udp)
        lim = self.ax_cfg.limits
        self.motion.index = servo.add_axis(
            self.exchange.io, self.axis.cdata, b, group=self.ax_cfg.fault_group,
            stop_acc=lim.acceleration_rad_s2,
            stop_jerk=lim.jerk_rad_s3, q_min=lim.position_min_rad, q_max=lim.position_max_rad)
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
            raise RuntimeError(f"the servo thread did not start (errno "
                               f"{int(servo.cdata.thread_errno)})")
        # the drive's heartbeats reach the master again from the servo thread's first cycle
        # on (its start locks the memory: 0.1-0.4 s here); until one heartbeat timeout has
        # passed after that, the consumer's last sighting is from the boot
        self._hb_from = time.monotonic() + self.ax_cfg.heartbeat_timeout_s
        self.warnings = servo.warnings()
        for w in self.warnings:
            log.warning("real-time set-up: %s", w)
        log.info("servo thread on: %s, node %d, %g Hz", ep.how, self.ax_cfg.node_id,
                 1 / lp.period_s)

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

    def _axis_now(self) -> Any:
        assert self.servo is not None
        return self.servo.axis_status(self.motion.index)

    def shutdown(self, timeout: float = 10.0) -> None:
        """Controlled stop: a smooth stop if moving, then the drive disabled, then flush."""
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
            q_prev = self._axis_now().meas
            while self.sm.state is State.ENABLED and time.monotonic() < settle_end:
                time.sleep(0.01)
                a = self._axis_now()
                moved = abs(a.meas - q_prev)
                q_prev = a.meas
                if moved < 1e-3 and abs(a.error) < 1e-3:
                    break
            if self.sm.state is not State.FAULT:
                self.disable(None)
            t_end = time.monotonic() + 0.2
            while state_from_statusword(self._axis_now().statusword) is \
                    DriveState.OPERATION_ENABLED and time.monotonic() < t_end:
                time.sleep(0.005)
        if servo is not None:
            servo.stop()
        self._stop_mainline.set()
        if self._mainline_thread is not None:
            self._mainline_thread.join(2.0)
        if servo is not None:
            for _, cob, data, stamp in servo.frames():
                self.link.dispatch(cob, data, stamp)
            self._telemetry(servo.samples())
            st = servo.status()
            self.counters["samples_lost"] = int(st.tel_lost)
            self.counters["frames_lost"] = int(st.frames_lost)
            if self.exchange is not None and self.link.cx is not None:
                self.link.cx.sync_index = int(servo.cdata.bus[0].sync_index)
        if self.endpoint is not None:
            self.endpoint.close()
        self.link.close()
        if self._dma is not None:
            self._dma.close()
        if self.recorder is not None:
            path = self.recorder.save()
            log.info("telemetry written to %s", path)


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
    from servo_rt.canopen.master import MasterError
    from servo_rt.daemon.server import ControlServer

    bus_cfg = cfg.bus if allow_network else replace(cfg.bus, allow_network=False)
    bus = open_bus(bus_cfg.bus_config())
    daemon = Daemon(cfg, bus, record=record, record_timing=record_timing, fast=fast)
    install_signal_handlers(daemon)
    server = ControlServer(daemon, cfg.control.socket, mode=cfg.control.mode,
                           group=cfg.control.group, max_line_bytes=cfg.control.max_line_bytes,
                           max_clients=cfg.control.max_clients)
    try:
        try:
            # the control thread starts before the servo thread locks the memory
            daemon.start(boot_timeout=boot_timeout, before_loop=server.start)
        except (MasterError, TimeoutError) as exc:
            raise InputError(f"drive {cfg.axes[0].node_id} on {cfg.bus.interface}:"
                             f"{cfg.bus.channel}: {exc}") from None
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
