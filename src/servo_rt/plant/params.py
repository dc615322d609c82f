"""Plant parameter sets (dataclasses) with units, side and source for every field.

Each field carries ``metadata`` = unit, side (motor / link / both), constraint and
the source of its default; :func:`servo_rt.plant.table.defaults_table` renders them
(docs/plant.md is that table).  Construction validates every value and raises
:class:`~servo_rt.errors.InputError` naming the parameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

from servo_rt.errors import InputError

# ---- the default harmonic-drive arm, derived once from its parts (see docs/plant.md) ----
#: rotor of a Yaskawa SGMPH-01 (100 W) servo motor, kg*m^2 (Yaskawa Sigma-II catalogue)
ROTOR_INERTIA = 0.0491e-4
#: wave generator of a size-14 cup-type harmonic drive, kg*m^2 (HD CSF-14 catalogue class)
WAVE_GENERATOR_INERTIA = 0.033e-4
#: small bellows coupling motor <-> wave generator, kg*m^2 (estimate)
COUPLING_INERTIA = 0.010e-4
#: aluminium link: length (m), width x thickness (m), density (kg/m^3)
LINK_LENGTH = 0.45
LINK_SECTION = (0.040, 0.010)
ALUMINIUM_DENSITY = 2700.0
#: payload + accelerometer (3DM-GX1 class) + clamp at the tip, kg
TIP_MASS = 0.65


def _link_inertia() -> float:
    m_bar = ALUMINIUM_DENSITY * LINK_LENGTH * LINK_SECTION[0] * LINK_SECTION[1]
    return m_bar * LINK_LENGTH**2 / 3.0 + TIP_MASS * LINK_LENGTH**2


DEFAULT_J_M = ROTOR_INERTIA + WAVE_GENERATOR_INERTIA + COUPLING_INERTIA
DEFAULT_J_L = _link_inertia()
DEFAULT_K1 = 4700.0
DEFAULT_N = 80.0
#: structural damping ratio of the flexspline, referred to the motor-locked K1 mode
HD_DAMPING_RATIO = 0.02
DEFAULT_C_HD = 2.0 * HD_DAMPING_RATIO * math.sqrt(DEFAULT_K1 * DEFAULT_J_L)


def param(default: float, unit: str, side: str, rule: str, source: str, doc: str) -> Any:
    """A dataclass field with its documentation; rule is one of '>0', '>=0', '>=1', 'any'."""
    return field(default=default, metadata={"unit": unit, "side": side, "rule": rule,
                                            "source": source, "doc": doc})


class _Params:
    """Validation and dict conversion shared by the parameter sets."""

    kind: ClassVar[str]

    def __post_init__(self) -> None:
        for f in fields(self):  # type: ignore[arg-type]
            val = getattr(self, f.name)
            where = f"plant parameter {self.kind}.{f.name}"
            if isinstance(val, bool) or not isinstance(val, (int, float)):
                raise InputError(f"{where}: must be a number ({f.metadata['unit']}), got {val!r}")
            if not math.isfinite(val):
                raise InputError(f"{where}: must be finite, got {val!r}")
            rule = f.metadata["rule"]
            ok = {">0": val > 0, ">=0": val >= 0, ">=1": val >= 1, "any": True}[rule]
            if not ok:
                raise InputError(f"{where}: must be {rule[:-1]} {rule[-1]} "
                                 f"{f.metadata['unit']}, got {val!r}")
            object.__setattr__(self, f.name, float(val))
        self._check_more()

    def _check_more(self) -> None:
        pass

    def as_dict(self) -> dict[str, float]:
        return {f.name: getattr(self, f.name) for f in fields(self)}  # type: ignore[arg-type]

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]  # type: ignore[arg-type]


@dataclass(frozen=True)
class TwoMassParams(_Params):
    """Two-mass-spring model, eq. (13).  Defaults: the harmonic-drive arm's small-torque
    linearisation (K1) reflected to the motor side (J2 = J_l/N^2, k = K1/N^2)."""

    kind: ClassVar[str] = "two_mass"
    J1: float = param(DEFAULT_J_M, "kg*m^2", "motor", ">0",
                      "HdArmParams.J_m", "actuator inertia")
    J2: float = param(DEFAULT_J_L / DEFAULT_N**2, "kg*m^2", "motor (reflected)", ">0",
                      "HdArmParams.J_l / N^2", "load inertia")
    b1: float = param(3.0e-5, "N*m*s/rad", "motor", ">=0",
                      "HdArmParams.b_m", "actuator viscous damping to ground")
    b2: float = param(0.0, "N*m*s/rad", "motor (reflected)", ">=0",
                      "HdArmParams.b_l / N^2", "load viscous damping to ground")
    k: float = param(DEFAULT_K1 / DEFAULT_N**2, "N*m/rad", "motor (reflected)", ">0",
                     "HdArmParams.K1 / N^2", "shaft stiffness")

    @property
    def first_mode(self) -> float:
        """Undamped first (free-free) mode, rad/s: sqrt(k (1/J1 + 1/J2))."""
        return math.sqrt(self.k * (1.0 / self.J1 + 1.0 / self.J2))


@dataclass(frozen=True)
class SpongParams(_Params):
    """Spong's single-link flexible joint with gravity, eq. (17)."""

    kind: ClassVar[str] = "spong"
    D: float = param(0.031, "kg*m^2", "link", ">0",
                     "Ghorbel, Hung & Spong 1989 single-link flexible-joint rig (I)",
                     "link inertia about the joint")
    J: float = param(0.004, "kg*m^2", "motor", ">0",
                     "same rig (J)", "motor rotor inertia")
    mgl: float = param(0.8, "N*m", "link", ">=0",
                       "same rig (MgL)", "gravity moment m*g*l (link mass x g x centre of mass)")
    k: float = param(31.0, "N*m/rad", "joint", ">0",
                     "same rig (K)", "joint stiffness")

    @property
    def first_mode(self) -> float:
        """Undamped free-free mode of the linearisation at q = 0 with mgl = 0, rad/s."""
        return math.sqrt(self.k * (1.0 / self.D + 1.0 / self.J))

    def two_mass(self) -> TwoMassParams:
        """eq. (13) form (gravity dropped): J1 = J, J2 = D, b = 0."""
        return TwoMassParams(J1=self.J, J2=self.D, b1=0.0, b2=0.0, k=self.k)


HD14 = "Harmonic Drive CSF-14, ratio >= 80, catalogue torsional stiffness table"


@dataclass(frozen=True)
class HdArmParams(_Params):
    """Servo motor + harmonic drive + rigid link (see csrc/plant_cdef.h for the equations)."""

    kind: ClassVar[str] = "hd_arm"
    J_m: float = param(DEFAULT_J_M, "kg*m^2", "motor", ">0",
                       "SGMPH-01 rotor 0.0491e-4 + CSF-14 wave generator 0.033e-4 + "
                       "coupling 0.01e-4 (estimate)", "rotor + wave generator + coupling")
    b_m: float = param(3.0e-5, "N*m*s/rad", "motor", ">=0",
                       "estimate: speed-dependent part of the size-14 no-load running torque",
                       "viscous friction")
    tc_m: float = param(0.02, "N*m", "motor", ">=0",
                        "estimate: ~6% of rated 0.318 N*m, gear no-load + motor seals",
                        "Coulomb friction")
    w_c: float = param(1.0, "rad/s", "motor", ">0",
                       "modelling choice (~10 rpm): keeps RK4 stable at 4 sub-steps",
                       "smoothing width of the Coulomb friction (Pade-tanh)")
    tau_max: float = param(0.955, "N*m", "motor", ">0",
                           "SGMPH-01 instantaneous peak torque (rated 0.318)", "torque limit")
    N: float = param(DEFAULT_N, "-", "both", ">=1", "paper (1:80, XB1-50-80)", "gear ratio")
    K1: float = param(DEFAULT_K1, "N*m/rad", "link", ">0", HD14, "stiffness 0..T1")
    K2: float = param(6100.0, "N*m/rad", "link", ">0", HD14, "stiffness T1..T2")
    K3: float = param(7100.0, "N*m/rad", "link", ">0", HD14, "stiffness above T2")
    T1: float = param(2.0, "N*m", "link", ">0", HD14, "first breakpoint torque")
    T2: float = param(6.9, "N*m", "link", ">0", HD14, "second breakpoint torque")
    c_hd: float = param(DEFAULT_C_HD, "N*m*s/rad", "link", ">=0",
                        "2*zeta*sqrt(K1*J_l) with zeta = 0.02 (typical HD structural damping)",
                        "structural damping of the flexspline")
    J_l: float = param(DEFAULT_J_L, "kg*m^2", "link", ">0",
                       "aluminium bar 0.45 m x 40 x 10 mm (0.486 kg, m L^2/3) + 0.65 kg at "
                       "the tip (m r^2)", "link + payload about the joint axis")
    b_l: float = param(0.0, "N*m*s/rad", "link", ">=0",
                       "output cross-roller bearing: negligible", "link viscous friction")
    mgl: float = param(0.0, "N*m", "link", ">=0",
                       "paper: link moves in the horizontal plane", "gravity moment m*g*l")
    r_acc: float = param(LINK_LENGTH, "m", "link", ">=0",
                         "accelerometer at the link tip", "accelerometer radius")
    enc_counts: float = param(65536.0, "counts/rev", "motor", ">=0",
                              "SGMPH-01A1A: 16-bit serial encoder (0 = ideal)",
                              "motor encoder resolution")

    def _check_more(self) -> None:
        if self.T2 < self.T1:
            raise InputError(f"plant parameter hd_arm.T2: must be >= T1 = {self.T1} N*m, "
                             f"got {self.T2}")

    # -- derived quantities -----------------------------------------------------
    def two_mass(self, stiffness: float | None = None) -> TwoMassParams:
        """eq. (13) in motor-side coordinates (theta2 = N * link angle): J2 = J_l/N^2,
        k = K/N^2 with K = K1 unless given, b2 = b_l/N^2.  Coulomb friction, the torque
        limit and the structural damping c_hd have no place in eq. (13) and are dropped."""
        K = self.K1 if stiffness is None else stiffness
        n2 = self.N**2
        return TwoMassParams(J1=self.J_m, J2=self.J_l / n2, b1=self.b_m, b2=self.b_l / n2,
                             k=K / n2)

    @property
    def locked_mode(self) -> float:
        """Link mode with the motor held still, small torques (K1), rad/s."""
        return math.sqrt(self.K1 / self.J_l)

    @property
    def first_mode(self) -> float:
        """Free-free mode at K1, rad/s."""
        return self.two_mass().first_mode

    def twist_at(self, torque: float) -> float:
        """Flexspline twist (rad, link side) at a link-side torque (N*m): catalogue formula."""
        t = abs(torque)
        if t <= self.T1:
            phi = t / self.K1
        elif t <= self.T2:
            phi = self.T1 / self.K1 + (t - self.T1) / self.K2
        else:
            phi = self.T1 / self.K1 + (self.T2 - self.T1) / self.K2 + (t - self.T2) / self.K3
        return math.copysign(phi, torque)


PARAM_CLASSES: dict[str, type[TwoMassParams | SpongParams | HdArmParams]] = {
    "two_mass": TwoMassParams, "spong": SpongParams, "hd_arm": HdArmParams,
}
