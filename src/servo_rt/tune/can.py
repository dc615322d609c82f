"""The tuning procedure over CAN: a :class:`MeasurementSource` on the daemon's C servo thread.

``servo-rt tune --config axis.toml`` starts the daemon in this process (the drives booted,
the servo thread running, no control socket) and drives one axis through it:

* the phase's reference goes to the axis' segment queue (this thread is its only producer);
* the phase's excitation torque table and its limits go to the servo thread as one
  excitation request (``srt_servo_post_excite``, csrc/servo.c): from the phase's first tick
  the cycle adds table[k] to the loop's command and checks the position window, the drive's
  reported velocity and the command against their budgets, tick by tick, in C; the first
  tick that breaks one sends no torque and the loop holds the measured position from the
  next tick on;
* the record comes from the servo thread's telemetry samples (the daemon's mainline thread
  reads them; :class:`TuneDaemon` keeps this axis' rows).

Timing as the drive sees it (tests/e2e/daemon_helpers.offline_run): tick k measures the state
the drive sampled at SYNC_{k-1}; the torque it sends is applied over one period from SYNC_k.
So the record's torque over [t_i, t_i + dt) is the per mille sent at tick i - 1, as the
offline source's one-period latch. Everything motor side (``side = "motor"`` axes only).
"""
from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from typing import Any

import numpy as np

from servo_rt.core import PidParams
from servo_rt.core.ffi import ffi, lib
from servo_rt.errors import InputError, ServoRtError
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.excite import (
    POSITION_WINDOW,
    TORQUE_BUDGET,
    VELOCITY_BUDGET,
    LimitHit,
    Limits,
    Phase,
    Record,
    rest_to_rest,
)

LEAD_S = 0.5             # s between a phase's planning and its first tick
LIMITS = {lib.SRT_EXC_LIMIT_WINDOW: POSITION_WINDOW, lib.SRT_EXC_LIMIT_VELOCITY: VELOCITY_BUDGET,
          lib.SRT_EXC_LIMIT_TORQUE: TORQUE_BUDGET}
ENDED = (lib.SRT_EXC_DONE, lib.SRT_EXC_STOPPED, lib.SRT_EXC_ABORTED, lib.SRT_EXC_LATE)

Progress = Callable[[str], None]


class CanTuneError(ServoRtError):
    """The axis stopped for another reason than a tune limit (a fault, a late request)."""


def tap_daemon_class() -> type:
    """The daemon with a tap on its telemetry: the rows of one axis, kept for the source."""
    from servo_rt.daemon.runtime import Daemon

    class TuneDaemon(Daemon):  # type: ignore[misc]
        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            self.tap_axis = -1
            self.tap_rows: list[np.ndarray] = []
            self.tap_lock = threading.Lock()

        def _telemetry(self, s: np.ndarray) -> None:
            super()._telemetry(s)
            if len(s) and self.tap_axis >= 0:
                rows = s[s["axis"] == self.tap_axis]
                with self.tap_lock:
                    self.tap_rows.append(rows)

    return TuneDaemon


class CanSource:
    """:class:`~servo_rt.tune.excite.MeasurementSource` on one axis of a started daemon
    (a :func:`tap_daemon_class` instance, the axis enabled and holding)."""

    def __init__(self, daemon: Any, axis: str, cfg: TuneConfig,
                 progress: Progress | None = None, timeout_factor: float = 20.0) -> None:
        self.d = daemon
        self.cfg = cfg
        joint = next((j for j in daemon.joints if j.name == axis), None)
        if joint is None:
            raise InputError(f"--axis {axis}: no such axis")
        self.joint = joint
        self.i = int(joint.index)
        self.servo = daemon.servo
        self._dt = float(daemon.period)
        if abs(self._dt - cfg.dt) > 1e-12:
            raise InputError(f"tune.dt: {cfg.dt} s, but the daemon's loop.period_s is "
                             f"{self._dt} s")
        link = next(al for al in daemon.links if al.joint is joint)
        self.rated_torque = float(link.exchange.io.rated_torque)   # N*m, motor side
        self.configured = joint.cfg.pid_params(self._dt)
        self.out_limit = float(joint.cfg.limits.torque_nm)
        self._say = progress or (lambda _m: None)
        self._timeout_factor = timeout_factor
        self._next_k = 0
        self._gen = 0
        self._keep: list[Any] = []
        daemon.tap_axis = self.i

    # ---- MeasurementSource
    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        """s: the earliest tick a phase requested now can start on."""
        now = int(self.servo.status().index)
        return max(self._next_k, now + math.ceil(LEAD_S / self._dt)) * self._dt

    def position(self) -> float:
        """rad, motor side: where the axis holds (the end of what was queued)."""
        return float(self.joint.axis.cdata.queue.tail_state.q)

    def measured(self) -> float:
        return float(self.servo.status().ax[self.i].meas)

    def run(self, phase: Phase, limits: Limits) -> Record:
        dt, n = self._dt, phase.n
        k0 = round(phase.t0 / dt)
        if abs(k0 * dt - phase.t0) > 1e-6 * dt:
            raise ValueError(f"phase {phase.name}: t0 {phase.t0} s is not on the tick grid")
        now = int(self.servo.status().index)
        if k0 <= now + 2:
            raise CanTuneError(f"phase {phase.name!r}: its first tick {k0} is not ahead of "
                               f"the servo thread (tick {now}): this process stalled")
        table = np.zeros(n) if phase.excitation is None else \
            np.ascontiguousarray(phase.excitation, dtype=np.float64)
        if table.size != n:
            raise ValueError(f"phase {phase.name}: excitation has {table.size} samples, "
                             f"not {n}")
        if phase.reference is not None and len(phase.reference):
            self.joint.axis.push(phase.reference)
        loop = None if phase.loop is None else replace(phase.loop, out_limit=self.out_limit)
        self._post(table, k0, limits, loop)
        st = self._wait(phase, k0, n)
        a = st.ax[self.i]
        state = int(a.exc_state)
        last = int(a.exc_index)
        if state == lib.SRT_EXC_LATE:
            raise CanTuneError(f"phase {phase.name!r}: the excitation request reached the "
                               f"servo thread after its first tick {k0} (a stalled process?)")
        if state == lib.SRT_EXC_ABORTED:
            raise CanTuneError(f"phase {phase.name!r}: the axis stopped ticking at tick "
                               f"{last - k0} of the phase: {self._why()}")
        rows = self._rows(k0 - 1, last)
        self._next_k = last + 1
        hit = None
        m = last - k0 + 1
        if state == lib.SRT_EXC_STOPPED:
            name = LIMITS[int(a.exc_limit)]
            bound = {POSITION_WINDOW: limits.window, VELOCITY_BUDGET: limits.velocity,
                     TORQUE_BUDGET: limits.torque}[name]
            hit = LimitHit(name, phase.name, m - 1, last * dt, float(a.exc_value), bound)
        elif m != n:
            raise CanTuneError(f"phase {phase.name!r}: ended after {m} of {n} ticks")
        body = rows[1:]
        tau = rows["torque_permille"][:-1] * (self.rated_torque / 1000.0)
        r = body["tau_exc"].copy()
        return Record(phase.name, body["index"] * dt, body["meas"].copy(), body["v_meas"].copy(),
                      tau, r, body["ref_q"].copy(), None, None, hit)

    # ---- the request, the wait, the rows
    def _post(self, table: np.ndarray, k0: int, limits: Limits, loop: PidParams | None,
              deadline_s: float = 5.0) -> None:
        pid = loop.to_c()[0] if loop is not None else ffi.new("srt_pid_params *")[0]
        e = ffi.new("srt_servo_excite *", {
            "table": ffi.cast("double *", ffi.from_buffer(table)), "start_index": k0,
            "n": table.size, "set_pid": 1 if loop is not None else 0,
            "center": limits.center, "window": limits.window, "v_max": limits.velocity,
            "tau_max": limits.torque, "pid": pid})
        # alive while the servo thread may read them: this request and the one it replaces
        self._keep = [*self._keep[-2:], table, e]
        end = time.monotonic() + deadline_s
        while True:
            try:
                self._gen = self.servo.post_excite(self.i, e)
                return
            except OverflowError:
                if time.monotonic() > end:
                    raise CanTuneError("the servo thread does not take the excitation "
                                       "request") from None
                time.sleep(0.002)

    def _wait(self, phase: Phase, k0: int, n: int) -> Any:
        dt = self._dt
        timeout = 10.0 + self._timeout_factor * (k0 * dt - float(self.servo.status().t) +
                                                 n * dt)
        end = time.monotonic() + timeout
        next_say = time.monotonic() + 1.0
        gen = self._gen
        while True:
            st = self.servo.status()
            a = st.ax[self.i]
            if int(st.cmd_gen) >= gen and int(a.exc_state) in ENDED:
                return st
            if self.d.servo.ended:
                raise CanTuneError("the servo thread ended")
            now = time.monotonic()
            if now > end:
                raise CanTuneError(f"phase {phase.name!r}: no end after {timeout:.0f} s "
                                   f"({self._why()})")
            if now >= next_say and n * dt > 2.0:
                done = max(0, int(st.index) - k0)
                self._say(f"tune:   {phase.name}: {min(done, n) * dt:.1f} / {n * dt:.1f} s, "
                          f"q = {float(a.meas):.4g} rad")
                next_say = now + 1.0
            time.sleep(0.01)

    def _rows(self, k_first: int, k_last: int, timeout: float = 10.0) -> np.ndarray:
        """The telemetry rows of ticks k_first..k_last (all of them, in order)."""
        end = time.monotonic() + timeout
        while True:
            with self.d.tap_lock:
                parts = list(self.d.tap_rows)
            rows = np.concatenate(parts) if parts else np.zeros(0, self.servo._sample_dtype)
            if len(rows) and int(rows["index"][-1]) >= k_last:
                break
            if time.monotonic() > end:
                raise CanTuneError(f"telemetry up to tick {k_last} did not arrive")
            time.sleep(0.005)
        with self.d.tap_lock:      # keep what a later phase may still need, and what came
            self.d.tap_rows = [rows[rows["index"] >= k_last], *self.d.tap_rows[len(parts):]]
        sel = rows[(rows["index"] >= k_first) & (rows["index"] <= k_last)]
        want = np.arange(k_first, k_last + 1)
        if len(sel) != len(want) or np.any(sel["index"] != want):
            lost = int(self.servo.status().tel_lost)
            raise CanTuneError(f"telemetry of ticks {k_first}..{k_last} incomplete "
                               f"({len(sel)} of {len(want)} rows; {lost} samples lost)")
        return sel

    def _why(self, wait_s: float = 0.3) -> str:
        """Why the axis stopped: the daemon's FAULT and its reason (awaited a little: the
        mainline thread reports it a few ms after the cycle latched it), else the C mode."""
        from servo_rt.daemon.servo import fault_name, mode_name

        end = time.monotonic() + wait_s
        while True:
            snap = self.d.sm.snapshot
            if snap.reason is not None:
                return f"{snap.state.value}: {snap.reason.value}: {snap.detail}"
            if time.monotonic() > end:
                break
            time.sleep(0.01)
        a = self.servo.status().ax[self.i]
        if int(a.mode) == lib.SRT_AX_FAULT:
            return f"FAULT: {fault_name(int(a.fault))}"
        return f"axis mode {mode_name(int(a.mode))}"

    # ---- set-up and restore
    def begin(self) -> None:
        """Feed-forward off (the tests measure the axis, not the model)."""
        self.servo.post("feedforward", self.i, 0)

    def restore_loop(self) -> None:
        """The configured PID gains back (at the next tick the source can give)."""
        k0 = round(self.time / self._dt)
        self._post(np.zeros(1), k0, Limits(0.0, math.inf, math.inf, math.inf), self.configured)
        end = time.monotonic() + 30.0
        while not (int(self.servo.status().cmd_gen) >= self._gen and
                   int(self.servo.status().ax[self.i].exc_state) in ENDED) and \
                time.monotonic() < end:
            time.sleep(0.01)
        self._next_k = k0 + 1

    def stop_motion(self, timeout: float = 10.0) -> None:
        """The servo thread's smooth stop (ends an active excitation), until at rest."""
        a = self.servo.status().ax[self.i]
        if int(a.mode) != lib.SRT_AX_RUN or (int(a.depth) == 0 and
                                               int(a.tick_status) == lib.SRT_HOLD):
            return
        gen = self.servo.post("stop", self.i)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            st = self.servo.status()
            if int(st.cmd_gen) >= gen and int(st.ax[self.i].mode) == lib.SRT_AX_RUN:
                return
            time.sleep(0.01)

    def restore(self, ff_enabled: bool) -> None:
        """The configured PID gains and feed-forward back, the axis holding."""
        self.restore_loop()
        self.servo.post("feedforward", self.i, 1 if ff_enabled else 0)

    def return_to(self, center: float, limits: Limits) -> Record:
        """After a limit stop: a slow septic back to ``center`` under the configured loop,
        the same budgets (the window widened by the distance)."""
        q = self.position()
        dist = abs(center - q)
        T = max(1.0, 4.0 * 35.0 / 16.0 * dist / limits.velocity)
        T = round(T / self._dt) * self._dt
        t0 = self.time
        phase = Phase("back to the working position", t0, round((T + 0.3) / self._dt),
                      rest_to_rest(t0, q, center, T))
        return self.run(phase, replace(limits, window=limits.window + dist))


@contextmanager
def session(config: str, axis: str | None, cfg: TuneConfig, *, boot_timeout: float = 6.0,
            progress: Progress | None = None) -> Iterator[CanSource]:
    """The daemon of ``config`` started in this process, ``axis`` (None: the only one)
    enabled, holding, its feed-forward off: a :class:`CanSource` on it. On the way out the
    configured gains and feed-forward come back and the daemon shuts down (a controlled stop:
    the axis settles on its hold, then the drives are disabled)."""
    from servo_rt.bus import open_bus
    from servo_rt.daemon.config import load_config
    from servo_rt.daemon.state import State

    say = progress or (lambda _m: None)
    dcfg = load_config(config)
    names = [a.name for a in dcfg.axes]
    if axis is None:
        if len(names) != 1:
            raise InputError(f"{config}: {len(names)} axes ({', '.join(names)}): give --axis")
        axis = names[0]
    if axis not in names:
        raise InputError(f"--axis {axis}: not an axis of {config} ({', '.join(names)})")
    ax_cfg = dcfg.axes[names.index(axis)]
    if ax_cfg.side != "motor" or ax_cfg.mode != "cst":
        raise InputError(f"{config}: axes {axis}: tune needs side = \"motor\" and mode = "
                         f"\"cst\" (got side {ax_cfg.side!r}, mode {ax_cfg.mode!r})")
    buses: dict[str, Any] = {}
    try:
        for b in dcfg.buses:
            buses[b.name] = open_bus(b.bus_config())
        daemon = tap_daemon_class()(dcfg, buses, record="")
        try:
            say(f"tune: booting {config} ({axis}, node {ax_cfg.node_id})")
            daemon.start(boot_timeout=boot_timeout)
            daemon.enable(axis, timeout=10.0)
            src = CanSource(daemon, axis, cfg, progress=say)
            _wait_engaged(daemon, src.i)
            src.begin()
            try:
                yield src
            except BaseException:
                if daemon.servo.running and daemon.sm.state is not State.FAULT:
                    src.stop_motion()          # interrupted mid-phase: a smooth stop first
                raise
            finally:
                if daemon.servo.running and daemon.sm.state is not State.FAULT:
                    src.restore(bool(ax_cfg.feedforward.enabled))
        finally:
            daemon.shutdown()
    finally:
        for bus in buses.values():
            bus.shutdown()


def run_can(config: str, axis: str | None, cfg: TuneConfig, *, boot_timeout: float = 6.0,
            progress: Progress | None = None) -> Any:
    """``servo-rt tune --config``: the procedure on ``axis`` through the daemon's servo
    thread (:func:`session`). After a limit stop the axis returns to the working position
    under the configured loop. Returns the :class:`~servo_rt.tune.procedure.TuneResult`;
    raises TuneStopped / CanTuneError."""
    from servo_rt.tune.excite import TuneStopped
    from servo_rt.tune.phases import run_phases
    from servo_rt.tune.procedure import identify_and_design

    say = progress or (lambda _m: None)
    with session(config, axis, cfg, boot_timeout=boot_timeout, progress=say) as src:
        center = src.position()
        say(f"tune: holding at {center:.6g} rad (motor side), window +-{cfg.window_rad:g} "
            f"rad, {cfg.velocity_rad_s:g} rad/s, {cfg.torque_nm:g} N*m")
        try:
            meas = run_phases(src, cfg, say)
        except TuneStopped:
            src.restore_loop()
            lim = Limits(center, cfg.window_rad, cfg.velocity_rad_s, cfg.torque_nm)
            rec = src.return_to(center, lim)
            say(f"tune: {'back at' if rec.hit is None else 'could not return to'} the "
                f"working position ({abs(src.measured() - center):.2g} rad off)")
            raise
        say(f"tune: the axis holds at {src.measured():.6g} rad (began at {center:.6g})")
        gear = src.joint.cfg.gear_ratio
    return identify_and_design(meas, cfg, gear, None, say)


def _wait_engaged(daemon: Any, i: int, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        a = daemon.servo.status().ax[i]
        if int(a.engaged) and int(a.mode) == lib.SRT_AX_RUN:
            time.sleep(0.3)          # settle on the hold
            return
        time.sleep(0.01)
    raise CanTuneError("the axis did not engage (drive not in Operation enabled)")
