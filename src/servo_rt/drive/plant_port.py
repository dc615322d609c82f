"""What the simulated drive needs from a plant model, and a rigid stand-in.

The drive steps the plant exactly one control period per SYNC with the motor torque held
over the period, and reads the sensors after the step.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol


@dataclass(frozen=True)
class Measurements:
    motor_q: float        # rad, motor side, as the encoder reports it
    motor_v: float        # rad/s, motor side
    torque: float         # N*m, motor side, the torque actually applied (after limits)
    link_q: float         # rad, link side
    link_tip_acc: float   # m/s^2, tangential acceleration of the link tip accelerometer


class PlantPort(Protocol):
    def reset(self) -> Measurements: ...
    def step(self, torque_Nm: float, dt: float) -> Measurements: ...
    def measure(self) -> Measurements: ...


@dataclass
class RigidInertia:
    """A rigid motor + gear + link: J_m + J_l / N^2 on the motor side, viscous damping b,
    integrated exactly for a torque held over dt (zero-order hold)."""

    J: float = 1e-4          # kg*m^2, total inertia reflected to the motor side
    b: float = 0.0           # N*m*s/rad, motor side viscous damping
    gear_ratio: float = 100.0
    r_acc: float = 0.5       # m, accelerometer radius on the link
    tau_max: float = 10.0    # N*m, motor side torque limit
    q: float = 0.0
    v: float = 0.0
    _tau: float = 0.0
    _acc: float = 0.0

    def reset(self) -> Measurements:
        self.q = self.v = self._tau = self._acc = 0.0
        return self.measure()

    def measure(self) -> Measurements:
        return Measurements(self.q, self.v, self._tau, self.q / self.gear_ratio,
                            self.r_acc * self._acc / self.gear_ratio)

    def step(self, torque_Nm: float, dt: float) -> Measurements:
        tau = min(max(torque_Nm, -self.tau_max), self.tau_max)
        q0, v0 = self.q, self.v
        if self.b > 0.0:
            a = self.b / self.J
            e = math.exp(-a * dt)
            v_inf = tau / self.b
            self.v = v_inf + (v0 - v_inf) * e
            self.q = q0 + v_inf * dt + (v0 - v_inf) * (1.0 - e) / a
        else:
            self.v = v0 + tau / self.J * dt
            self.q = q0 + v0 * dt + 0.5 * tau / self.J * dt * dt
        self._tau = tau
        self._acc = (tau - self.b * self.v) / self.J
        return self.measure()
