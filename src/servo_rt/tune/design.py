"""Controller design on the identified model: PID by rigid-body pole placement below the
anti-resonance, margins of the sampled loop with the drive's one-period delay, the
fourth-order and the friction feed-forward.

Rule (docs/tune.md): bandwidth f_bw = min(bandwidth_max_hz, bandwidth_fraction * f_a) with
f_a the first anti-resonance; w = 2 pi f_bw, J = J1 + J2 (motor side);
kp = J w^2, kd = 2 zeta J w, ki = kp w / 10, derivative filter d_tau = one period (the
rule of servo-rt paper fig9).  The margins are those of the loop as the C tick and the
drive run it: L(z) = C(z) z^-1 P(z), C(z) the discrete PID of csrc/control.c (forward
integral, filtered backward-difference derivative), z^-1 the torque latched at the next
SYNC, P(z) the zero-order-hold sampled model (torque -> motor encoder).  While the phase
margin is below phase_margin_deg, the gain margin below gain_margin_db or a closed-loop
pole outside the unit circle, f_bw is lowered by 10 % (at most 30 times).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import ss2tf

from servo_rt.core import FeedForward, FrictionFF, PidParams
from servo_rt.errors import ServoRtError
from servo_rt.tune.config import TuneConfig
from servo_rt.tune.identify import FrictionFit
from servo_rt.tune.model import TwoMass


class DesignError(ServoRtError):
    """No gains of the rule meet the margins."""


def rigid_pid(J: float, bandwidth_hz: float, zeta: float, cfg: TuneConfig) -> PidParams:
    w = 2 * math.pi * bandwidth_hz
    kp = J * w * w
    return PidParams(kp=kp, ki=kp * w / 10, kd=2 * zeta * J * w, d_tau=cfg.dt,
                     i_limit=cfg.i_limit_nm, out_limit=cfg.out_limit_nm, dt=cfg.dt)


def pid_polys(pid: PidParams) -> tuple[np.ndarray, np.ndarray]:
    """(numerator, denominator) of C(z) in descending powers of z (csrc/control.c)."""
    dt = pid.dt
    alpha = dt / (pid.d_tau + dt)
    beta = 1.0 - alpha
    num = (pid.kp * np.polymul([1, -1], [1, -beta])
           + pid.ki * dt * np.polymul([1, 0], [1, -beta])
           + pid.kd * alpha / dt * np.polymul([1, -1], [1, -1]))
    den = np.polymul([1, -1], [1, -beta])
    return num, den


def loop_frf(model: TwoMass, pid: PidParams, f: np.ndarray, delay: int = 1) -> np.ndarray:
    z = np.exp(1j * 2 * np.pi * f * pid.dt)
    num, den = pid_polys(pid)
    c = np.polyval(num, z) / np.polyval(den, z)
    return c * z ** (-delay) * model.frf(f, pid.dt, ("motor",))["motor"]


def closed_loop_poles(model: TwoMass, pid: PidParams, delay: int = 1) -> np.ndarray:
    """Roots of z^delay Dp Dc + Np Nc (the sampled loop with the delay)."""
    Ad, Bd = model.discrete(pid.dt)
    Np, Dp = ss2tf(Ad, Bd[:, None], np.array([[1.0, 0.0, 0.0, 0.0]]), np.zeros((1, 1)))
    Np = np.trim_zeros(np.real(Np[0]), "f")
    Nc, Dc = pid_polys(pid)
    lhs = np.polymul(np.polymul(Dp, Dc), np.concatenate([[1.0], np.zeros(delay)]))
    return np.roots(np.polyadd(lhs, np.polymul(Np, Nc)))


@dataclass(frozen=True)
class Margins:
    phase_margin_deg: float
    phase_crossover_hz: float      # where |L| = 1 (the worst one)
    gain_margin_db: float
    gain_crossover_hz: float       # where the phase is -180 deg and |L| < 1 (the worst)
    gain_reduction_margin_db: float  # at -180 deg crossings with |L| > 1 (integral action)
    max_pole_radius: float         # of the closed loop, < 1: stable
    delay_periods: int

    @property
    def stable(self) -> bool:
        return self.max_pole_radius < 1.0

    def as_dict(self) -> dict[str, float | int | bool]:
        return {"phase_margin_deg": self.phase_margin_deg,
                "phase_margin_at_hz": self.phase_crossover_hz,
                "gain_margin_db": self.gain_margin_db, "gain_margin_at_hz": self.gain_crossover_hz,
                "gain_reduction_margin_db": self.gain_reduction_margin_db,
                "max_closed_loop_pole_radius": self.max_pole_radius,
                "delay_periods": self.delay_periods, "stable": self.stable}


def margins(model: TwoMass, pid: PidParams, delay: int = 1) -> Margins:
    nyq = 0.5 / pid.dt
    f = np.geomspace(0.01, 0.9999 * nyq, 40000)
    L = loop_frf(model, pid, f, delay)
    mag = np.abs(L)
    pm, f_pm = math.inf, math.nan
    cross = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    for i in cross:
        # interpolate in log |L|
        a, b = math.log(mag[i]), math.log(mag[i + 1])
        s = a / (a - b) if a != b else 0.0
        Lc = L[i] + s * (L[i + 1] - L[i])
        m = 180.0 - abs(math.degrees(math.atan2(Lc.imag, Lc.real)))  # distance to -1
        if m < pm:
            pm, f_pm = m, float(f[i] + s * (f[i + 1] - f[i]))
    gm, f_gm, grm = math.inf, math.nan, math.inf
    im = L.imag
    pc = np.nonzero((np.sign(im[:-1]) != np.sign(im[1:])) & (L.real[:-1] < 0))[0]
    for i in pc:
        s = im[i] / (im[i] - im[i + 1]) if im[i] != im[i + 1] else 0.0
        Lc = L[i] + s * (L[i + 1] - L[i])
        if Lc.real >= 0:
            continue
        db = -20 * math.log10(abs(Lc))
        if db >= 0 and db < gm:
            gm, f_gm = db, float(f[i] + s * (f[i + 1] - f[i]))
        elif db < 0:
            grm = min(grm, -db)
    radius = float(np.max(np.abs(closed_loop_poles(model, pid, delay))))
    return Margins(pm, f_pm, gm, f_gm, grm, radius, delay)


@dataclass(frozen=True)
class PidDesign:
    pid: PidParams
    bandwidth_hz: float
    margins: Margins
    steps: int
    rule: str


def design_pid(model: TwoMass, cfg: TuneConfig, delay: int = 1) -> PidDesign:
    fa = model.antiresonance()[0]
    f_bw = min(cfg.bandwidth_max_hz, cfg.bandwidth_fraction * fa)
    rule = (f"rigid-body pole placement on J1 + J2: kp = J w^2, kd = 2 {cfg.zeta:g} J w, "
            f"ki = kp w / 10, d_tau = {cfg.dt:g} s, bandwidth min({cfg.bandwidth_max_hz:g} Hz, "
            f"{cfg.bandwidth_fraction:g} f_a), lowered 10 % at a time until PM >= "
            f"{cfg.phase_margin_deg:g} deg, GM >= {cfg.gain_margin_db:g} dB (sampled loop, "
            f"{delay} period delay)")
    last: Margins | None = None
    for step in range(31):
        pid = rigid_pid(model.J_total, f_bw, cfg.zeta, cfg)
        m = margins(model, pid, delay)
        last = m
        if m.stable and m.phase_margin_deg >= cfg.phase_margin_deg and \
                m.gain_margin_db >= cfg.gain_margin_db:
            return PidDesign(pid, f_bw, m, step, rule)
        f_bw *= 0.9
    assert last is not None
    raise DesignError(f"no bandwidth of the rule meets the margins (last {f_bw / 0.9:.3g} Hz: "
                      f"PM {last.phase_margin_deg:.3g} deg, GM {last.gain_margin_db:.3g} dB)")


def design_pid_at(model: TwoMass, period: float, *, i_limit_nm: float = TuneConfig.i_limit_nm,
                  out_limit_nm: float = TuneConfig.out_limit_nm) -> PidDesign:
    """:func:`design_pid` for a loop at ``period`` s with the default budgets (the highest
    excited line is kept below the Nyquist frequency, as TuneConfig requires; the design
    does not use it)."""
    cfg = TuneConfig(dt=period, i_limit_nm=i_limit_nm, out_limit_nm=out_limit_nm,
                     f_max_hz=min(TuneConfig.f_max_hz, 0.4 / period))
    return design_pid(model, cfg, delay=1)


def feedforward(model: TwoMass, friction: FrictionFit) -> tuple[FeedForward, dict[str, float]]:
    """Fourth-order FF from J1, J2, k, b2 of the fit and b1 = the static test's viscous
    friction (its direct measurement; b1 * theta1' in eq. (13) is the same torque as the
    viscous term of the friction feed-forward, so it is counted once, here)."""
    b1 = max(0.0, friction.b.value)
    values = {"J1": model.J1, "J2": model.J2, "b1": b1, "b2": model.b2, "k": model.k}
    return FeedForward.from_physical(**values), values


def friction_ff(friction: FrictionFit, enabled: bool = True) -> FrictionFF:
    """Coulomb term of the static test, smoothing v_eps from the same test; the viscous part
    is in the fourth-order FF (b1), so b = 0 here (see :func:`feedforward`)."""
    return FrictionFF(enabled=enabled, tau_c=max(0.0, friction.tau_c.value),
                      v_eps=friction.v_eps, b=0.0)
