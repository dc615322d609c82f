"""Outputs of a tuning run: tune.json, tune.png (optional: matplotlib), the TOML block to
paste, and ``--write`` (update a configuration file after showing the diff)."""
from __future__ import annotations

import difflib
import math
import re
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt import jsonreport
from servo_rt.errors import InputError
from servo_rt.tune.design import loop_frf
from servo_rt.tune.procedure import TuneResult

SIDES = {
    "J1": ("kg*m^2", "motor", "rotor + wave generator (J_m)"),
    "J2": ("kg*m^2", "motor (reflected)", "link inertia / N^2"),
    "k": ("N*m/rad", "motor (reflected)", "small-signal stiffness K1 / N^2"),
    "b1": ("N*m*s/rad", "motor", "viscous friction at the motor (FRF fit)"),
    "b2": ("N*m*s/rad", "motor (reflected)", "link viscous friction / N^2"),
    "c": ("N*m*s/rad", "motor (reflected)", "spring (structural) damping c_hd / N^2"),
}


def as_json(res: TuneResult) -> dict[str, Any]:
    fit, fr, des = res.fit, res.friction, res.design
    pid = des.pid
    data: dict[str, Any] = {
        "units": {"side": "every value on the MOTOR side: angles rad at the motor shaft, "
                          "link quantities reflected through the gear (divided by N^2)",
                  **{k: {"unit": u, "side": s, "meaning": m} for k, (u, s, m) in SIDES.items()}},
        "identified": {
            "two_mass": {k: e.as_dict() for k, e in fit.params.items()},
            "derived": {k: e.as_dict() for k, e in fit.derived.items()},
            "fit": {"channels": list(fit.channels), "lines": fit.n_lines,
                    "rms_log_error": fit.rms_log_error,
                    "initial_guess": fit.initial.as_dict()},
            "friction": {"tau_c_nm": fr.tau_c.as_dict(), "b_nm_s_rad": fr.b.as_dict(),
                         "v_eps_rad_s": fr.v_eps, "per_direction": fr.per_direction,
                         "points": [{"velocity": p.velocity, "torque": p.torque,
                                     "commanded": p.commanded} for p in fr.points]},
        },
        "design": {
            "rule": des.rule, "bandwidth_hz": des.bandwidth_hz, "steps": des.steps,
            "pid": {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd, "d_tau": pid.d_tau,
                    "i_limit": pid.i_limit, "out_limit": pid.out_limit, "dt": pid.dt},
            "margins": des.margins.as_dict(),
            "feedforward": res.ff_values,
            "friction": {"enabled": res.friction_ff.enabled, "tau_c": res.friction_ff.tau_c,
                         "v_eps": res.friction_ff.v_eps, "b": res.friction_ff.b},
        },
        "config": res.cfg.as_dict(),
        "measurement": {"working_position_rad": res.meas.center,
                        "phases": [r.phase for r in res.meas.records],
                        "duration_s": sum(r.t.size for r in res.meas.records) * res.cfg.dt},
    }
    if res.truth is not None:
        t = res.truth
        tm = t["two_mass_motor_side"]
        errs = {k: fit.params[k].value / tm[k] - 1 for k in ("J1", "J2", "k") if tm[k]}
        errs["J_total"] = fit.derived["J_total"].value / t["J_total"] - 1
        errs["resonance_hz"] = fit.derived["resonance_hz"].value / t["resonance_hz"] - 1
        errs["antiresonance_hz"] = fit.derived["antiresonance_hz"].value / t[
            "antiresonance_hz"] - 1
        errs["tau_c"] = fr.tau_c.value / t["tau_c"] - 1 if t["tau_c"] else math.nan
        data["truth"] = t
        data["relative_error"] = errs
    return data


def _fmt(v: float) -> str:
    return repr(float(v))


def toml_block(res: TuneResult, daemon: bool = True) -> str:
    """[axes.pid], [axes.feedforward], [axes.friction] (sim config: [pid], [feedforward],
    [friction])."""
    p, ffv, fr = res.design.pid, res.ff_values, res.friction_ff
    pre = "axes." if daemon else ""
    m = res.design.margins
    head = (f"[{pre}pid]                     # motor side; servo-rt tune: "
            f"{res.design.bandwidth_hz:.3g} Hz, PM {m.phase_margin_deg:.1f} deg, "
            f"GM {m.gain_margin_db:.1f} dB")
    lines = [head,
             f"kp = {_fmt(p.kp)}   # N*m/rad", f"ki = {_fmt(p.ki)}   # N*m/(rad*s)",
             f"kd = {_fmt(p.kd)}   # N*m*s/rad", f"d_tau = {_fmt(p.d_tau)}   # s",
             f"i_limit = {_fmt(p.i_limit)}   # N*m", "",
             f"[{pre}feedforward]             # two-mass model, motor side (identified)",
             f"J1 = {_fmt(ffv['J1'])}   # kg*m^2", f"J2 = {_fmt(ffv['J2'])}   # kg*m^2",
             f"b1 = {_fmt(ffv['b1'])}   # N*m*s/rad (static friction test)",
             f"b2 = {_fmt(ffv['b2'])}   # N*m*s/rad", f"k = {_fmt(ffv['k'])}   # N*m/rad", ""]
    fric = [f"[{'axes.' if daemon else ''}friction]   # friction feed-forward, motor side",
            (f"enabled = {'true' if fr.enabled else 'false'}   # adds tau_c*tanh(v/v_eps) + b*v "
             "(absent: off)"),
            f"tau_c = {_fmt(fr.tau_c)}   # N*m", f"v_eps = {_fmt(fr.v_eps)}   # rad/s",
            f"b = {_fmt(fr.b)}   # N*m*s/rad (viscous is in b1 above)"]
    return "\n".join(lines + fric) + "\n"


def print_summary(res: TuneResult) -> str:
    fit, fr, des = res.fit, res.friction, res.design
    out = ["identified two-mass model (motor side; 95 % intervals):"]
    for k, e in fit.params.items():
        u, side, _ = SIDES[k]
        out.append(f"  {k:<3} = {e.value:.5g} +- {e.ci95:.2g} {u} ({side})")
    d = fit.derived
    out.append(f"  J1+J2 = {d['J_total'].value:.5g} +- {d['J_total'].ci95:.2g} kg*m^2")
    out.append(f"  resonance {d['resonance_hz'].value:.4g} Hz (zeta "
               f"{d['resonance_zeta'].value:.3g}), anti-resonance "
               f"{d['antiresonance_hz'].value:.4g} Hz (zeta {d['antiresonance_zeta'].value:.3g})")
    out.append(f"friction: tau_c = {fr.tau_c.value:.4g} +- {fr.tau_c.ci95:.2g} N*m, b = "
               f"{fr.b.value:.3g} N*m*s/rad, v_eps = {fr.v_eps:.3g} rad/s")
    m = des.margins
    out.append(f"PID: {des.bandwidth_hz:.3g} Hz; phase margin {m.phase_margin_deg:.1f} deg at "
               f"{m.phase_crossover_hz:.3g} Hz, gain margin {m.gain_margin_db:.1f} dB at "
               f"{m.gain_crossover_hz:.3g} Hz (sampled loop, 0.5 ms delay)")
    if res.truth is not None:
        e = as_json(res)["relative_error"]
        out.append("vs the simulated arm: " + ", ".join(
            f"{k} {100 * v:+.2f} %" for k, v in e.items()))
    return "\n".join(out)


def write_outputs(res: TuneResult, out: Path, plots: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [jsonreport.write_json(out / "tune.json", as_json(res))]
    (out / "tune.toml").write_text(toml_block(res, daemon=False))
    paths.append(out / "tune.toml")
    if plots:
        try:
            paths.append(plot(res, out / "tune.png"))
        except ImportError:
            pass
    return paths


def plot(res: TuneResult, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fit, frf = res.fit, res.frf
    fig, axs = plt.subplots(2, 2, figsize=(12, 8))
    fm = np.geomspace(frf.f[0], frf.f[-1], 2000)
    g = fit.model.frf(fm, frf.dt, fit.channels)
    for ch, col in zip(fit.channels, ("C0", "C1", "C2"), strict=False):
        axs[0, 0].loglog(frf.f, np.abs(frf.g[ch]), ".", ms=2, color=col, label=f"{ch} measured")
        axs[0, 0].loglog(fm, np.abs(g[ch]), "-", color=col, lw=1, label=f"{ch} fit")
        axs[1, 0].semilogx(frf.f, np.degrees(np.angle(frf.g[ch])), ".", ms=2, color=col)
        axs[1, 0].semilogx(fm, np.degrees(np.angle(g[ch])), "-", color=col, lw=1)
    axs[0, 0].set_ylabel("|theta / tau|, rad/(N*m), motor side")
    axs[0, 0].legend(fontsize=7)
    axs[0, 0].set_title("FRF: measured (dots) and the two-mass fit")
    axs[1, 0].set_ylabel("phase, deg")
    axs[1, 0].set_xlabel("f, Hz")
    fr = res.friction
    v = np.array([p.velocity for p in fr.points])
    tau = np.array([p.torque for p in fr.points])
    vv = np.linspace(v.min(), v.max(), 400)
    axs[0, 1].plot(v, tau, "o", ms=4, label="static test")
    axs[0, 1].plot(vv, fr.torque(vv), "-", label=f"tau_c tanh(v/{fr.v_eps:.2g}) + b v")
    axs[0, 1].set_xlabel("velocity, rad/s (motor)")
    axs[0, 1].set_ylabel("torque, N*m (motor)")
    axs[0, 1].legend(fontsize=8)
    axs[0, 1].set_title(f"friction: tau_c {fr.tau_c.value:.4g} N*m, b {fr.b.value:.3g}")
    L = loop_frf(fit.model, res.design.pid, fm)
    m = res.design.margins
    axs[1, 1].semilogx(fm, 20 * np.log10(np.abs(L)), label="|L| dB")
    axs[1, 1].semilogx(fm, np.degrees(np.unwrap(np.angle(L))) / 3, label="phase / 3, deg")
    axs[1, 1].axhline(0, color="k", lw=0.5)
    axs[1, 1].axhline(-60, color="k", lw=0.5, ls=":")
    axs[1, 1].set_title(f"loop C z^-1 P: PM {m.phase_margin_deg:.1f} deg, GM "
                        f"{m.gain_margin_db:.1f} dB, {res.design.bandwidth_hz:.3g} Hz")
    axs[1, 1].set_xlabel("f, Hz")
    axs[1, 1].legend(fontsize=8)
    for a in axs.flat:
        a.grid(alpha=0.3, which="both")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---- --write: update a configuration file ------------------------------------------

_HEADER = re.compile(r"^\s*\[\[?\s*([A-Za-z0-9_.\-]+)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^(\s*)([A-Za-z0-9_\-]+)(\s*=\s*)([^#]*?)(\s*#.*)?$")


def _set_table(lines: list[str], table: str, values: dict[str, Any]) -> list[str]:
    """Set ``key = value`` in [table] (first occurrence), appending missing keys or the
    table itself."""
    start = None
    for i, ln in enumerate(lines):
        m = _HEADER.match(ln)
        if m and m.group(1) == table:
            start = i
            break
    fmt = {k: ("true" if v else "false") if isinstance(v, bool) else _fmt(v)
           for k, v in values.items()}
    if start is None:
        return lines + ["", f"[{table}]"] + [f"{k} = {v}" for k, v in fmt.items()]
    end = len(lines)
    for j in range(start + 1, len(lines)):
        if _HEADER.match(lines[j]):
            end = j
            break
    done: set[str] = set()
    out = lines[:start + 1]
    for ln in lines[start + 1:end]:
        m = _KEY.match(ln)
        if m and m.group(2) in fmt:
            ind, key, eq, _old, com = m.groups()
            ln = f"{ind}{key}{eq}{fmt[key]}{'  ' + com.strip() if com else ''}"
            done.add(key)
        out.append(ln)
    # missing keys go after the last non-blank line of the table
    while len(out) > start + 1 and not out[-1].strip():
        out.pop()
    out += [f"{k} = {v}" for k, v in fmt.items() if k not in done]
    if end < len(lines):
        out.append("")
    return out + lines[end:]


def updated_config(path: Path, res: TuneResult) -> tuple[str, str]:
    """(old text, new text) of a configuration file with the tuned values: a daemon axis
    configuration ([[axes]]: its [axes.pid], [axes.feedforward], [axes.friction]) or a sim/plant file
    ([plant]: [pid], [feedforward], [friction])."""
    try:
        old = path.read_text()
    except FileNotFoundError:
        raise InputError(f"--write {path}: no such file") from None
    try:
        doc = tomllib.loads(old)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"--write {path}: invalid TOML: {exc}") from None
    p, ffv, fr = res.design.pid, res.ff_values, res.friction_ff
    pid = {"kp": p.kp, "ki": p.ki, "kd": p.kd, "d_tau": p.d_tau, "i_limit": p.i_limit}
    ff = {k: ffv[k] for k in ("J1", "J2", "b1", "b2", "k")}
    fric = {"enabled": fr.enabled, "tau_c": fr.tau_c, "v_eps": fr.v_eps, "b": fr.b}
    lines = old.splitlines()
    if "axes" in doc:
        axes = doc["axes"]
        if not isinstance(axes, list) or len(axes) != 1:
            raise InputError(f"--write {path}: exactly one [[axes]] table supported, found "
                             f"{len(axes) if isinstance(axes, list) else 'a table'}")
        ffa = axes[0].get("feedforward", {})
        if any(k in ffa for k in ("a4", "a3", "a2", "a1")):
            raise InputError(f"--write {path}: [axes.feedforward] gives gains a4..a1; remove "
                             "them to write the physical model")
        lines = _set_table(lines, "axes.pid", pid)
        lines = _set_table(lines, "axes.feedforward", ff)
        lines = _set_table(lines, "axes.friction", fric)
    elif "plant" in doc:
        lines = _set_table(lines, "pid", pid)
        lines = _set_table(lines, "feedforward", ff)
        lines = _set_table(lines, "friction", fric)
    else:
        raise InputError(f"--write {path}: neither a daemon configuration ([[axes]]) nor a "
                         "plant/sim file ([plant])")
    new = "\n".join(lines) + "\n"
    tomllib.loads(new)   # still valid TOML
    return old, new


def diff(path: Path, old: str, new: str) -> str:
    return "".join(difflib.unified_diff(old.splitlines(True), new.splitlines(True),
                                        f"{path} (before)", f"{path} (tuned)"))
