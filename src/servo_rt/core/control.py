"""Feed-forward and PID parameters (csrc/control_cdef.h)."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from servo_rt.core.ffi import ffi, lib
from servo_rt.errors import InputError


class FeedForward:
    """Fourth-order feed-forward tau = (a4*snap + a3*jerk + a2*acc + a1*vel) / k (N*m).

    ``from_physical`` derives the coefficients from the two-mass-spring model, eq. (13):
    J1, J2 in kg*m^2, b1, b2 in N*m*s/rad, k in N*m/rad (the trajectory is the load
    angle theta2).  ``from_gains`` takes a4..a1 directly (k = 1 makes them plain gains
    in N*m per rad/s^n, as the paper's trial-and-error values).
    """

    def __init__(self) -> None:
        self._c = ffi.new("srt_ff *")

    @classmethod
    def from_physical(cls, J1: float, J2: float, b1: float, b2: float, k: float) -> FeedForward:
        ff = cls()
        values = {"J1": J1, "J2": J2, "b1": b1, "b2": b2, "k": k}
        for name, val in values.items():
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise InputError(f"feed-forward parameter {name}: must be a finite number")
        for name in ("J1", "J2", "k"):
            if not values[name] > 0:
                raise InputError(f"feed-forward parameter {name}: must be > 0, got {values[name]}")
        for name in ("b1", "b2"):
            if values[name] < 0:
                raise InputError(f"feed-forward parameter {name}: must be >= 0, got {values[name]}")
        lib.srt_ff_from_physical(ff._c, J1, J2, b1, b2, k)
        return ff

    @classmethod
    def from_gains(cls, a4: float, a3: float, a2: float, a1: float, k: float = 1.0) -> FeedForward:
        ff = cls()
        if lib.srt_ff_init(ff._c, a4, a3, a2, a1, k) != lib.SRT_OK:
            raise InputError("feed-forward gains must be finite and k > 0")
        return ff

    @property
    def cdata(self):
        return self._c

    @property
    def coefficients(self) -> tuple[float, float, float, float, float]:
        """(a4, a3, a2, a1, k)."""
        c = self._c
        return (c.a4, c.a3, c.a2, c.a1, c.k)

    @property
    def motor_shift(self) -> tuple[float, float]:
        """(r2, r1): theta1_ref = theta2 + r2*theta2'' + r1*theta2' (s^2, s)."""
        return (self._c.r2, self._c.r1)

    def torque(self, ref: np.ndarray) -> np.ndarray:
        """Feed-forward torque (N*m) for states ref[..., (q, v, a, j, s)] (numpy)."""
        a4, a3, a2, a1, k = self.coefficients
        ref = np.asarray(ref, dtype=float)
        return (a4 * ref[..., 4] + a3 * ref[..., 3] + a2 * ref[..., 2] + a1 * ref[..., 1]) / k

    def __repr__(self) -> str:
        a4, a3, a2, a1, k = self.coefficients
        return f"FeedForward(a4={a4:g}, a3={a3:g}, a2={a2:g}, a1={a1:g}, k={k:g})"


@dataclass(frozen=True)
class PidParams:
    """PID on the position error; see docs/pid.md for the table.

    ====================  ===============  ============================================
    field                 unit             meaning
    ====================  ===============  ============================================
    kp                    N*m/rad          proportional gain
    ki                    N*m/(rad*s)      integral gain
    kd                    N*m*s/rad        derivative gain (on the filtered error rate)
    d_tau                 s                derivative low-pass time constant (0: none)
    i_limit               N*m              clamp of the integral term (0: integrator off)
    out_limit             N*m              saturation of the command PID + FF (> 0)
    dt                    s                control period (0.0005 at 2 kHz)
    ====================  ===============  ============================================
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    d_tau: float = 0.0
    i_limit: float = 0.0
    out_limit: float = 1.0e9
    dt: float = 0.0005

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise InputError(f"pid.{f.name}: must be a finite number, got {val!r}")
            if val < 0:
                raise InputError(f"pid.{f.name}: must be >= 0, got {val!r}")
        if not self.dt > 0:
            raise InputError(f"pid.dt: must be > 0 s, got {self.dt!r}")
        if not self.out_limit > 0:
            raise InputError(f"pid.out_limit: must be > 0 N*m, got {self.out_limit!r}")

    def to_c(self):
        p = ffi.new("srt_pid_params *")
        for f in fields(self):
            setattr(p, f.name, getattr(self, f.name))
        return p


@dataclass(frozen=True)
class FrictionFF:
    """Friction feed-forward (motor side), added to the tick's feed-forward when enabled:
    tau_fric = tau_c * tanh(v / v_eps) + b * v, v = the motor velocity consistent with the
    reference (rad/s).  See docs/pid.md.

    ========  ==========  ==========================================================
    field     unit        meaning
    ========  ==========  ==========================================================
    enabled   bool        on/off (default off: the tick is unchanged)
    tau_c     N*m         Coulomb friction (>= 0)
    v_eps     rad/s       smoothing velocity of the Coulomb term around zero (> 0)
    b         N*m*s/rad   viscous friction (>= 0)
    ========  ==========  ==========================================================
    """

    enabled: bool = False
    tau_c: float = 0.0
    v_eps: float = 1.0
    b: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise InputError(f"friction.enabled: must be true or false, got {self.enabled!r}")
        for name, unit in (("tau_c", "N*m"), ("v_eps", "rad/s"), ("b", "N*m*s/rad")):
            val = getattr(self, name)
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
                raise InputError(f"friction.{name}: must be a finite number ({unit}), got {val!r}")
            if val < 0 or (name == "v_eps" and val == 0):
                rule = "> 0" if name == "v_eps" else ">= 0"
                raise InputError(f"friction.{name}: must be {rule} {unit}, got {val!r}")
            object.__setattr__(self, name, float(val))

    def to_c(self):
        f = ffi.new("srt_friction *")
        f.enabled = 1 if self.enabled else 0
        f.tau_c, f.v_eps, f.b = self.tau_c, self.v_eps, self.b
        return f

    def torque(self, v: np.ndarray | float) -> np.ndarray:
        """tau_fric (N*m) at motor velocity v (rad/s), numpy; zero when disabled."""
        v = np.asarray(v, dtype=float)
        if not self.enabled:
            return np.zeros_like(v)
        return self.tau_c * np.tanh(v / self.v_eps) + self.b * v
