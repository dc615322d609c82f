"""The one place where CiA 402 object units meet SI units.

Positions (0x6064, 0x607A) are motor-encoder counts, velocity (0x606C) counts/s, both on the
motor side; torques (0x6071, 0x6072, 0x6077, 0x60B2) are per mille of the motor rated torque
0x6076 (which is in mN*m), motor side. The gear ratio 0x6091 converts to the link side.
Rounding to the integer object is to nearest, saturated to the object's type.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from servo_rt.errors import InputError

_I16 = (-(2**15), 2**15 - 1)
_I32 = (-(2**31), 2**31 - 1)


def _sat(x: float, lo_hi: tuple[int, int]) -> int:
    if math.isnan(x):
        raise ValueError("NaN cannot be sent to the drive")
    lo, hi = lo_hi
    if x <= lo:
        return lo
    if x >= hi:
        return hi
    return round(x)


@dataclass(frozen=True)
class Scaling:
    counts_per_rev: int = 4096 * 4          # 0x608F:1 / 0x608F:2, motor encoder increments per motor rev
    gear_ratio: float = 100.0               # 0x6091:1 / 0x6091:2, motor revs per link rev
    rated_torque: float = 1.0               # 0x6076 / 1000, N*m (motor side)

    def __post_init__(self) -> None:
        if self.counts_per_rev <= 0:
            raise InputError(f"counts_per_rev: {self.counts_per_rev} must be > 0")
        if not (self.gear_ratio > 0 and math.isfinite(self.gear_ratio)):
            raise InputError(f"gear_ratio: {self.gear_ratio} must be > 0")
        if not (self.rated_torque > 0 and math.isfinite(self.rated_torque)):
            raise InputError(f"rated_torque: {self.rated_torque} N*m must be > 0")

    @classmethod
    def from_objects(cls, enc_increments: int, enc_revs: int, gear_motor: int, gear_shaft: int,
                     rated_torque_mNm: int) -> Scaling:
        """From the drive's 0x608F:1/2, 0x6091:1/2 and 0x6076."""
        if enc_revs == 0 or gear_shaft == 0:
            raise InputError("0x608F:2 and 0x6091:2 must not be 0")
        if enc_increments % enc_revs:
            raise InputError(f"0x608F: {enc_increments}/{enc_revs} is not a whole count per rev")
        return cls(enc_increments // enc_revs, gear_motor / gear_shaft, rated_torque_mNm / 1000.0)

    @property
    def rad_per_count(self) -> float:
        return 2.0 * math.pi / self.counts_per_rev

    # --- motor position / velocity
    def counts_to_motor_rad(self, counts: int) -> float:
        return counts * self.rad_per_count

    def motor_rad_to_counts(self, rad: float) -> int:
        return _sat(rad / self.rad_per_count, _I32)

    def counts_per_s_to_motor_rad_s(self, cps: int) -> float:
        return cps * self.rad_per_count

    def motor_rad_s_to_counts_per_s(self, rad_s: float) -> int:
        return _sat(rad_s / self.rad_per_count, _I32)

    # --- link side (through the gear)
    def counts_to_link_rad(self, counts: int) -> float:
        return counts * self.rad_per_count / self.gear_ratio

    def link_rad_to_counts(self, rad: float) -> int:
        return _sat(rad * self.gear_ratio / self.rad_per_count, _I32)

    # --- torque, motor side
    def permille_to_torque(self, permille: int) -> float:
        return permille * self.rated_torque / 1000.0

    def torque_to_permille(self, torque_Nm: float) -> int:
        return _sat(torque_Nm * 1000.0 / self.rated_torque, _I16)

    def link_torque_to_permille(self, torque_link_Nm: float) -> int:
        """A link-side torque (what the controller computes) as motor torque per mille."""
        return self.torque_to_permille(torque_link_Nm / self.gear_ratio)

    def permille_to_link_torque(self, permille: int) -> float:
        return self.permille_to_torque(permille) * self.gear_ratio
