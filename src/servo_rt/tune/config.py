"""Settings of the tuning procedure: the ``[tune]`` table of the plant/axis TOML file.

Every position, velocity and torque is on the MOTOR side (rad, rad/s, N*m at the motor
shaft), as the motor encoder and the drive's torque are.  The window is centred on the
position the axis holds when the procedure starts (the working position).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key


def _f(default: float, unit: str, doc: str, rule: str = ">0") -> Any:
    return field(default=default, metadata={"unit": unit, "doc": doc, "rule": rule})


@dataclass(frozen=True)
class TuneConfig:
    """Budgets, excitation and test settings (motor side); see docs/tune.md for the table."""

    # -- safety budgets (item 1): exceeding one stops the procedure within the tick
    window_rad: float = _f(65.0, "rad", "half-width of the position window around the "
                           "working position (motor side)")
    velocity_rad_s: float = _f(40.0, "rad/s", "velocity budget |v| (motor side)")
    torque_nm: float = _f(0.5, "N*m", "torque budget |tau| of the command (motor side)")
    # -- excitation: multisine on a constant-velocity bias
    bias_velocity_rad_s: float = _f(14.0, "rad/s", "constant velocity the multisine rides "
                                    "on (keeps Coulomb friction at one sign)")
    excitation_rms_nm: float = _f(0.004, "N*m", "RMS of the multisine torque")
    f_min_hz: float = _f(3.0, "Hz", "lowest excited line")
    f_max_hz: float = _f(300.0, "Hz", "highest excited line")
    f_corner_hz: float = _f(30.0, "Hz", "below it the line amplitude falls in proportion "
                            "to f (bounded velocity at low frequency)")
    period_samples: int = _f(4096, "samples", "multisine period (4096 = 2.048 s, 0.49 Hz "
                             "lines at 0.5 ms)")
    periods_per_pass: int = _f(4, "-", "periods per constant-velocity pass (the first one "
                               "is discarded as transient); two passes, one each way")
    # -- static friction test
    friction_speeds_rad_s: tuple[float, ...] = (0.25, 0.5, 0.8, 1.2, 1.8, 2.5, 4.0, 7.0,
                                                12.0, 20.0)
    friction_hold_s: float = _f(1.2, "s", "time at each constant speed (the last 2/3 "
                                "averaged)")
    friction_linear_min_rad_s: float = _f(3.5, "rad/s", "speeds from which the per-direction "
                                          "linear fit of torque vs velocity is made")
    # -- the position loop that holds the axis during the tests (soft, below the band)
    hold_kp: float = _f(0.0125, "N*m/rad", "proportional gain of the holding loop")
    hold_ki: float = _f(0.05, "N*m/(rad*s)", "integral gain of the holding loop")
    hold_kd: float = _f(4.0e-4, "N*m*s/rad", "derivative gain of the holding loop")
    friction_kp: float = _f(0.14, "N*m/rad", "proportional gain of the loop during the "
                            "friction test (stiffer: ~10 Hz on the default arm)")
    friction_ki: float = _f(1.0, "N*m/(rad*s)", "integral gain during the friction test")
    friction_kd: float = _f(3.0e-3, "N*m*s/rad", "derivative gain during the friction test")
    # -- controller design
    bandwidth_max_hz: float = _f(20.0, "Hz", "upper bound of the PID bandwidth")
    bandwidth_fraction: float = _f(0.75, "-", "PID bandwidth <= this x the first "
                                   "anti-resonance")
    zeta: float = _f(0.7, "-", "damping ratio of the rigid-body pole placement")
    phase_margin_deg: float = _f(45.0, "deg", "required phase margin")
    gain_margin_db: float = _f(6.0, "dB", "required gain margin")
    i_limit_nm: float = _f(0.3, "N*m", "integral clamp of the designed PID")
    out_limit_nm: float = _f(0.955, "N*m", "output limit of the designed PID (motor peak)")
    # -- offline measurement noise (item 5); the encoder is quantised by the plant model
    noise_torque_nm: float = _f(2.0e-4, "N*m", "RMS noise of the recorded torque", ">=0")
    noise_velocity_rad_s: float = _f(0.02, "rad/s", "RMS noise of the reported velocity",
                                     ">=0")
    noise_link_rad: float = _f(2.0e-6, "rad", "RMS noise of the link encoder (link side; 0 "
                               "and link_encoder = false: none)", ">=0")
    noise_accel_m_s2: float = _f(0.02, "m/s^2", "RMS noise of the tip accelerometer", ">=0")
    link_encoder: bool = True
    accelerometer: bool = True
    dt: float = _f(0.0005, "s", "control period")

    def __post_init__(self) -> None:
        for f in fields(self):
            val = getattr(self, f.name)
            where = f"tune.{f.name}"
            if f.name in ("link_encoder", "accelerometer"):
                if not isinstance(val, bool):
                    raise InputError(f"{where}: must be true or false, got {val!r}")
                continue
            if f.name == "friction_speeds_rad_s":
                if (not isinstance(val, (list, tuple)) or len(val) < 3 or any(
                        isinstance(v, bool) or not isinstance(v, (int, float))
                        or not math.isfinite(v) or v <= 0 for v in val)):
                    raise InputError(f"{where}: must be a list of at least 3 speeds > 0 rad/s, "
                                     f"got {val!r}")
                object.__setattr__(self, f.name, tuple(float(v) for v in val))
                continue
            unit, rule = f.metadata["unit"], f.metadata["rule"]
            if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(
                    val):
                raise InputError(f"{where}: must be a finite number ({unit}), got {val!r}")
            if not (val > 0 if rule == ">0" else val >= 0):
                raise InputError(f"{where}: must be {rule[:-1]} {rule[-1]} {unit}, got {val!r}")
            if f.name in ("period_samples", "periods_per_pass"):
                if int(val) != val or val < 2:
                    raise InputError(f"{where}: must be an integer >= 2, got {val!r}")
                object.__setattr__(self, f.name, int(val))
            else:
                object.__setattr__(self, f.name, float(val))
        if self.f_max_hz <= self.f_min_hz or self.f_max_hz >= 0.5 / self.dt:
            raise InputError(f"tune.f_max_hz: must be above f_min_hz ({self.f_min_hz} Hz) and "
                             f"below the Nyquist frequency {0.5 / self.dt:g} Hz")
        if self.bias_velocity_rad_s >= self.velocity_rad_s:
            raise InputError(f"tune.bias_velocity_rad_s: must be below the velocity budget "
                             f"{self.velocity_rad_s} rad/s")
        if max(self.friction_speeds_rad_s) >= self.velocity_rad_s:
            raise InputError(f"tune.friction_speeds_rad_s: must stay below the velocity "
                             f"budget {self.velocity_rad_s} rad/s")
        if sum(v >= self.friction_linear_min_rad_s for v in self.friction_speeds_rad_s) < 2:
            raise InputError("tune.friction_speeds_rad_s: need at least 2 speeds >= "
                             f"friction_linear_min_rad_s = {self.friction_linear_min_rad_s}")

    @property
    def pass_distance(self) -> float:
        """rad, constant-velocity distance of one excitation pass."""
        return self.bias_velocity_rad_s * self.periods_per_pass * self.period_samples * self.dt

    @classmethod
    def from_table(cls, table: dict[str, Any], where: str) -> TuneConfig:
        names = [f.name for f in fields(cls)]
        for key in table:
            if key not in names:
                raise unknown_key(where, f"tune.{key}", names)
        try:
            return cls(**table)
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}
