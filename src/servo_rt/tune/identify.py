"""Identification from the recorded phases: FRF (H1 with the excitation as reference), the
two-mass fit with confidence intervals, Coulomb and viscous friction.

FRF.  Over whole multisine periods (boxcar window, one segment per period, scipy.signal.csd):
    G_y = S_ry / S_ru
with r the excitation torque sent, u the torque the drive reports and y an output.  This is
the H1 estimator S_uy / S_uu with the excitation as instrument: under the holding loop the
torque u is correlated with the output noise (the loop feeds the encoder's noise back into
u), which biases the plain S_uy / S_uu; r is not, so noise on u and y averages out.  The
encoder angles ride on the bias ramp, so they are differenced first (y[n] - y[n-1], whose
mean is the ramp's constant step) and the difference's response divided by 1 - e^{-jwT}.
Outputs: the motor encoder (always), the link encoder times N (motor-side units) where the
axis has one, else the tip accelerometer as theta2'' = N a_tip / r_acc.

Fit.  scipy.optimize.least_squares on log(G_model / G_measured) (log magnitude and phase)
at every excited line whose coherence is >= 0.8, weighted by its square root, with the exact zero-order-hold sampled
response of :class:`~servo_rt.tune.model.TwoMass`.  Unknowns ln J1, ln J2, ln k, b1, b2,
c (b, c >= 0).  Covariance s^2 (J^T J)^-1 with s^2 = 2 cost / (m - n); the intervals are
+-1.96 sigma (95 %), derived quantities by the delta method.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import coherence, csd

from servo_rt.errors import ServoRtError
from servo_rt.tune.model import TwoMass
from servo_rt.tune.phases import FrictionPoint, Measurements

Z95 = 1.96
#: lines with a lower coherence (excitation -> output) are not fitted
COH_MIN = 0.8


class IdentificationError(ServoRtError):
    """The recorded data do not determine the model (no resonance found, fit failed)."""


@dataclass(frozen=True)
class Frf:
    """Measured sampled-data FRFs at the excited lines f (Hz), motor side:
    ``g[channel]`` rad/(N*m) (acc: rad/s^2 per N*m), ``coh[channel]`` coherence r -> y."""

    f: np.ndarray
    g: dict[str, np.ndarray]
    coh: dict[str, np.ndarray]
    dt: float


def estimate_frf(meas: Measurements, dt: float, gear_ratio: float,
                 r_acc: float | None = None) -> Frf:
    P = meas.excitation.period.size
    bins = meas.excitation.bins
    w = 2 * np.pi * bins / (P * dt)
    ch: dict[str, list[np.ndarray]] = {"motor": [], "link": [], "acc": []}
    rs, us = [], []
    for ps in meas.passes:
        rec, a, b = ps.record, ps.start, ps.stop
        rs.append(rec.r[a:b])
        us.append(rec.tau[a:b])
        ch["motor"].append(rec.q[a:b] - rec.q[a - 1:b - 1])
        if rec.link_q is not None:
            y = gear_ratio * rec.link_q
            ch["link"].append(y[a:b] - y[a - 1:b - 1])
        if rec.tip_acc is not None and r_acc:
            ch["acc"].append(gear_ratio / r_acc * rec.tip_acc[a:b])
    r, u = np.concatenate(rs), np.concatenate(us)
    kw = {"fs": 1.0 / dt, "window": "boxcar", "nperseg": P, "noverlap": 0,
          "detrend": "constant"}
    _, s_ru = csd(r, u, **kw)
    g: dict[str, np.ndarray] = {}
    coh: dict[str, np.ndarray] = {}
    for name, parts in ch.items():
        if len(parts) != len(meas.passes):
            continue
        if name == "acc" and "link" in g:
            continue   # the link encoder says the same with less noise
        y = np.concatenate(parts)
        _, s_ry = csd(r, y, **kw)
        gy = s_ry[bins] / s_ru[bins]
        if name != "acc":
            gy = gy / (1 - np.exp(-1j * w * dt))
        g[name] = gy
        with np.errstate(invalid="ignore", divide="ignore"):   # unexcited bins: 0/0
            _, c = coherence(r, y, **kw)
        coh[name] = c[bins]
    return Frf(bins / (P * dt), g, coh, dt)


@dataclass(frozen=True)
class Estimate:
    value: float
    ci95: float     # half-width of the 95 % interval, same unit

    def as_dict(self) -> dict[str, float]:
        return {"value": self.value, "ci95": self.ci95}


@dataclass(frozen=True)
class ModelFit:
    model: TwoMass
    params: dict[str, Estimate]      # J1, J2, k, b1, b2, c
    derived: dict[str, Estimate]     # J_total, resonance_hz, antiresonance_hz, ...
    initial: TwoMass
    cost: float
    rms_log_error: float
    channels: tuple[str, ...]
    n_lines: int


def initial_guess(frf: Frf) -> TwoMass:
    """From the motor FRF: apparent inertia m = -1/(w^2 G): J_total below the
    anti-resonance (largest |m|), J1 = J_total (f_a/f_r)^2, k = J2 (2 pi f_a)^2."""
    f, g = frf.f, frf.g["motor"]
    w = 2 * np.pi * f
    m = -1.0 / (w**2 * g)
    ia = int(np.argmax(np.abs(m)))
    if ia == 0 or ia >= f.size - 2:
        raise IdentificationError("no anti-resonance inside the excited band "
                                  f"{f[0]:.3g}-{f[-1]:.3g} Hz")
    ir = ia + 1 + int(np.argmin(np.abs(m[ia + 1:])))
    fa, fr = f[ia], f[ir]
    low = f < 0.6 * fa
    if low.sum() < 3:
        raise IdentificationError(f"too few lines below the anti-resonance ({fa:.3g} Hz)")
    Jt = float(np.median(m[low].real))
    if not (Jt > 0 and fr > fa):
        raise IdentificationError("the motor FRF does not look like a two-mass system "
                                  f"(J_total {Jt:.3g}, f_a {fa:.3g} Hz, f_r {fr:.3g} Hz)")
    J1 = Jt * (fa / fr) ** 2
    J2 = Jt - J1
    k = J2 * (2 * np.pi * fa) ** 2
    c = 2 * 0.03 * math.sqrt(k * J1 * J2 / Jt)
    return TwoMass(J1, J2, k, 0.01 * c, 0.0, c)


def fit_two_mass(frf: Frf, *, f_lo: float | None = None, f_hi: float | None = None) -> ModelFit:
    init = initial_guess(frf)
    sel = np.ones(frf.f.size, bool)
    if f_lo is not None:
        sel &= frf.f >= f_lo
    if f_hi is not None:
        sel &= frf.f <= f_hi
    f = frf.f[sel]
    chans = tuple(frf.g)
    meas = {c: frf.g[c][sel] for c in chans}
    # lines whose coherence is below COH_MIN carry noise, not the model: left out
    wts = {c: np.where(frf.coh[c][sel] >= COH_MIN, np.sqrt(np.nan_to_num(frf.coh[c][sel])), 0.0)
           for c in chans}
    scale = init.c if init.c > 0 else 1e-4

    def model_of(x: np.ndarray) -> TwoMass:
        return TwoMass(math.exp(x[0]), math.exp(x[1]), math.exp(x[2]), x[3] * scale,
                       x[4] * scale, x[5] * scale)

    def resid(x: np.ndarray) -> np.ndarray:
        g = model_of(x).frf(f, frf.dt, chans)
        out = []
        for c in chans:
            e = np.log(g[c] / meas[c])
            out += [wts[c] * e.real, wts[c] * np.angle(g[c] / meas[c])]
        return np.concatenate(out)

    x0 = np.array([math.log(init.J1), math.log(init.J2), math.log(init.k),
                   init.b1 / scale, 0.0, init.c / scale])
    lb = [-np.inf, -np.inf, -np.inf, 0.0, 0.0, 0.0]
    ub = [np.inf] * 6
    sol = least_squares(resid, x0, bounds=(lb, ub), x_scale="jac", method="trf",
                        xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
    if not sol.success:
        raise IdentificationError(f"two-mass fit did not converge: {sol.message}")
    x = sol.x
    m_res, n_par = 2 * sum(int(np.count_nonzero(wts[c])) for c in chans), x.size
    s2 = 2 * sol.cost / max(1, m_res - n_par)
    jac = sol.jac
    try:
        cov = np.linalg.inv(jac.T @ jac) * s2
    except np.linalg.LinAlgError:
        cov = np.linalg.pinv(jac.T @ jac) * s2
    model = model_of(x)

    def delta(fn: Callable[[TwoMass], float]) -> Estimate:
        v0 = fn(model)
        grad = np.zeros(n_par)
        for i in range(n_par):
            h = 1e-6 * max(1.0, abs(x[i]))
            xp = x.copy()
            xp[i] += h
            grad[i] = (fn(model_of(xp)) - v0) / h
        return Estimate(float(v0), float(Z95 * math.sqrt(max(0.0, grad @ cov @ grad))))

    def attr(name: str) -> Callable[[TwoMass], float]:
        return lambda mm: float(getattr(mm, name))

    params = {name: delta(attr(name)) for name in ("J1", "J2", "k", "b1", "b2", "c")}
    derived = {
        "J_total": delta(lambda mm: mm.J_total),
        "resonance_hz": delta(lambda mm: mm.resonance()[0]),
        "resonance_zeta": delta(lambda mm: mm.resonance()[1]),
        "resonance_undamped_hz": delta(lambda mm: mm.resonance_undamped_hz),
        "antiresonance_hz": delta(lambda mm: mm.antiresonance()[0]),
        "antiresonance_zeta": delta(lambda mm: mm.antiresonance()[1]),
    }
    used = sum(int(np.count_nonzero(wts[c])) for c in chans)
    rms = float(np.sqrt(np.sum(sol.fun**2) / max(1, 2 * used)))
    return ModelFit(model, params, derived, init, float(sol.cost), rms, chans, int(f.size))


@dataclass(frozen=True)
class FrictionFit:
    """tau = tau_c sign(v) + b v per direction (motor side), and the smoothing v_eps of
    tau_c tanh(v / v_eps) + b v fitted to every point."""

    tau_c: Estimate          # N*m, mean of the two directions
    b: Estimate              # N*m*s/rad
    v_eps: float             # rad/s
    per_direction: dict[str, dict[str, float]]
    points: list[FrictionPoint]

    def torque(self, v: np.ndarray) -> np.ndarray:
        return self.tau_c.value * np.tanh(v / self.v_eps) + self.b.value * v


def fit_friction(points: list[FrictionPoint], v_linear: float) -> FrictionFit:
    v = np.array([p.velocity for p in points])
    tau = np.array([p.torque for p in points])
    per: dict[str, dict[str, float]] = {}
    tcs, bs, var_tc, var_b = [], [], [], []
    for name, sgn in (("positive", 1.0), ("negative", -1.0)):
        sel = (sgn * v) >= v_linear
        if sel.sum() < 2:
            raise IdentificationError(f"friction: fewer than 2 speeds >= {v_linear} rad/s "
                                      f"in the {name} direction")
        if sel.sum() > 3:   # numpy scales the covariance only with more points than 3
            coef, cov = np.polyfit(v[sel], tau[sel], 1, cov=True)
        else:
            coef, cov = np.polyfit(v[sel], tau[sel], 1), np.zeros((2, 2))
        slope, icpt = float(coef[0]), float(coef[1])
        per[name] = {"tau_c": sgn * icpt, "b": slope, "n_points": int(sel.sum())}
        tcs.append(sgn * icpt)
        bs.append(slope)
        var_tc.append(float(cov[1, 1]))
        var_b.append(float(cov[0, 0]))
    tau_c = Estimate(float(np.mean(tcs)), Z95 * 0.5 * math.sqrt(sum(var_tc)))
    b = Estimate(float(np.mean(bs)), Z95 * 0.5 * math.sqrt(sum(var_b)))

    def resid(x: np.ndarray) -> np.ndarray:
        return tau_c.value * np.tanh(v / math.exp(x[0])) + b.value * v - tau

    sol = least_squares(resid, np.array([math.log(max(0.1, 0.3 * v_linear))]))
    return FrictionFit(tau_c, b, float(math.exp(sol.x[0])), per, list(points))
