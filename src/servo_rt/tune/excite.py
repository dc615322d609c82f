"""Excitation of the axis and its recording, behind one interface.

A :class:`Phase` is what the axis is asked to do for a while: follow a reference (a
:class:`~servo_rt.planner.SegmentTable`, motor-side rad, under the holding position loop)
with an excitation torque added to the loop's command, tick by tick.  A
:class:`MeasurementSource` runs a phase and returns its :class:`Record` (motor encoder,
reported velocity, torque, and the link encoder / tip accelerometer where the axis has
them).  :class:`OfflineSource` is the implementation on the C simulator (the harmonic-drive
arm with its quantised encoder, measurement noise, the drive's one-period torque latch and
per-mille torque quantum); a source over CAN implements the same protocol.

Safety (every tick, before the command goes out): the measured position inside the window
around the working position, the reported velocity and the command inside their budgets.
The first tick that breaks one ends the phase at that tick with a :class:`LimitHit`
naming the limit; the excitation torque of that tick is not sent, and the source holds the
axis where it stands with the position loop alone.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from servo_rt.core import Axis, PidParams
from servo_rt.core.ffi import check, ffi, lib
from servo_rt.errors import ServoRtError
from servo_rt.planner import SegmentTable, hermite
from servo_rt.plant import HdArmParams, Plant
from servo_rt.tune.config import TuneConfig

POSITION_WINDOW = "position window"
VELOCITY_BUDGET = "velocity budget"
TORQUE_BUDGET = "torque budget"


@dataclass(frozen=True)
class Limits:
    """Motor side: |q - center| <= window (rad), |v| <= velocity (rad/s), |tau| <= torque
    (N*m)."""

    center: float
    window: float
    velocity: float
    torque: float


@dataclass(frozen=True)
class LimitHit:
    """The limit that stopped a phase: which, at which tick of the phase, the value seen."""

    limit: str
    phase: str
    tick: int
    t: float
    value: float
    bound: float

    def message(self) -> str:
        unit = {POSITION_WINDOW: "rad", VELOCITY_BUDGET: "rad/s", TORQUE_BUDGET: "N*m"}[
            self.limit]
        what = "|q - working position|" if self.limit == POSITION_WINDOW else (
            "|v|" if self.limit == VELOCITY_BUDGET else "|tau|")
        return (f"stopped by the {self.limit} in phase {self.phase!r} at tick {self.tick} "
                f"(t = {self.t:.4f} s): {what} = {abs(self.value):.4g} {unit} > "
                f"{self.bound:.4g} {unit} (motor side); the axis holds where it stopped")


class TuneStopped(ServoRtError):
    """A limit stopped the procedure (:attr:`hit` names it)."""

    def __init__(self, hit: LimitHit) -> None:
        self.hit = hit
        super().__init__(hit.message())


@dataclass(frozen=True)
class Phase:
    """Follow ``reference`` (absolute times, motor-side rad) for ``n`` ticks from ``t0``,
    adding ``excitation[i]`` (N*m, None: none) to the command of tick i; ``loop``: the
    position loop's gains for this phase (None: keep)."""

    name: str
    t0: float
    n: int
    reference: SegmentTable | None
    excitation: np.ndarray | None = None
    loop: PidParams | None = None


@dataclass(frozen=True)
class Record:
    """One phase, per tick i at t[i]: q motor encoder (rad, quantised), v reported velocity
    (rad/s), tau torque over [t_i, t_i + dt) as the drive reports it (N*m), r excitation sent
    (N*m), q_ref the reference; link_q (rad, link side) and tip_acc (m/s^2) or None.  All
    motor side except link_q and tip_acc.  ``hit``: the limit that ended it early."""

    phase: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    r: np.ndarray
    q_ref: np.ndarray
    link_q: np.ndarray | None
    tip_acc: np.ndarray | None
    hit: LimitHit | None


class MeasurementSource(Protocol):
    """What the procedure needs of an axis: run a phase under the limits, record it."""

    @property
    def dt(self) -> float: ...

    @property
    def time(self) -> float:
        """s, time of the next tick."""
        ...

    def position(self) -> float:
        """rad, motor side: the encoder now."""
        ...

    def run(self, phase: Phase, limits: Limits) -> Record: ...


class OfflineSource:
    """:class:`MeasurementSource` on the C plant model (the offline simulator).

    The holding loop is the C axis tick (``hold`` PID, no model feed-forward); the torque
    a tick computes is applied from the next tick (``delay`` = 1, as a synchronous CiA 402
    drive latches it at the next SYNC), rounded to ``tau_quantum`` (N*m; the drive's per
    mille of the rated torque).  Recorded: the quantised motor encoder, velocity + noise,
    the applied torque + noise, a link encoder and the tip accelerometer with noise
    (``cfg.noise_*``, seeded)."""

    def __init__(self, params: HdArmParams, cfg: TuneConfig, hold: PidParams, *,
                 substeps: int = 4, seed: int = 0, delay: int = 1,
                 tau_quantum: float = 0.318e-3, q0: float = 0.0) -> None:
        self.params = params
        self.cfg = cfg
        self._dt = cfg.dt
        self._plant = Plant(params, substeps)
        self._plant.set_state([q0, 0.0, q0 / params.N, 0.0], 0.0)
        self._axis = Axis(hold, None, ff_enabled=False, q0=q0)
        self._rng = np.random.default_rng(seed)
        self._delay = delay
        self._quantum = tau_quantum
        self._pending = 0.0
        self._tick = 0
        self._meas = ffi.new("srt_plant_meas *")

    @property
    def dt(self) -> float:
        return self._dt

    @property
    def time(self) -> float:
        return self._tick * self._dt

    @property
    def plant(self) -> Plant:
        return self._plant

    def position(self) -> float:
        check("srt_plant_measure", lib.srt_plant_measure(self._plant.cdata, self._meas))
        return float(self._meas.motor_q)

    def run(self, phase: Phase, limits: Limits) -> Record:
        n, dt, cfg = phase.n, self._dt, self.cfg
        if phase.loop is not None:
            # new gains, the loop's state (integral, filtered rate) kept: no bump
            if phase.loop.dt != dt:
                raise ValueError(f"phase {phase.name}: loop dt {phase.loop.dt} != {dt} s")
            c = phase.loop.to_c()
            self._axis.cdata.pid.p = c[0]
        if phase.reference is not None and len(phase.reference):
            self._axis.push(phase.reference)
        exc = phase.excitation if phase.excitation is not None else np.zeros(n)
        if exc.size != n:
            raise ValueError(f"phase {phase.name}: excitation has {exc.size} samples, not {n}")
        rng = self._rng
        nv = rng.normal(0.0, cfg.noise_velocity_rad_s, n) if cfg.noise_velocity_rad_s else \
            np.zeros(n)
        nt = rng.normal(0.0, cfg.noise_torque_nm, n) if cfg.noise_torque_nm else np.zeros(n)
        cols = {k: np.zeros(n) for k in ("t", "q", "v", "tau", "r", "q_ref", "link", "acc")}
        t_, q_, v_, tau_, r_, qr_ = (cols[k] for k in ("t", "q", "v", "tau", "r", "q_ref"))
        link_, acc_ = cols["link"], cols["acc"]
        pc, ac, m, out = self._plant.cdata, self._axis.cdata, self._meas, self._axis.out
        lo, hi = limits.center - limits.window, limits.center + limits.window
        vmax, tmax = limits.velocity, limits.torque
        quantum, delay = self._quantum, self._delay
        hit: LimitHit | None = None
        done = n
        for i in range(n):
            t = (self._tick + i) * dt
            check("srt_plant_measure", lib.srt_plant_measure(pc, m))
            q = m.motor_q
            v = m.motor_v + nv[i]
            t_[i], q_[i], v_[i] = t, q, v
            link_[i], acc_[i] = m.link_q, m.tip_acc
            check("srt_axis_tick", lib.srt_axis_tick(ac, t, q, out))
            qr_[i] = out.ref.q
            cmd = out.tau + exc[i]
            if not lo <= q <= hi:
                hit = LimitHit(POSITION_WINDOW, phase.name, i, t, q - limits.center,
                               limits.window)
            elif abs(v) > vmax:
                hit = LimitHit(VELOCITY_BUDGET, phase.name, i, t, v, vmax)
            elif abs(cmd) > tmax:
                hit = LimitHit(TORQUE_BUDGET, phase.name, i, t, cmd, tmax)
            if hit is not None:
                # this tick's excitation is not sent; hold here with the loop alone
                cmd = 0.0
            else:
                r_[i] = exc[i]
            u = self._pending if delay else cmd
            self._pending = cmd
            if quantum > 0:
                u = quantum * round(u / quantum)
            check("srt_plant_step", lib.srt_plant_step(pc, u, dt))
            tau_[i] = self._plant.cdata.tau + nt[i]
            if hit is not None:
                done = i + 1
                break
        self._tick += done
        if hit is not None:
            self._hold_here()
        sl = slice(0, done)
        link = None
        if cfg.link_encoder:
            link = link_[sl] + (rng.normal(0.0, cfg.noise_link_rad, done)
                                if cfg.noise_link_rad else 0.0)
        acc = None
        if cfg.accelerometer:
            acc = acc_[sl] + (rng.normal(0.0, cfg.noise_accel_m_s2, done)
                              if cfg.noise_accel_m_s2 else 0.0)
        return Record(phase.name, t_[sl].copy(), q_[sl].copy(), v_[sl].copy(),
                      tau_[sl].copy(), r_[sl].copy(), qr_[sl].copy(), link, acc, hit)

    def _hold_here(self, seconds: float = 0.3) -> None:
        """After a stop: drop the reference, hold the measured position (loop only)."""
        self._pending = 0.0
        self._axis.reset(self.time, self.position())
        self.run(Phase("hold", self.time, round(seconds / self._dt), None),
                 Limits(0.0, math.inf, math.inf, math.inf))


# ---- reference and excitation signals --------------------------------------------------

def rest_to_rest(t0: float, q_a: float, q_b: float, T: float) -> SegmentTable:
    """Septic rest-to-rest move q_a -> q_b (rad) in T s from t0 (segment coefficients are
    in x = (t - t0)/T)."""
    c = hermite(T, np.array([q_a, 0.0, 0.0, 0.0]), np.array([q_b, 0.0, 0.0, 0.0]))
    return SegmentTable.from_rows([(t0, T, list(c), 7, 0)])


def constant_velocity(t0: float, q_a: float, v: float, t_acc: float,
                      t_const: float) -> SegmentTable:
    """From rest at q_a: septic acceleration to v (rad/s) in t_acc, t_const at v, septic
    deceleration to rest in t_acc.  Distance v (t_acc + t_const)."""
    q1 = q_a + v * t_acc / 2
    q2 = q1 + v * t_const
    acc = hermite(t_acc, np.array([q_a, 0.0, 0.0, 0.0]), np.array([q1, v, 0.0, 0.0]))
    dec = hermite(t_acc, np.array([q2, v, 0.0, 0.0]), np.array([q2 + v * t_acc / 2, 0.0, 0.0,
                                                                 0.0]))
    return SegmentTable.from_rows([(t0, t_acc, list(acc), 7, 0),
                                   (t0 + t_acc, t_const, [q1, v * t_const], 1, 0),
                                   (t0 + t_acc + t_const, t_acc, list(dec), 7, 0)])


@dataclass(frozen=True)
class Multisine:
    """One period of a Schroeder-phase multisine (N*m) and its excited DFT bins."""

    period: np.ndarray
    bins: np.ndarray
    dt: float

    @property
    def freqs(self) -> np.ndarray:
        return self.bins / (self.period.size * self.dt)


def multisine(cfg: TuneConfig) -> Multisine:
    """Lines f_min..f_max at 1/(period) Hz spacing, amplitude min(1, f/f_corner), Schroeder
    phases (low crest factor), scaled to ``excitation_rms_nm``."""
    P, dt = cfg.period_samples, cfg.dt
    df = 1.0 / (P * dt)
    bins = np.arange(max(1, math.ceil(cfg.f_min_hz / df)), math.floor(cfg.f_max_hz / df) + 1)
    f = bins * df
    amp = np.minimum(1.0, f / cfg.f_corner_hz)
    k = np.arange(bins.size)
    phase = -np.pi * k * (k + 1) / bins.size
    spec = np.zeros(P // 2 + 1, complex)
    spec[bins] = amp * np.exp(1j * phase)
    x = np.fft.irfft(spec, P)
    x *= cfg.excitation_rms_nm / np.sqrt(np.mean(x**2))
    return Multisine(x, bins, dt)
