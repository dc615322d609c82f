"""The two-mass model the tuner identifies, in MOTOR-SIDE coordinates.

theta1 = motor angle, theta2 = N * link angle (both rad at the motor shaft), tau = motor
torque (N*m):

    J1 theta1'' + b1 theta1' + k (theta1 - theta2) + c (theta1' - theta2') = tau
    J2 theta2'' + b2 theta2' - k (theta1 - theta2) - c (theta1' - theta2') = 0

This is eq. (13) (servo_rt.plant.TwoMassParams, the fourth-order feed-forward's model) plus
the spring's own damping c (the harmonic drive's structural damping c_hd / N^2), which
eq. (13) has not: c shapes the resonance and is fitted, but the feed-forward uses J1, J2,
b1, b2, k only.  For the harmonic-drive arm (servo_rt.plant.HdArmParams): J1 = J_m,
J2 = J_l / N^2, k = K1 / N^2 (the small-signal, first-slope stiffness), b1 = b_m,
b2 = b_l / N^2, c = c_hd / N^2.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from servo_rt.plant import HdArmParams

CHANNELS = ("motor", "link", "acc")


@dataclass(frozen=True)
class TwoMass:
    """Motor-side two-mass model with spring damping (see the module docstring)."""

    J1: float   # kg*m^2, motor side
    J2: float   # kg*m^2, link inertia reflected to the motor side (J_l / N^2)
    k: float    # N*m/rad, motor side (K / N^2)
    b1: float   # N*m*s/rad, motor viscous friction
    b2: float   # N*m*s/rad, link viscous friction reflected (b_l / N^2)
    c: float    # N*m*s/rad, spring damping reflected (c_hd / N^2)

    @staticmethod
    def from_hd_arm(p: HdArmParams) -> TwoMass:
        """The arm linearised on its first stiffness slope K1 (small twist), Coulomb
        friction left out (it is constant at a fixed sign of the velocity)."""
        n2 = p.N**2
        return TwoMass(p.J_m, p.J_l / n2, p.K1 / n2, p.b_m, p.b_l / n2, p.c_hd / n2)

    @property
    def J_total(self) -> float:
        return self.J1 + self.J2

    def ab(self) -> tuple[np.ndarray, np.ndarray]:
        """Continuous state space x = (theta1, w1, theta2, w2), input tau."""
        J1, J2, k, b1, b2, c = self.J1, self.J2, self.k, self.b1, self.b2, self.c
        A = np.array([[0.0, 1.0, 0.0, 0.0],
                      [-k / J1, -(b1 + c) / J1, k / J1, c / J1],
                      [0.0, 0.0, 0.0, 1.0],
                      [k / J2, c / J2, -k / J2, -(b2 + c) / J2]])
        B = np.array([0.0, 1.0 / J1, 0.0, 0.0])
        return A, B

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Zero-order-hold equivalent (Ad, Bd) at period dt."""
        A, B = self.ab()
        M = np.zeros((5, 5))
        M[:4, :4], M[:4, 4] = A, B
        E = expm(M * dt)
        return E[:4, :4], E[:4, 4]

    def output_rows(self) -> dict[str, np.ndarray]:
        """Output rows: motor angle, theta2 (N * link angle), theta2'' (rad/s^2)."""
        A, _ = self.ab()
        return {"motor": np.array([1.0, 0.0, 0.0, 0.0]), "link": np.array([0.0, 0.0, 1.0, 0.0]),
                "acc": A[3].copy()}

    def frf(self, f: np.ndarray, dt: float, channels: tuple[str, ...] = ("motor",)
            ) -> dict[str, np.ndarray]:
        """Sampled-data frequency response y[n]/u[n] at f (Hz): u held over each period
        (ZOH), y sampled at the period boundaries, as the drive records them."""
        Ad, Bd = self.discrete(dt)
        z = np.exp(1j * 2 * np.pi * np.asarray(f, dtype=float) * dt)
        M = z[:, None, None] * np.eye(4)[None] - Ad[None]
        X = np.linalg.solve(M, np.broadcast_to(Bd.astype(complex), (z.size, 4))[..., None])[
            ..., 0]
        rows = self.output_rows()
        return {ch: X @ rows[ch] for ch in channels}

    def frf_continuous(self, f: np.ndarray) -> np.ndarray:
        """theta1/tau (rad/(N*m)) of the continuous model at f (Hz)."""
        s = 1j * 2 * np.pi * np.asarray(f, dtype=float)
        a1 = self.J1 * s**2 + self.b1 * s
        a2 = self.J2 * s**2 + self.b2 * s
        kk = self.k + self.c * s
        return (a2 + kk) / (a1 * a2 + kk * (a1 + a2))

    def resonance(self) -> tuple[float, float]:
        """(Hz, damping ratio) of the oscillatory pole pair (motor torque -> any angle)."""
        A, _ = self.ab()
        ev = [e for e in np.linalg.eigvals(A) if e.imag > 1e-9]
        if not ev:
            return math.nan, math.nan
        e = max(ev, key=lambda z: z.imag)
        return float(abs(e) / (2 * math.pi)), float(-e.real / abs(e))

    def antiresonance(self) -> tuple[float, float]:
        """(Hz, damping ratio) of the zeros of theta1/tau: J2 s^2 + (b2 + c) s + k."""
        wn = math.sqrt(self.k / self.J2)
        return wn / (2 * math.pi), (self.b2 + self.c) / (2 * math.sqrt(self.k * self.J2))

    @property
    def resonance_undamped_hz(self) -> float:
        """sqrt(k (1/J1 + 1/J2)) / 2 pi: the free-free mode of eq. (13)."""
        return math.sqrt(self.k * (1 / self.J1 + 1 / self.J2)) / (2 * math.pi)

    def as_dict(self) -> dict[str, float]:
        return {"J1": self.J1, "J2": self.J2, "k": self.k, "b1": self.b1, "b2": self.b2,
                "c": self.c}
