"""The whole tuning run: measure (phases), identify, design."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from servo_rt.core import FeedForward, FrictionFF
from servo_rt.plant import HdArmParams
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.design import PidDesign, design_pid, feedforward, friction_ff
from servo_rt.tune.excite import MeasurementSource, OfflineSource
from servo_rt.tune.identify import (
    Frf,
    FrictionFit,
    ModelFit,
    estimate_frf,
    fit_friction,
    fit_two_mass,
)
from servo_rt.tune.model import TwoMass
from servo_rt.tune.phases import Measurements, Progress, hold_loop, run_phases


@dataclass(frozen=True)
class TuneResult:
    cfg: TuneConfig
    meas: Measurements
    frf: Frf
    fit: ModelFit
    friction: FrictionFit
    design: PidDesign
    ff: FeedForward
    ff_values: dict[str, float]
    friction_ff: FrictionFF
    truth: dict[str, Any] | None = None   # offline: the simulated arm's own values


def identify_and_design(meas: Measurements, cfg: TuneConfig, gear_ratio: float,
                        r_acc: float | None, progress: Progress | None = None,
                        truth: dict[str, Any] | None = None) -> TuneResult:
    say = progress or (lambda _m: None)
    frf = estimate_frf(meas, cfg.dt, gear_ratio, r_acc)
    fit = fit_two_mass(frf)
    d = fit.derived
    say(f"tune: two-mass fit on {fit.n_lines} lines ({', '.join(fit.channels)}): "
        f"J1+J2 = {d['J_total'].value:.4g} kg*m^2, k = {fit.params['k'].value:.4g} N*m/rad, "
        f"resonance {d['resonance_hz'].value:.4g} Hz, anti-resonance "
        f"{d['antiresonance_hz'].value:.4g} Hz (motor side)")
    fr = fit_friction(meas.friction, cfg.friction_linear_min_rad_s)
    say(f"tune: friction tau_c = {fr.tau_c.value:.4g} N*m, b = {fr.b.value:.3g} N*m*s/rad, "
        f"v_eps = {fr.v_eps:.3g} rad/s")
    des = design_pid(fit.model, cfg)
    m = des.margins
    say(f"tune: PID at {des.bandwidth_hz:.3g} Hz: PM {m.phase_margin_deg:.1f} deg, "
        f"GM {m.gain_margin_db:.1f} dB (0.5 ms delay included)")
    ff, ffv = feedforward(fit.model, fr)
    return TuneResult(cfg, meas, frf, fit, fr, des, ff, ffv, friction_ff(fr), truth)


def truth_of(params: HdArmParams) -> dict[str, Any]:
    tm = TwoMass.from_hd_arm(params)
    return {"two_mass_motor_side": tm.as_dict(), "J_total": tm.J_total,
            "resonance_hz": tm.resonance()[0], "resonance_undamped_hz": tm.resonance_undamped_hz,
            "antiresonance_hz": tm.antiresonance()[0], "tau_c": params.tc_m, "b_m": params.b_m,
            "w_c": params.w_c, "plant": params.as_dict()}


def run_offline(params: HdArmParams, cfg: TuneConfig, *, seed: int = 0, substeps: int = 4,
                tau_quantum: float = 0.318e-3, progress: Progress | None = None) -> TuneResult:
    """``servo-rt tune --sim``: the procedure on the offline simulator."""
    src = OfflineSource(params, cfg, hold_loop(cfg), substeps=substeps, seed=seed,
                        tau_quantum=tau_quantum)
    return run_source(src, cfg, params.N, params.r_acc, progress, truth_of(params))


def run_source(source: MeasurementSource, cfg: TuneConfig, gear_ratio: float,
               r_acc: float | None, progress: Progress | None = None,
               truth: dict[str, Any] | None = None) -> TuneResult:
    meas = run_phases(source, cfg, progress)
    return identify_and_design(meas, cfg, gear_ratio, r_acc, progress, truth)
