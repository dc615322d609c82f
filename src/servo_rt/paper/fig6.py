"""Figs. 6 and 7: Spong's flexible joint with gravity (eq. 17), PID alone on the PVT
trajectory vs PID + fourth-order FF on the septic, identical PID gains.

Feedback is the motor angle (colocated; PID on the link angle of the undamped model
is unstable: the closed loop's s^3 coefficient vanishes).  The FF is eq. (16) from
eq. (13) with J1 = J, J2 = D, b = 0, plus the static gravity term m*g*l*sin(q); with
the motor-side reference the PID compares the motor with q + (D q'' + m*g*l*sin q)/k,
the motor angle that holds the link on q.  Neglected: the gravity part of the
fourth-order term, J*m*g*l/k*(cos(q) q'' - sin(q) q'^2), below 1e-4 N*m here.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from servo_rt.core import Axis, FeedForward, PidParams
from servo_rt.paper.common import peak, pyplot, rms, write_json
from servo_rt.paper.ninepoints import waypoints
from servo_rt.planner import plan_pvt, plan_septic
from servo_rt.plant import Plant, SpongParams
from servo_rt.sim import GravityFF, SimResult, simulate

SETTLE = 2.0  # s simulated after the end of the trajectory

UNITS = {
    "tracking_rms": "rad, link: reference - link angle, whole run",
    "tracking_max": "rad, link (as tracking_rms)",
    "residual_error_rms": "rad, link error after the end of the trajectory (2 s)",
    "residual_error_peak": "rad (as residual_error_rms)",
    "residual_link_acc_rms": "rad/s^2, link angular acceleration after the end (2 s)",
    "final_error": "rad, link error at the end of the run",
    "max_abs_torque": "N*m, motor torque command",
}


def pid_gains(params: SpongParams, bandwidth_hz: float = 4.0, zeta: float = 0.7,
              dt: float = 0.0005) -> PidParams:
    """Rigid-body pole placement on J + D: kp = J w^2, kd = 2 zeta J w, ki = kp w / 10."""
    Jt = params.J + params.D
    w = 2 * math.pi * bandwidth_hz
    kp = Jt * w * w
    return PidParams(kp=kp, ki=kp * w / 10, kd=2 * zeta * Jt * w, d_tau=0.001, i_limit=2.0,
                     out_limit=20.0, dt=dt)


def run(out: Path | None = None, *, params: SpongParams | None = None,
        plots: bool = True) -> dict[str, Any]:
    params = params or SpongParams()
    pid = pid_gains(params)
    wps = waypoints()
    pvt, sep = plan_pvt(wps), plan_septic(wps)
    tm = params.two_mass()
    ff = FeedForward.from_physical(tm.J1, tm.J2, tm.b1, tm.b2, tm.k)
    cases = [
        ("pvt_pid", pvt, None, "load", "paper: PVT + PID"),
        ("septic_ff_pid", sep, ff, "motor",
         "paper: septic + FF (+ gravity) + PID, motor-side reference"),
        ("septic_ff_pid_load_ref", sep, ff, "load",
         "septic + FF (+ gravity) + PID on the raw load reference"),
        ("septic_pid", sep, None, "load", "septic + PID, no FF"),
    ]
    data: dict[str, Any] = {}
    traces: dict[str, SimResult] = {}
    for name, tab, f, mode, note in cases:
        plant = Plant(params, 4)
        axis = Axis(pid, f, ff_enabled=f is not None, ref_mode=mode)
        grav = GravityFF.for_plant(plant) if f is not None else None
        end = tab.t_end
        res = simulate(plant, axis, tab, end + SETTLE, gravity=grav)
        err = res.tracking_error
        after = res.t >= end
        data[name] = {
            "tracking_rms": rms(err), "tracking_max": peak(err),
            "residual_error_rms": rms(err[after]), "residual_error_peak": peak(err[after]),
            "residual_link_acc_rms": rms(res.link_acc[after]),
            "final_error": float(err[-1]), "max_abs_torque": peak(res.tau), "note": note,
        }
        traces[name] = res
    data["units"] = UNITS
    data["setup"] = {"plant": params.as_dict(),
                     "pid": {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd, "d_tau": pid.d_tau,
                             "i_limit": pid.i_limit, "out_limit": pid.out_limit,
                             "dt": pid.dt, "feedback": "motor angle"}}
    if out is not None:
        write_json(Path(out) / "fig6.json", data)
        if plots:
            plt = pyplot()
            fig, axs = plt.subplots(2, 1, figsize=(9, 8), sharex=True)
            for name in ("pvt_pid", "septic_ff_pid"):
                r = traces[name]
                axs[0].plot(r.t, r.link_q, label=f"{name} link", lw=0.9)
                axs[1].plot(r.t, r.tracking_error, label=name, lw=0.9)
            axs[0].plot(traces["septic_ff_pid"].t, traces["septic_ff_pid"].ref[:, 0], "k--",
                        lw=0.6, label="septic reference")
            axs[0].set_ylabel("link angle, rad")
            axs[1].set_ylabel("reference - link, rad")
            axs[1].set_xlabel("t, s")
            for a in axs:
                a.grid(alpha=0.3)
                a.legend()
            axs[0].set_title("Figs. 6/7: flexible joint with gravity (Spong), identical PID")
            fig.tight_layout()
            fig.savefig(Path(out) / "fig6.png", dpi=110)
            plt.close(fig)
    return data
