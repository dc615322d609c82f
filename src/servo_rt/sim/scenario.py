"""Build a simulation from a description: plant (+TOML), trajectory method, PID, FF."""
from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np

from servo_rt.core import Axis, FeedForward, FrictionFF, PidParams
from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key
from servo_rt.planner import SegmentTable, hermite, plan_pvt, plan_septic, trapezoid_from_times
from servo_rt.plant import HdArmParams, Plant, PlantParams, SpongParams, TwoMassParams
from servo_rt.sim.closedloop import GravityFF, SimResult, simulate

METHODS = ("septic", "nonic", "trapezoid", "zv", "zvd", "nine-septic", "nine-pvt")


def default_pid(params: PlantParams, dt: float = 0.0005) -> PidParams:
    """The gain rule of the paper reproductions (fig9 for the HD arm and two-mass,
    fig6 for Spong's joint): rigid-body pole placement, zeta = 0.7, ki = kp w / 10."""
    if isinstance(params, SpongParams):
        from servo_rt.paper.fig6 import pid_gains as spong_gains

        return spong_gains(params, dt=dt)
    if isinstance(params, HdArmParams):
        from servo_rt.paper.fig9 import pid_gains

        return pid_gains(params, dt=dt)
    J = params.J1 + params.J2
    w = 2 * math.pi * 20.0
    kp = J * w * w
    return PidParams(kp=kp, ki=kp * w / 10, kd=1.4 * J * w, d_tau=0.0005, i_limit=0.3,
                     out_limit=1.0, dt=dt)


def pid_from_table(table: dict[str, Any], where: str, base: PidParams) -> PidParams:
    names = [f.name for f in fields(PidParams)]
    values = {f: getattr(base, f) for f in names}
    if not isinstance(table, dict):
        raise InputError(f"{where}: pid: expected a table, got {table!r}")
    for key, val in table.items():
        if key not in names:
            raise unknown_key(where, f"pid.{key}", names)
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise InputError(f"{where}: pid.{key}: expected a number, got {val!r}")
        values[key] = val
    try:
        return PidParams(**values)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def model_ff(params: PlantParams) -> FeedForward:
    tm = params if isinstance(params, TwoMassParams) else params.two_mass()
    return FeedForward.from_physical(tm.J1, tm.J2, tm.b1, tm.b2, tm.k)


def trajectory(method: str, distance: float, move_time: float, params: PlantParams,
               pid: PidParams) -> SegmentTable:
    if method not in METHODS:
        raise InputError(f"trajectory method {method!r}: one of {', '.join(METHODS)}")
    if method.startswith("nine-"):
        from servo_rt.paper.ninepoints import waypoints

        return plan_septic(waypoints()) if method == "nine-septic" else plan_pvt(waypoints())
    if not (math.isfinite(distance) and distance != 0):
        raise InputError(f"--distance: must be a non-zero number of rad, got {distance!r}")
    if not (math.isfinite(move_time) and move_time > 0):
        raise InputError(f"--time: must be > 0 s, got {move_time!r}")
    if method in ("septic", "nonic"):
        m = 4 if method == "septic" else 5
        c = hermite(move_time, np.zeros(m), np.concatenate([[distance], np.zeros(m - 1)]))
        return SegmentTable.from_rows([(0.0, move_time, list(c), 2 * m - 1, 0)])
    # trapezoid with 1/82 of the time accelerating (the paper's 0.01 s of 0.82 s)
    t_acc = move_time / 82.0
    accel = distance / (t_acc * (move_time - t_acc))
    trap = trapezoid_from_times(0.0, accel, t_acc, move_time - 2 * t_acc, t_acc)
    if method == "trapezoid":
        return trap
    from servo_rt.shaping import shape, zv, zvd

    if isinstance(params, HdArmParams):
        from servo_rt.paper.fig9 import closed_loop_mode

        wn, zeta = closed_loop_mode(params, pid)
    else:
        tm = params if isinstance(params, TwoMassParams) else params.two_mass()
        wn, zeta = tm.first_mode, 0.0
    return shape(trap, zv(wn, zeta) if method == "zv" else zvd(wn, zeta))


def run_scenario(params: PlantParams, *, substeps: int = 4, method: str = "septic",
                 distance: float = 162.0, move_time: float = 0.82, ff: bool = True,
                 ref_mode: str = "load", delay: int = 0, duration: float | None = None,
                 pid: PidParams | None = None, friction: FrictionFF | None = None,
                 feedforward: FeedForward | None = None) -> tuple[SegmentTable, SimResult]:
    """``feedforward``: the fourth-order FF to use (default: from the plant's own model);
    ``friction``: the friction feed-forward (default off)."""
    pid = pid or default_pid(params)
    table = trajectory(method, distance, move_time, params, pid)
    plant = Plant(params, substeps)
    axis = Axis(pid, feedforward or model_ff(params), ff_enabled=ff, ref_mode=ref_mode,
                friction=friction)
    grav = GravityFF.for_plant(plant) if ff else None
    dur = duration if duration is not None else table.t_end + 1.18
    return table, simulate(plant, axis, table, dur, delay=delay, gravity=grav)


def friction_from_table(table: dict[str, Any], where: str) -> FrictionFF:
    """[friction] of a sim config: enabled, tau_c (N*m), v_eps (rad/s), b (N*m*s/rad)."""
    names = [f.name for f in fields(FrictionFF)]
    for key in table:
        if key not in names:
            raise unknown_key(where, f"friction.{key}", names)
    try:
        return FrictionFF(**table)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


FF_KEYS = ("J1", "J2", "b1", "b2", "k")


def feedforward_from_table(table: dict[str, Any], where: str,
                           params: PlantParams) -> FeedForward:
    """[feedforward] of a sim config: the two-mass model J1, J2, b1, b2, k (motor side for
    the HD arm); missing keys take the plant's own values."""
    tm = params if isinstance(params, TwoMassParams) else params.two_mass()
    values = {k: getattr(tm, k) for k in FF_KEYS}
    for key, val in table.items():
        if key not in FF_KEYS:
            raise InputError(f"{where} [feedforward]: unknown key {key!r} (valid: "
                             f"{', '.join(FF_KEYS)})")
        values[key] = val
    try:
        return FeedForward.from_physical(**values)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None
