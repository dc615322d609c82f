"""Scaling: hand-computed conversions (16384 counts/rev, gear 100, rated torque 1.2 N*m)."""
from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from servo_rt.cia402.units import Scaling
from servo_rt.errors import InputError

SC = Scaling.from_objects(16384, 1, 100, 1, 1200)


def test_from_objects() -> None:
    assert SC == Scaling(16384, 100.0, 1.2)
    assert Scaling.from_objects(32768, 2, 50, 1, 1000).counts_per_rev == 16384


def test_positions() -> None:
    assert SC.counts_to_motor_rad(4096) == pytest.approx(math.pi / 2)
    assert SC.motor_rad_to_counts(math.pi) == 8192
    assert SC.counts_to_link_rad(16384 * 100) == pytest.approx(2 * math.pi)   # one link turn
    assert SC.link_rad_to_counts(2 * math.pi / 100) == 16384
    assert SC.motor_rad_s_to_counts_per_s(2 * math.pi) == 16384


def test_torque_per_mille() -> None:
    assert SC.torque_to_permille(0.3) == 250
    assert SC.permille_to_torque(-500) == pytest.approx(-0.6)
    assert SC.link_torque_to_permille(30.0) == 250        # 30 N*m at the link = 0.3 at the motor
    assert SC.permille_to_link_torque(1000) == pytest.approx(120.0)


def test_saturation_and_nan() -> None:
    assert SC.torque_to_permille(1e9) == 32767
    assert SC.torque_to_permille(-1e9) == -32768
    assert SC.motor_rad_to_counts(1e12) == 2**31 - 1
    with pytest.raises(ValueError):
        SC.torque_to_permille(math.nan)


def test_bad_scaling() -> None:
    with pytest.raises(InputError, match="gear_ratio"):
        Scaling(16384, 0.0, 1.0)
    with pytest.raises(InputError, match="0x608F"):
        Scaling.from_objects(1000, 3, 1, 1, 1)


@given(st.integers(-(2**31), 2**31 - 1))
def test_counts_round_trip(c: int) -> None:
    assert SC.motor_rad_to_counts(SC.counts_to_motor_rad(c)) == c
