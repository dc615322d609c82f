"""Friction feed-forward in the C tick: off by default, tau_c*tanh(v/v_eps) + b*v when on."""
from __future__ import annotations

import math

import numpy as np
import pytest

from servo_rt.core import Axis, FeedForward, FrictionFF, PidParams
from servo_rt.core.ffi import ffi, lib
from servo_rt.errors import InputError
from servo_rt.planner import SegmentTable, hermite


def _ramp_axis(friction: FrictionFF | None, ff: FeedForward | None = None) -> Axis:
    # q = 2 + 3 t + 0.5 t^2 for 1 s: v = 3 + t, a = 1, j = 0
    ax = Axis(PidParams(kp=0.0), ff, ff_enabled=ff is not None, q0=2.0, friction=friction)
    c = hermite(1.0, np.array([2.0, 3.0, 1.0]), np.array([5.5, 4.0, 1.0]))
    ax.push(SegmentTable.from_rows([(0.0, 1.0, list(c), 5, 0)]))
    return ax


def test_friction_is_off_by_default_and_the_tick_unchanged() -> None:
    a, b = _ramp_axis(None), _ramp_axis(FrictionFF(enabled=False, tau_c=0.1, v_eps=0.5, b=0.01))
    for t in (0.0, 0.3, 0.7):
        ra, rb = a.tick(t, 2.0), b.tick(t, 2.0)
        assert ra.tau == rb.tau == 0.0 and ra.tau_fric == 0.0


def test_friction_torque_is_coulomb_tanh_plus_viscous_of_the_reference_velocity() -> None:
    fr = FrictionFF(enabled=True, tau_c=0.02, v_eps=2.0, b=3e-4)
    ax = _ramp_axis(fr)
    for t in (0.0, 0.25, 0.5):
        r = ax.tick(t, 2.0)
        v = r.ref[1]
        want = 0.02 * math.tanh(v / 2.0) + 3e-4 * v
        assert r.tau_fric == pytest.approx(want, rel=1e-12)
        assert r.tau == pytest.approx(want, rel=1e-12)  # kp = 0: the command is the FF
    assert float(fr.torque(3.0)) == pytest.approx(0.02 * math.tanh(1.5) + 9e-4)


def test_friction_uses_the_motor_velocity_of_the_two_mass_model() -> None:
    ff = FeedForward.from_physical(1e-5, 2e-5, 0.0, 1e-4, 0.5)
    fr = FrictionFF(enabled=True, tau_c=0.0, v_eps=1.0, b=1.0)   # tau_fric = v_motor
    r = _ramp_axis(fr, ff).tick(0.5, 2.0)
    r2, r1 = ff.motor_shift
    assert r.tau_fric == pytest.approx(r.ref[1] + r2 * r.ref[3] + r1 * r.ref[2], rel=1e-12)
    assert r.tau_ff == pytest.approx(float(ff.torque(np.array(r.ref))) + r.tau_fric, rel=1e-12)


def test_set_friction_switches_it_on_and_off() -> None:
    ax = _ramp_axis(None)
    ax.set_friction(FrictionFF(enabled=True, tau_c=0.05, v_eps=1.0))
    assert ax.tick(0.1, 2.0).tau_fric == pytest.approx(0.05 * math.tanh(3.1), rel=1e-12)
    ax.set_friction(FrictionFF())
    assert ax.tick(0.2, 2.0).tau_fric == 0.0


@pytest.mark.parametrize("kw", [{"tau_c": -1.0}, {"v_eps": 0.0}, {"b": -1e-3},
                                {"tau_c": math.nan}, {"enabled": 1}])
def test_bad_friction_parameters_are_input_errors(kw: dict) -> None:
    with pytest.raises(InputError, match="friction"):
        FrictionFF(**kw)


def test_the_c_setter_refuses_bad_values_and_keeps_the_old_ones() -> None:
    ax = _ramp_axis(FrictionFF(enabled=True, tau_c=0.01))
    f = ffi.new("srt_friction *", {"enabled": 1, "tau_c": 0.1, "v_eps": -1.0, "b": 0.0})
    assert lib.srt_axis_set_friction(ax.cdata, f) == lib.SRT_E_ARG
    f.v_eps, f.enabled = 1.0, 2
    assert lib.srt_axis_set_friction(ax.cdata, f) == lib.SRT_E_ARG
    assert lib.srt_axis_set_friction(ffi.NULL, f) == lib.SRT_E_ARG
    assert ax.cdata.fric.tau_c == 0.01
