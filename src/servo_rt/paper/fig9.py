"""Fig. 9: the harmonic-drive arm, trapezoid + PID vs septic + fourth-order FF + PID,
with the beyond-the-paper rows (input shaping, motor-side reference, 9th degree,
model vs trial-and-error FF).

Coordinates: the reference is the motor-side angle (162 rad = 2.025 rad at the link
through N = 80).  The FF works on eq. (13) in motor-side coordinates, theta1 = motor
angle, theta2 = N * link angle: J1 = J_m, J2 = J_l / N^2, k = K1 / N^2, b1 = b_m,
b2 = b_l / N^2 (reflecting an inertia, stiffness or damping through the gear divides it
by N^2).  The torque is the motor torque in N*m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.core import Axis, FeedForward, FrictionFF, PidParams
from servo_rt.drive.loops import DriveLoopGains, DriveScaling, run_drive_loops
from servo_rt.paper.common import max_ff_step, peak, pyplot, rms, write_json
from servo_rt.planner import SegmentTable, from_paper_u, hermite, trapezoid_from_times
from servo_rt.plant import HdArmParams, Plant
from servo_rt.shaping import Shaper, shape, zv, zvd
from servo_rt.sim import SimResult, simulate

DISTANCE = 162.0          # rad, motor side
MOVE_TIME = 0.82          # s
RESIDUAL_SPAN = 1.18      # s: the paper's window 0.82 s .. 2 s
#: the paper's septic, coefficients of u^0..u^7 (u runs 1 -> 0)
PAPER_SEPTIC_U = (162.0, 0.0, 0.0, 0.0, -5670.0, 13608.0, -11340.0, 3240.0)
#: the paper's trial-and-error feed-forward
PAPER_FF = {"a4": 1e-4, "a3": 0.0, "a2": 0.1, "a1": 0.0}

UNITS = {
    "tracking_rms": "rad, motor side: reference - N * link angle, over the whole run",
    "tracking_max": "rad, motor side (as tracking_rms)",
    "motor_error_rms": "rad, motor side: reference - motor angle, over the whole run",
    "residual_accel_rms": "m/s^2, link-tip tangential acceleration from the end of the "
                          "move for 1.18 s (0.82 s .. 2 s for the unshaped moves)",
    "residual_accel_peak": "m/s^2 (as residual_accel_rms)",
    "max_abs_torque": "N*m, motor torque command",
    "move_time": "s, duration of the reference",
    "added_move_time": "s, move_time - 0.82 s",
    "ff_step_max": "N*m, largest feed-forward torque jump at a knot (start and end included)",
    "residual_ratio": "trapezoid_pid residual_accel_rms / this method's",
    "drive_vff": "CSP rows: 1 if the reference velocity goes to the drive through 0x60B1",
    "drive_kp": "N*m/rad, motor side: the drive's position stiffness 0x2012:1",
    "drive_kd": "N*m*s/rad, motor side: the drive's velocity loop gain 0x2012:2",
    "drive_tn": "s: the drive's velocity loop integral time 0x2012:3",
}


def pid_gains(params: HdArmParams, bandwidth_hz: float = 20.0, zeta: float = 0.7,
              dt: float = 0.0005) -> PidParams:
    """Rigid-body pole placement on the motor-side inertia J = J_m + J_l/N^2:
    kp = J w^2, kd = 2 zeta J w, ki = kp w / 10 (w = 2 pi bandwidth); derivative filter
    0.5 ms, integral clamp 0.3 N*m, output limit = the motor's peak torque."""
    J = params.J_m + params.J_l / params.N**2
    w = 2 * math.pi * bandwidth_hz
    kp = J * w * w
    return PidParams(kp=kp, ki=kp * w / 10, kd=2 * zeta * J * w, d_tau=0.0005, i_limit=0.3,
                     out_limit=params.tau_max, dt=dt)


def closed_loop_mode(params: HdArmParams, pid: PidParams) -> tuple[float, float]:
    """(w_n rad/s, zeta) of the least damped oscillatory pole of the linearised loop:
    stiffness K1, viscous friction only (Coulomb friction has no linearisation),
    continuous-time PID with an ideal derivative."""
    N, K, c, Jm, Jl = params.N, params.K1, params.c_hd, params.J_m, params.J_l
    bm = params.b_m + pid.kd
    A = np.zeros((5, 5))  # thm, wm, thl, wl, integral of thm
    A[0, 1] = A[2, 3] = A[4, 0] = 1.0
    A[1] = [(-pid.kp - K / N**2) / Jm, (-bm - c / N**2) / Jm, K / N / Jm, c / N / Jm,
            -pid.ki / Jm]
    A[3] = [K / N / Jl, c / N / Jl, -K / Jl, -(c + params.b_l) / Jl, 0.0]
    ev = [e for e in np.linalg.eigvals(A) if e.imag > 1e-6]
    e = min(ev, key=lambda z: -z.real / abs(z))
    return float(abs(e)), float(-e.real / abs(e))


def septic_table() -> SegmentTable:
    return SegmentTable.from_rows([(0.0, MOVE_TIME, list(from_paper_u(PAPER_SEPTIC_U)), 7, 0)])


def nonic_table() -> SegmentTable:
    """Snap-continuous variant: 9th degree, v = a = j = s = 0 at both ends."""
    c = hermite(MOVE_TIME, np.zeros(5), np.array([DISTANCE, 0.0, 0.0, 0.0, 0.0]))
    return SegmentTable.from_rows([(0.0, MOVE_TIME, list(c), 9, 0)])


def trapezoid_table() -> SegmentTable:
    return trapezoid_from_times(0.0, 20000.0, 0.01, 0.8, 0.01)


def model_ff(params: HdArmParams) -> FeedForward:
    tm = params.two_mass()
    return FeedForward.from_physical(tm.J1, tm.J2, tm.b1, tm.b2, tm.k)


def paper_ff(params: HdArmParams) -> FeedForward:
    """The paper's trial-and-error values a4 = 1e-4, a3 = 0, a2 = 0.1, a1 = 0 are in the
    units of the paper's DSP controller, not SI: taken literally (k = 1) the a2 term alone
    asks 0.1 N*m*s^2/rad * 1810 rad/s^2 = 181 N*m of a 0.955 N*m motor.  What carries
    over is their shape: a4/a2 = 1e-3 s^2 (as if the mode were at 1/sqrt(1e-3) rad/s =
    5.0 Hz) and a3 = a1 = 0.  We keep that shape and scale a2/k to this arm's inertia
    J_m + J_l/N^2."""
    tm = params.two_mass()
    scale = (tm.J1 + tm.J2) / PAPER_FF["a2"]
    return FeedForward.from_gains(PAPER_FF["a4"] * scale, PAPER_FF["a3"] * scale,
                                  PAPER_FF["a2"] * scale, PAPER_FF["a1"] * scale, 1.0)


@dataclass
class Method:
    name: str
    table: SegmentTable
    ff: FeedForward | None
    ref_mode: str = "load"
    note: str = ""
    shaper: Shaper | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def methods(params: HdArmParams, pid: PidParams) -> list[Method]:
    wn, zeta = closed_loop_mode(params, pid)
    trap = trapezoid_table()
    sep = septic_table()
    non = nonic_table()
    mff = model_ff(params)
    s_zv, s_zvd = zv(wn, zeta), zvd(wn, zeta)
    mode = {"shaper_mode_hz": wn / (2 * math.pi), "shaper_zeta": zeta}
    return [
        Method("trapezoid_pid", trap, None, note="paper: trapezoid + PID"),
        Method("septic_ff_pid", sep, mff,
               note="paper: septic + fourth-order FF (model parameters) + PID"),
        Method("septic_pid", sep, None, note="septic + PID, no FF"),
        Method("zv_trapezoid_pid", shape(trap, s_zv), None, shaper=s_zv, extra=mode,
               note="ZV-shaped trapezoid + PID (closed-loop first mode)"),
        Method("zvd_trapezoid_pid", shape(trap, s_zvd), None, shaper=s_zvd, extra=mode,
               note="ZVD-shaped trapezoid + PID (closed-loop first mode)"),
        Method("septic_ff_pid_motor_ref", sep, mff, ref_mode="motor",
               note="septic + FF + PID on theta1_ref = theta2 + (J2 theta2'' + b2 theta2')/k"),
        Method("nonic_ff_pid", non, mff, note="9th degree (snap-continuous) + FF + PID"),
        Method("nonic_ff_pid_motor_ref", non, mff, ref_mode="motor",
               note="9th degree + FF + PID on the motor-side reference"),
        Method("septic_ff_paper_pid", sep, paper_ff(params),
               note="septic + the paper's trial-and-error FF shape (a4/a2 = 1e-3 s^2, "
                    "a3 = a1 = 0), a2 scaled to this arm's inertia + PID"),
    ]


def run_method(m: Method, params: HdArmParams, pid: PidParams, *, delay: int = 0,
               substeps: int = 4, friction: FrictionFF | None = None
               ) -> tuple[SimResult, dict[str, float]]:
    """``friction``: the friction feed-forward of the axis (default off)."""
    move = m.table.t_end - m.table.t_start
    duration = move + RESIDUAL_SPAN
    plant = Plant(params, substeps)
    axis = Axis(pid, m.ff, ff_enabled=m.ff is not None, ref_mode=m.ref_mode, friction=friction)
    res = simulate(plant, axis, m.table, duration, delay=delay)
    return res, method_metrics(m, res.t, res.ref[:, 0], res.load_q, res.motor_q, res.tip_acc,
                               res.tau)


def method_metrics(m: Method, t: np.ndarray, ref_q: np.ndarray, load_q: np.ndarray,
                   motor_q: np.ndarray, tip_acc: np.ndarray, tau: np.ndarray
                   ) -> dict[str, Any]:
    """The metrics of one run (UNITS): reference and load in motor-side rad."""
    move = m.table.t_end - m.table.t_start
    window = t >= move - 1e-12
    err = ref_q - load_q
    metrics: dict[str, Any] = {
        "tracking_rms": rms(err),
        "tracking_max": peak(err),
        "motor_error_rms": rms(ref_q - motor_q),
        "residual_accel_rms": rms(tip_acc[window]),
        "residual_accel_peak": peak(tip_acc[window]),
        "max_abs_torque": peak(tau),
        "move_time": move,
        "added_move_time": move - MOVE_TIME,
    }
    if m.ff is not None:
        metrics["ff_step_max"] = max_ff_step(m.table, m.ff)
    metrics.update(m.extra)
    metrics["note"] = m.note
    return metrics


# ---------------------------------------------------------------------------- loops in the drive
#: the CiA 402 objects of the simulated drive of the demo (servo_rt/data/plant-sim.toml):
#: 65536 counts per motor revolution, rated torque 0.318 N*m, 0x6072 = 3003 per mille
CSP_SCALING = DriveScaling(65536, 0.318, 3003)
#: the CSP rows, against the CST row of the same trajectory and feed-forward
CSP_VERSUS = {"csp_trapezoid": "trapezoid_pid", "csp_trapezoid_vff": "trapezoid_pid",
              "csp_septic": "septic_pid", "csp_septic_vff": "septic_pid",
              "csp_septic_ff": "septic_ff_pid_motor_ref"}


def drive_gains(params: HdArmParams, bandwidth_hz: float = 20.0) -> DriveLoopGains:
    """The drive's loops tuned by fig9's PID rule (pid_gains) on J = J_m + J_l/N^2: the same
    stiffness kp, damping kd and integral kp / Tn = ki."""
    return DriveLoopGains.pole_placement(params.J_m + params.J_l / params.N**2, bandwidth_hz)


def csp_methods(params: HdArmParams) -> list[Method]:
    """Mode CSP: the drive closes position and velocity (DriveLoopGains) on its motor encoder;
    servo-rt sends the position target (0x607A) and, where said, the reference velocity
    through 0x60B1 and the fourth-order feed-forward through 0x60B2. With the feed-forward the
    target is the motor angle consistent with the load reference (theta2 + r2 theta2'' +
    r1 theta2', the motor-side reference), as the drive's loop is on the motor."""
    mff = model_ff(params)
    sep = septic_table()
    return [
        Method("csp_trapezoid", trapezoid_table(), None, extra={"drive_vff": 0.0},
               note="CSP: trapezoid, the drive's P/PI loops, no offsets"),
        Method("csp_trapezoid_vff", trapezoid_table(), None, extra={"drive_vff": 1.0},
               note="CSP: trapezoid + reference velocity through 0x60B1"),
        Method("csp_septic", sep, None, extra={"drive_vff": 0.0},
               note="CSP: septic, the drive's loops, no offsets"),
        Method("csp_septic_vff", sep, None, extra={"drive_vff": 1.0},
               note="CSP: septic + reference velocity through 0x60B1"),
        Method("csp_septic_ff", sep, mff, ref_mode="motor", extra={"drive_vff": 1.0},
               note="CSP: septic + 4th-order FF through 0x60B2 + velocity through 0x60B1, "
                    "motor-side reference in 0x607A"),
    ]


def run_csp_method(m: Method, params: HdArmParams, gains: DriveLoopGains, *,
                   substeps: int = 4, dt: float = 0.0005
                   ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """One CSP row: the master's targets per period, the drive's loops (servo_rt.drive.loops,
    the C function of the drive cycle), the HD arm. No actuation delay: the loops close in
    the drive, and the master sends each target for the SYNC at which the drive applies it
    (fig9 --delay is the CST rows' CAN round trip)."""
    move = m.table.t_end - m.table.t_start
    n = round((move + RESIDUAL_SPAN) / dt)
    t = np.arange(n) * dt
    ref = m.table.evaluate(t, order=4)
    q, v = ref[:, 0].copy(), ref[:, 1].copy()
    tau_ff = np.zeros(n)
    if m.ff is not None:
        tau_ff = m.ff.torque(ref)
    if m.ref_mode == "motor" and m.ff is not None:
        r2, r1 = m.ff.motor_shift
        q += r2 * ref[:, 2] + r1 * ref[:, 1]
        v += r2 * ref[:, 3] + r1 * ref[:, 2]
    v *= float(m.extra.get("drive_vff", 0.0))
    plant = Plant(params, substeps)
    run = run_drive_loops(plant, 8, gains, CSP_SCALING, dt, q, v, tau_ff)
    load_q = run.link_q * plant.link_scale
    metrics = method_metrics(m, t, ref[:, 0], load_q, run.motor_q, run.tip_acc, run.tau)
    metrics["drive_kp"], metrics["drive_kd"], metrics["drive_tn"] = gains.kp, gains.kd, gains.tn
    return {"t": t, "tip_acc": run.tip_acc, "tracking_error": ref[:, 0] - load_q}, metrics


def run(out: Path | None = None, *, params: HdArmParams | None = None,
        delay: int = 0, bandwidth_hz: float = 20.0, plots: bool = True) -> dict[str, Any]:
    params = params or HdArmParams()
    pid = pid_gains(params, bandwidth_hz)
    results: dict[str, Any] = {}
    traces: dict[str, SimResult] = {}
    for m in methods(params, pid):
        res, metrics = run_method(m, params, pid, delay=delay)
        results[m.name] = metrics
        traces[m.name] = res
    gains = drive_gains(params, bandwidth_hz)
    for m in csp_methods(params):
        _, metrics = run_csp_method(m, params, gains)
        results[m.name] = metrics
    base = results["trapezoid_pid"]["residual_accel_rms"]
    for met in results.values():
        met["residual_ratio"] = base / met["residual_accel_rms"] if met[
            "residual_accel_rms"] > 0 else math.inf
    wn, zeta = closed_loop_mode(params, pid)
    tm = params.two_mass()
    data: dict[str, Any] = dict(results)
    data["units"] = UNITS
    data["setup"] = {
        "plant": params.as_dict(),
        "pid": {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd, "d_tau": pid.d_tau,
                "i_limit": pid.i_limit, "out_limit": pid.out_limit, "dt": pid.dt,
                "rule": f"rigid-body pole placement at {bandwidth_hz} Hz, zeta 0.7, "
                        "ki = kp w / 10; identical for every method"},
        "ff_model_motor_side": {"J1": tm.J1, "J2": tm.J2, "b1": tm.b1, "b2": tm.b2, "k": tm.k},
        "delay_periods": delay,
        "drive_loops": {"kp": gains.kp, "kd": gains.kd, "tn": gains.tn,
                        "rule": "CSP rows: the drive's cascade (csrc/dloop.c) with fig9's PID "
                                "rule: kp = J w^2 (N*m/rad), kd = 2 zeta J w (N*m*s/rad), "
                                "Tn = 10 / w (s); targets in counts of 65536/rev, offsets in "
                                "counts/s and per mille of 0.318 N*m",
                        "versus": CSP_VERSUS},
        "closed_loop_mode_hz": wn / (2 * math.pi),
        "closed_loop_mode_zeta": zeta,
        "locked_motor_mode_hz": params.locked_mode / (2 * math.pi),
        "free_free_mode_hz": params.first_mode / (2 * math.pi),
    }
    if out is not None:
        out = Path(out)
        write_json(out / "fig9.json", data)
        if plots:
            plot(traces, out / "fig9.png")
    return data


def plot(traces: dict[str, SimResult], path: Path) -> None:
    plt = pyplot()
    fig, axs = plt.subplots(3, 1, figsize=(10, 10))
    for name in ("trapezoid_pid", "zvd_trapezoid_pid", "septic_ff_pid"):
        r = traces[name]
        axs[0].plot(r.t, r.tip_acc, label=name, lw=0.8)
        axs[1].plot(r.t, r.tracking_error, label=name, lw=0.8)
    r = traces["septic_ff_pid"]
    axs[2].plot(r.t, r.tip_acc, lw=0.8, color="C2")
    axs[0].set_ylabel("tip acceleration, m/s^2")
    axs[1].set_ylabel("ref - N*link, rad (motor side)")
    axs[2].set_ylabel("septic+FF+PID tip acc., m/s^2")
    axs[2].set_xlabel("t, s")
    for a in axs:
        a.axvline(MOVE_TIME, color="k", lw=0.5, ls="--")
        a.grid(alpha=0.3)
    axs[0].legend()
    axs[0].set_title("Fig. 9: harmonic-drive arm, residual vibration after 0.82 s")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
