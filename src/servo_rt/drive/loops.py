"""The simulated drive's own loops offline: a master's per-period targets through the CAN
objects (counts, counts/s, per mille) into the C loop the drive cycle runs (csrc/dloop.c,
the same function) against a C plant, one period per SYNC as the drive steps it.

Used by ``servo-rt paper fig9`` for the CSP rows: the drive closes position and velocity on
its motor encoder, the paper's feed-forward arrives through the torque offset 0x60B2 and the
velocity feed-forward through 0x60B1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from servo_rt.core.ffi import check, ffi, lib
from servo_rt.plant.model import Plant


@dataclass(frozen=True)
class DriveLoopGains:
    """The drive's cascade (docs/plant.md, "The drive's loops"), motor side: kp N*m/rad
    (0x2012:1 = Kvp * Kpp), kd N*m*s/rad (0x2012:2 = Kvp), tn s (0x2012:3, 0: P only)."""

    kp: float
    kd: float
    tn: float = 0.0

    @classmethod
    def pole_placement(cls, J: float, bandwidth_hz: float, zeta: float = 0.7,
                       integral_ratio: float = 10.0) -> DriveLoopGains:
        """Rigid-body pole placement on the motor-side inertia J (kg*m^2): kp = J w^2,
        kd = 2 zeta J w, Tn = integral_ratio / w (the integral gain kp / Tn = kp w / 10 of a
        PID with ki = kp w / 10; fig9's rule)."""
        w = 2 * math.pi * bandwidth_hz
        return cls(J * w * w, 2 * zeta * J * w, integral_ratio / w if integral_ratio else 0.0)


@dataclass(frozen=True)
class DriveScaling:
    """What the CAN objects carry: counts per motor revolution (0x608F), rated torque N*m
    (0x6076), max torque per mille (0x6072)."""

    counts_per_rev: int
    rated_torque: float
    max_torque_permille: int

    @property
    def rad_per_count(self) -> float:
        return 2 * math.pi / self.counts_per_rev


@dataclass(frozen=True)
class DriveRun:
    """Per period i (t_i = i dt): the torque applied over [t_i, t_i + dt) (N*m, motor) and
    the plant's state at t_i (motor rad, rad/s; link rad; tip m/s^2)."""

    tau: np.ndarray
    motor_q: np.ndarray
    motor_v: np.ndarray
    link_q: np.ndarray
    tip_acc: np.ndarray


def _i32(x: float) -> int:
    return int(min(max(round(x), -(2**31)), 2**31 - 1))


def _i16(x: float) -> int:
    return int(min(max(round(x), -(2**15)), 2**15 - 1))


def run_drive_loops(plant: Plant, mode: int, gains: DriveLoopGains, scaling: DriveScaling,
                    dt: float, q_t: np.ndarray, v_ff: np.ndarray, tau_ff: np.ndarray
                    ) -> DriveRun:
    """The drive in ``mode`` (8 CSP, 9 CSV: q_t is then the target velocity in rad/s) from the
    plant's current state: per period the targets q_t (rad, 0x607A / 0x60FF), v_ff (rad/s,
    0x60B1), tau_ff (N*m, 0x60B2) rounded to their objects' units, the C loop, the 0x6072
    limit, one plant step of dt. As csrc/drivecycle.c torque_command does."""
    n = len(q_t)
    if not (len(v_ff) == len(tau_ff) == n):
        raise ValueError("q_t, v_ff and tau_ff need one value per period")
    loop = ffi.new("srt_dloop *")
    g = ffi.new("srt_dloop_gains *", {"kp": gains.kp, "kd": gains.kd, "tn": gains.tn})
    meas = ffi.new("srt_plant_meas *")
    check("srt_plant_measure", lib.srt_plant_measure(plant.cdata, meas))
    check("srt_dloop_init", lib.srt_dloop_init(loop, g, meas.motor_q))
    x = ffi.new("srt_dloop_in *")
    x.mode = mode
    rpc, rated = scaling.rad_per_count, scaling.rated_torque
    x.limit = limit = scaling.max_torque_permille * rated / 1000.0
    out = DriveRun(*(np.zeros(n) for _ in range(5)))
    for i in range(n):
        x.q, x.v = meas.motor_q, meas.motor_v
        out.motor_q[i], out.motor_v[i] = meas.motor_q_true, meas.motor_v
        out.link_q[i], out.tip_acc[i] = meas.link_q, meas.tip_acc
        if mode == lib.SRT_MODE_CSV:
            x.v_t = _i32(q_t[i] / rpc) * rpc
        else:
            x.q_t = _i32(q_t[i] / rpc) * rpc
        x.v_ff = _i32(v_ff[i] / rpc) * rpc
        x.tau_ff = _i16(tau_ff[i] * 1000.0 / rated) * rated / 1000.0
        tau = float(lib.srt_dloop_torque(loop, x, dt))
        tau = min(max(tau, -limit), limit)
        out.tau[i] = tau
        check("srt_plant_step", lib.srt_plant_step(plant.cdata, tau, dt))
        check("srt_plant_measure", lib.srt_plant_measure(plant.cdata, meas))
    return out
