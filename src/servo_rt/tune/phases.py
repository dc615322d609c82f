"""The tuning procedure as a list of phases on a :class:`MeasurementSource`."""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from servo_rt.core import PidParams
from servo_rt.errors import InputError
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.excite import (
    Limits,
    MeasurementSource,
    Multisine,
    Phase,
    Record,
    TuneStopped,
    constant_velocity,
    multisine,
    rest_to_rest,
)

T_ACC = 0.25        # s, septic acceleration to the bias / test speed
T_MOVE_MIN = 0.6    # s, shortest repositioning move
SETTLE = 0.2        # s at rest between moves

Progress = Callable[[str], None]


@dataclass(frozen=True)
class SweepPass:
    """Samples [start, stop) of a record at constant velocity carrying whole periods."""

    record: Record
    start: int
    stop: int
    velocity: float


@dataclass(frozen=True)
class FrictionPoint:
    """Means over the steady part of one constant-speed move (motor side)."""

    velocity: float     # rad/s, mean reported velocity
    torque: float       # N*m, mean recorded torque
    commanded: float    # rad/s, the reference speed


@dataclass(frozen=True)
class Measurements:
    center: float
    excitation: Multisine
    passes: list[SweepPass]
    friction: list[FrictionPoint]
    records: list[Record]


def _steps(seconds: float, dt: float) -> int:
    return max(1, round(seconds / dt))


def _move_time(distance: float, cfg: TuneConfig) -> float:
    # septic rest-to-rest peak velocity 35/16 * d/T: keep it at half the velocity budget
    return max(T_MOVE_MIN, 2.0 * 35.0 / 16.0 * abs(distance) / cfg.velocity_rad_s)


def hold_loop(cfg: TuneConfig) -> PidParams:
    """The soft position loop that holds the axis during the multisine."""
    return PidParams(kp=cfg.hold_kp, ki=cfg.hold_ki, kd=cfg.hold_kd, d_tau=cfg.dt,
                     i_limit=cfg.torque_nm, dt=cfg.dt)


def friction_loop(cfg: TuneConfig) -> PidParams:
    """The stiffer loop of the friction test."""
    return PidParams(kp=cfg.friction_kp, ki=cfg.friction_ki, kd=cfg.friction_kd, d_tau=cfg.dt,
                     i_limit=cfg.torque_nm, dt=cfg.dt)


def run_phases(source: MeasurementSource, cfg: TuneConfig,
               progress: Progress | None = None) -> Measurements:
    """Static friction test, then the multisine on a bias velocity one way and back,
    then back to the working position.  Raises :class:`TuneStopped` on a limit."""
    say = progress or (lambda _msg: None)
    dt = cfg.dt
    center = source.position()
    limits = Limits(center, cfg.window_rad, cfg.velocity_rad_s, cfg.torque_nm)
    records: list[Record] = []
    t_acc = round(T_ACC / dt) * dt

    def run(phase: Phase) -> Record:
        rec = source.run(phase, limits)
        records.append(rec)
        if rec.hit is not None:
            raise TuneStopped(rec.hit)
        return rec

    def move_to(q_from: float, q_to: float, name: str) -> None:
        T = round(_move_time(q_to - q_from, cfg) / dt) * dt
        t0 = source.time
        run(Phase(name, t0, _steps(T + SETTLE, dt), rest_to_rest(t0, q_from, q_to, T)))

    sweep_len = cfg.pass_distance + cfg.bias_velocity_rad_s * t_acc
    if sweep_len / 2 > 0.95 * cfg.window_rad:
        raise InputError(f"tune: an excitation pass needs {sweep_len:.4g} rad (bias "
                         f"{cfg.bias_velocity_rad_s} rad/s x {cfg.periods_per_pass} periods "
                         f"of {cfg.period_samples * dt:g} s); the window is only "
                         f"+-{cfg.window_rad} rad: widen window_rad or lower the bias "
                         "velocity / periods_per_pass")

    # -- static friction test: constant speeds both ways
    points: list[FrictionPoint] = []
    hold = round(cfg.friction_hold_s / dt) * dt
    for speed in cfg.friction_speeds_rad_s:
        dist = speed * (t_acc + hold)
        if dist > 0.95 * cfg.window_rad:
            raise InputError(f"tune: the friction test at {speed} rad/s needs {dist:.4g} rad; "
                             f"the window is +-{cfg.window_rad} rad: lower friction_hold_s or "
                             "the speed")
        for direction in (1.0, -1.0):
            v = direction * speed
            q_a = center if direction > 0 else center + dist
            t0 = source.time
            table = constant_velocity(t0, q_a, v, t_acc, hold)
            n = _steps(2 * t_acc + hold + SETTLE, dt)
            rec = run(Phase(f"friction {v:+g} rad/s", t0, n, table, loop=friction_loop(cfg)))
            i0 = round((t_acc + hold / 3) / dt)
            i1 = round((t_acc + hold) / dt)
            points.append(FrictionPoint(float(np.mean(rec.v[i0:i1])),
                                        float(np.mean(rec.tau[i0:i1])), v))
        say(f"tune: friction test {speed:g} rad/s both ways: torque "
            f"{points[-2].torque:+.4g} / {points[-1].torque:+.4g} N*m")

    # -- multisine on the bias velocity, one pass each way
    ms = multisine(cfg)
    P = cfg.period_samples
    t_const = cfg.periods_per_pass * P * dt
    half = sweep_len / 2
    move_to(center, center - half, "to the sweep start")
    passes: list[SweepPass] = []
    for direction in (1.0, -1.0):
        v = direction * cfg.bias_velocity_rad_s
        q_a = center - direction * half
        t0 = source.time
        table = constant_velocity(t0, q_a, v, t_acc, t_const)
        n_acc = round(t_acc / dt)
        n = _steps(2 * t_acc + t_const + SETTLE, dt)
        exc = np.zeros(n)
        exc[n_acc:n_acc + cfg.periods_per_pass * P] = np.tile(ms.period, cfg.periods_per_pass)
        say(f"tune: multisine {cfg.f_min_hz:g}-{cfg.f_max_hz:g} Hz, "
            f"{cfg.excitation_rms_nm:g} N*m rms on {v:+g} rad/s, "
            f"{t_const:.3g} s")
        rec = run(Phase(f"multisine {v:+g} rad/s", t0, n, table, exc, loop=hold_loop(cfg)))
        passes.append(SweepPass(rec, n_acc + P, n_acc + cfg.periods_per_pass * P, v))
    q_end = center - half
    t0 = source.time
    T = round(_move_time(half, cfg) / dt) * dt
    run(Phase("back to the working position", t0, _steps(T + 2 * SETTLE, dt),
              rest_to_rest(t0, q_end, center, T), loop=friction_loop(cfg)))
    err = abs(source.position() - center)
    say(f"tune: back at the working position ({err:.2g} rad off), {len(records)} phases, "
        f"{sum(r.t.size for r in records) * dt:.1f} s")
    if not math.isfinite(err):
        raise InputError("tune: the axis position is not finite")
    return Measurements(center, ms, passes, points, records)
