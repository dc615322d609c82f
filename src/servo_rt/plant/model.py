"""Python owner of the C ``srt_plant`` (csrc/plant_cdef.h)."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from servo_rt.core.ffi import check, ffi, lib
from servo_rt.errors import InputError
from servo_rt.plant.params import HdArmParams, SpongParams, TwoMassParams

PlantParams = TwoMassParams | SpongParams | HdArmParams

_INIT = {
    TwoMassParams: ("srt_two_mass_params *", "srt_plant_init_two_mass"),
    SpongParams: ("srt_spong_params *", "srt_plant_init_spong"),
    HdArmParams: ("srt_hd_params *", "srt_plant_init_hd"),
}


@dataclass(frozen=True)
class Measurement:
    """Sensors of the plant (see srt_plant_meas)."""

    motor_q: float       # rad, motor side, encoder (quantised)
    motor_q_true: float  # rad, motor side
    motor_v: float       # rad/s
    link_q: float        # rad, link side
    link_v: float        # rad/s
    link_acc: float      # rad/s^2
    tip_acc: float       # m/s^2 (HD arm)
    shaft_torque: float  # N*m (link side for the HD arm)
    twist: float         # rad (link side for the HD arm)


class Plant:
    """A plant model integrated by the C core (RK4, ``substeps`` per :meth:`step`).

    State x = (motor angle rad, motor velocity rad/s, link angle rad, link velocity rad/s);
    for the two-mass model "motor" is theta1 and "link" theta2 (same side).
    """

    def __init__(self, params: PlantParams, substeps: int = 4) -> None:
        if type(params) not in _INIT:
            raise TypeError(f"unknown parameter set {type(params).__name__}")
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise InputError(f"plant substeps: must be an integer >= 1, got {substeps!r}")
        ctype, init = _INIT[type(params)]
        self.params = params
        self._cp = ffi.new(ctype)
        for f in fields(params):
            setattr(self._cp, f.name, getattr(params, f.name))
        self._c = ffi.new("srt_plant *")
        check(init, getattr(lib, init)(self._c, self._cp, substeps))
        self._meas = ffi.new("srt_plant_meas *")
        self._x = ffi.new("double[4]")
        self._dx = ffi.new("double[4]")

    @property
    def cdata(self):
        return self._c

    @property
    def kind(self) -> str:
        return self.params.kind

    @property
    def substeps(self) -> int:
        return int(self._c.substeps)

    @property
    def state(self) -> np.ndarray:
        return np.array([self._c.x[i] for i in range(4)])

    @property
    def t(self) -> float:
        return float(self._c.t)

    @property
    def link_scale(self) -> float:
        """Reference units per rad of link angle: N for the HD arm (motor-side rad), else 1."""
        return self.params.N if isinstance(self.params, HdArmParams) else 1.0

    def set_state(self, x: np.ndarray | list[float], t: float = 0.0) -> None:
        x = np.asarray(x, dtype=float)
        if x.shape != (4,):
            raise ValueError("state must have 4 entries")
        for i in range(4):
            self._x[i] = float(x[i])
        check("srt_plant_set_state", lib.srt_plant_set_state(self._c, self._x, float(t)))

    def deriv(self, x: np.ndarray | list[float], tau: float) -> np.ndarray:
        for i in range(4):
            self._x[i] = float(x[i])
        check("srt_plant_deriv", lib.srt_plant_deriv(self._c, self._x, float(tau), self._dx))
        return np.array([self._dx[i] for i in range(4)])

    def step(self, tau: float, dt: float) -> None:
        """Hold tau (N*m) for dt (s)."""
        check("srt_plant_step", lib.srt_plant_step(self._c, float(tau), float(dt)))

    def run_torque(self, tau: np.ndarray, dt: float) -> np.ndarray:
        """Open loop: apply tau[i] over [i dt, (i+1) dt); returns the states (n + 1, 4)."""
        tau = np.asarray(tau, dtype=float)
        out = np.empty((tau.size + 1, 4))
        out[0] = self.state
        for i, u in enumerate(tau):
            check("srt_plant_step", lib.srt_plant_step(self._c, float(u), dt))
            out[i + 1] = [self._c.x[0], self._c.x[1], self._c.x[2], self._c.x[3]]
        return out

    def measure(self) -> Measurement:
        check("srt_plant_measure", lib.srt_plant_measure(self._c, self._meas))
        m = self._meas
        return Measurement(m.motor_q, m.motor_q_true, m.motor_v, m.link_q, m.link_v,
                           m.link_acc, m.tip_acc, m.shaft_torque, m.twist)

    def energy(self) -> float:
        e = ffi.new("double *")
        check("srt_plant_energy", lib.srt_plant_energy(self._c, e))
        return float(e[0])


def hd_spring_torque(params: HdArmParams, phi: float) -> float:
    """Link-side spring torque (N*m) of the C catalogue curve at twist phi (rad)."""
    cp = ffi.new("srt_hd_params *")
    for f in fields(params):
        setattr(cp, f.name, getattr(params, f.name))
    return float(lib.srt_hd_spring_torque(cp, float(phi)))
