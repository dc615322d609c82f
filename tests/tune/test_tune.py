"""servo-rt tune on the offline simulator: identification of randomised arms, the designed
PID's margins, the safety stops, fig9 with the identified model and the friction FF, CLI."""
from __future__ import annotations

import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest

from servo_rt.cli.main import main
from servo_rt.core import FeedForward, FrictionFF
from servo_rt.paper import fig9
from servo_rt.plant import HdArmParams
from servo_rt.tune import TuneConfig, TuneResult, run_offline
from servo_rt.tune.design import closed_loop_poles, margins, rigid_pid
from servo_rt.tune.excite import (
    POSITION_WINDOW,
    TORQUE_BUDGET,
    VELOCITY_BUDGET,
    Limits,
    OfflineSource,
    Phase,
    rest_to_rest,
)
from servo_rt.tune.model import TwoMass
from servo_rt.tune.phases import hold_loop

ROOT = Path(__file__).resolve().parents[2]
SEEDS = (11, 12, 13, 14)


def random_arm(seed: int) -> HdArmParams:
    """Stiffness (all three slopes), link inertia and friction (Coulomb, viscous) each
    within +-40 % of the defaults."""
    rng = np.random.default_rng(seed)
    d = HdArmParams()

    def s() -> float:
        return float(1.0 + rng.uniform(-0.4, 0.4))

    ks = s()
    return HdArmParams(K1=d.K1 * ks, K2=d.K2 * ks, K3=d.K3 * ks, J_l=d.J_l * s(),
                       tc_m=d.tc_m * s(), b_m=d.b_m * s())


@pytest.fixture(scope="module")
def tuned() -> dict[int, tuple[HdArmParams, TuneResult]]:
    out = {}
    for seed in SEEDS:
        p = random_arm(seed)
        out[seed] = (p, run_offline(p, TuneConfig(), seed=seed))
    return out


@pytest.fixture(scope="module")
def tuned_default() -> TuneResult:
    return run_offline(HdArmParams(), TuneConfig(), seed=1)


def test_noise_and_quantisation_are_on(tuned) -> None:
    p, res = tuned[SEEDS[0]]
    assert p.enc_counts == 65536
    rec = res.meas.passes[0].record
    steps = np.diff(rec.q) / (2 * math.pi / p.enc_counts)
    assert np.allclose(steps, np.round(steps), atol=1e-6)       # the encoder is quantised
    cfg = res.cfg
    assert cfg.noise_torque_nm > 0 and cfg.noise_link_rad > 0 and cfg.noise_velocity_rad_s > 0


def test_identifies_random_arms_within_the_goals(tuned) -> None:
    print()
    print("seed  J1+J2 err  k err   resonance err  anti-res err  Coulomb err  (true J1+J2, "
          "k, f_r, tau_c)")
    for seed, (p, res) in tuned.items():
        truth = TwoMass.from_hd_arm(p)
        fit = res.fit
        e_j = fit.derived["J_total"].value / truth.J_total - 1
        e_k = fit.params["k"].value / truth.k - 1
        e_r = fit.derived["resonance_hz"].value / truth.resonance()[0] - 1
        e_a = fit.derived["antiresonance_hz"].value / truth.antiresonance()[0] - 1
        e_c = res.friction.tau_c.value / p.tc_m - 1
        print(f"{seed:4d}  {100 * e_j:+8.3f} %  {100 * e_k:+6.3f} %  {100 * e_r:+8.3f} %  "
              f"{100 * e_a:+8.3f} %  {100 * e_c:+8.3f} %   ({truth.J_total:.4g}, "
              f"{truth.k:.4g}, {truth.resonance()[0]:.4g} Hz, {p.tc_m:.4g})")
        assert abs(e_j) <= 0.03
        assert abs(e_k) <= 0.05
        assert abs(e_r) <= 0.02
        assert abs(e_c) <= 0.10
        # the intervals are meaningful: the truth inside a few of them
        assert abs(fit.derived["J_total"].value - truth.J_total) <= max(
            5 * fit.derived["J_total"].ci95, 0.005 * truth.J_total)


def test_tuned_pid_margins_and_the_true_plant_stable(tuned) -> None:
    print()
    for seed, (p, res) in tuned.items():
        m = res.design.margins
        truth = TwoMass.from_hd_arm(p)
        mt = margins(truth, res.design.pid)
        r_true = float(np.max(np.abs(closed_loop_poles(truth, res.design.pid))))
        print(f"seed {seed}: {res.design.bandwidth_hz:.3g} Hz, identified PM "
              f"{m.phase_margin_deg:.1f} deg GM {m.gain_margin_db:.1f} dB; true plant PM "
              f"{mt.phase_margin_deg:.1f} deg GM {mt.gain_margin_db:.1f} dB, pole radius "
              f"{r_true:.5f}")
        assert m.phase_margin_deg >= 45.0 and m.gain_margin_db >= 6.0 and m.stable
        assert r_true < 1.0
        # and on the nonlinear arm: the fig9 septic move with the tuned PID settles
        sep = fig9.Method("septic", fig9.septic_table(), res.ff)
        sim, _ = fig9.run_method(sep, p, res.design.pid, delay=1)
        assert np.all(np.isfinite(sim.motor_q))
        assert abs(sim.ref[-1, 0] - sim.load_q[-1]) < 0.05          # at rest on the target
        assert np.max(np.abs(sim.tip_acc[-200:])) < 0.1


def _source(cfg: TuneConfig) -> OfflineSource:
    return OfflineSource(HdArmParams(), cfg, hold_loop(cfg), seed=3)


@pytest.mark.parametrize("limit", [POSITION_WINDOW, VELOCITY_BUDGET, TORQUE_BUDGET])
def test_a_limit_stops_the_phase_within_the_tick_and_is_named(limit: str) -> None:
    cfg = TuneConfig()
    src = _source(cfg)
    lim = {POSITION_WINDOW: Limits(0.0, 5.0, 1e9, 1e9),
           VELOCITY_BUDGET: Limits(0.0, 1e9, 8.0, 1e9),
           TORQUE_BUDGET: Limits(0.0, 1e9, 1e9, 0.01)}[limit]
    # a 20 rad move in 1.5 s: peak velocity 29 rad/s, beyond 5 rad after ~0.6 s
    exc = np.where(np.arange(4000) > 1500, 0.02, 0.0)
    rec = src.run(Phase("probe", 0.0, 4000, rest_to_rest(0.0, 0.0, 20.0, 1.5), exc), lim)
    hit = rec.hit
    assert hit is not None and hit.limit == limit
    print(f"\n{hit.message()}")
    assert limit in hit.message()
    i = hit.tick
    assert rec.t.size == i + 1                     # nothing recorded after the stop
    assert rec.r[i] == 0.0                         # the tick's excitation was not sent
    # the limit was within bounds on every earlier tick: it stopped on the first one
    if limit == POSITION_WINDOW:
        assert np.all(np.abs(rec.q[:i]) <= 5.0) and abs(rec.q[i]) > 5.0
    elif limit == VELOCITY_BUDGET:
        assert np.all(np.abs(rec.v[:i]) <= 8.0) and abs(rec.v[i]) > 8.0
    else:
        assert abs(hit.value) > 0.01
        # the torque the drive applied never exceeded the budget (plus the quantum)
        assert np.all(np.abs(rec.tau) <= 0.01 + 5 * cfg.noise_torque_nm + 0.318e-3)
    # the source then holds the axis where it stopped
    q_stop = src.position()
    assert abs(q_stop - rec.q[-1]) < 0.5


def test_tune_run_stopped_by_the_torque_budget_reports_it(capsys) -> None:
    from servo_rt.tune.excite import TuneStopped

    cfg = TuneConfig(torque_nm=0.015)
    with pytest.raises(TuneStopped) as info:
        run_offline(HdArmParams(), cfg, seed=2)
    assert info.value.hit.limit == TORQUE_BUDGET
    assert "torque budget" in str(info.value)


def _fig9(params: HdArmParams, ff: FeedForward, J_total: float,
          friction: FrictionFF | None = None) -> dict[str, float]:
    # the fig9 PID rule (20 Hz rigid-body pole placement) on the given J1 + J2
    pid = rigid_pid(J_total, 20.0, 0.7, TuneConfig(out_limit_nm=params.tau_max))
    m = fig9.Method("septic_ff_pid", fig9.septic_table(), ff)
    return fig9.run_method(m, params, pid, friction=friction)[1]


def test_fig9_with_the_identified_model_and_the_friction_ff(tuned_default) -> None:
    p = HdArmParams()
    res = tuned_default
    J = res.fit.derived["J_total"].value
    true_run = _fig9(p, fig9.model_ff(p), TwoMass.from_hd_arm(p).J_total)
    assert true_run["tracking_rms"] == pytest.approx(
        fig9.run_method(fig9.Method("s", fig9.septic_table(), fig9.model_ff(p)), p,
                        fig9.pid_gains(p))[1]["tracking_rms"], rel=1e-9)
    ident = _fig9(p, res.ff, J)
    with_fric = _fig9(p, res.ff, J, res.friction_ff)
    print()
    for name, m in (("true parameters", true_run), ("identified", ident),
                    ("identified + friction FF", with_fric)):
        print(f"fig9 septic + FF + PID, {name:<26}: residual RMS "
              f"{m['residual_accel_rms']:.4g} m/s^2, tracking RMS {m['tracking_rms']:.4g} rad")
    ratio = ident["residual_accel_rms"] / with_fric["residual_accel_rms"]
    print(f"friction FF: residual lower by {ratio:.2f}x, tracking "
          f"{ident['tracking_rms'] / with_fric['tracking_rms']:.3f}x")
    for key in ("residual_accel_rms", "tracking_rms"):
        assert abs(ident[key] / true_run[key] - 1) <= 0.10
    assert ratio >= 2.0
    assert with_fric["tracking_rms"] < ident["tracking_rms"]


def test_cli_tune_writes_report_and_updates_a_config(tmp_path: Path, capsys) -> None:
    plant = tmp_path / "plant.toml"
    shutil.copy(ROOT / "src/servo_rt/data/plant-sim.toml", plant)
    axis = tmp_path / "axis.toml"
    shutil.copy(ROOT / "src/servo_rt/data/axis-sim.toml", axis)
    out = tmp_path / "out"
    assert main(["tune", "--sim", str(plant), "--out", str(out), "--write", str(axis),
                 "--no-plot", "--seed", "3"]) == 0
    text = capsys.readouterr()
    assert "[axes.pid]" in text.out and "[axes.feedforward]" in text.out
    assert "+kp = " in text.out                  # the diff was shown
    assert "tune: multisine" in text.err         # progress on stderr
    data = (out / "tune.json").read_text()
    assert '"margins"' in data
    doc = tomllib.loads(axis.read_text())
    ax = doc["axes"][0]
    assert ax["feedforward"]["J1"] == pytest.approx(9.21e-6, rel=0.03)
    assert ax["pid"]["kp"] > 0 and "limits" in ax
    from servo_rt.daemon.config import load_config  # the daemon reads it, friction too
    from servo_rt.daemon.motion import joint_of

    cfg = load_config(axis)
    fric = cfg.axes[0].friction
    assert fric is not None and fric.enabled
    assert fric.tau_c == pytest.approx(0.02, rel=0.05) == ax["friction"]["tau_c"]
    assert joint_of(cfg.axes[0], cfg.loop.period_s).axis.friction == cfg.axes[0].friction_ff()
    # the sim config form: [pid], [feedforward], [friction], read back by servo-rt sim
    assert main(["tune", "--sim", str(plant), "--out", str(out), "--write", str(plant),
                 "--no-plot"]) == 0
    sim = tomllib.loads(plant.read_text())
    assert sim["friction"]["enabled"] is True and sim["friction"]["tau_c"] == pytest.approx(
        0.02, rel=0.05)
    capsys.readouterr()
    assert main(["sim", "--config", str(plant)]) == 0
    assert "residual vibration" in capsys.readouterr().out


@pytest.mark.parametrize("body, match", [
    ("[plant]\nmodel = \"two_mass\"\n", "hd_arm"),
    ("[plant]\nmodel = \"hd_arm\"\n[tune]\nwindow = 3\n",
     "tune.window: unknown key; did you mean 'window_rad'?"),
    ("[plant]\nmodel = \"hd_arm\"\n[tune]\ntorque_nm = -1\n", "tune.torque_nm"),
    ("[plant]\nmodel = \"hd_arm\"\n[tune]\nwindow_rad = 10.0\n", "window"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys, body: str,
                                              match: str) -> None:
    f = tmp_path / "p.toml"
    f.write_text(body)
    assert main(["tune", "--sim", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_cli_missing_file_exit_2(tmp_path: Path, capsys) -> None:
    assert main(["tune", "--sim", str(tmp_path / "nope.toml")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("args, tune, match", [
    (["--config", "{d}/nope.toml"], None, "no such file"),
    (["--config", "{axis}", "--axis", "joint9"], None, "--axis joint9: not an axis of"),
    (["--config", "{axis}"], "[tune]\nwindow = 3\n",
     "tune.window: unknown key; did you mean 'window_rad'?"),
    (["--config", "{axis}"], "[tune]\nbias_velocity_rad_s = 50.0\n", "velocity budget"),
    (["--sim", "{axis}", "--axis", "joint1"], None, "--axis: only with --config"),
])
def test_cli_over_can_bad_input_is_one_line_and_exit_2_before_the_bus(
        tmp_path: Path, capsys, args: list[str], tune: str | None, match: str) -> None:
    """Checked before any bus is opened (no namespace needed: nothing reaches a bus)."""
    from servo_rt.daemon.config import example_config_path

    axis = tmp_path / "axis.toml"
    shutil.copyfile(example_config_path(), axis)
    argv = ["tune", *(a.format(d=tmp_path, axis=axis) for a in args), "--out",
            str(tmp_path / "o")]
    if tune is not None:
        (tmp_path / "t.toml").write_text(tune)
        argv += ["--tune", str(tmp_path / "t.toml")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0], err
