"""servo-rt tune over CAN, in a private network namespace: the simulated drive (`servo-rt plant`,
a randomised arm) and `servo-rt tune --config axis.toml`, which starts the daemon in its own
process and drives the axis through the C servo thread over udp_multicast.

Checked against the plant file's own parameters (the truth, servo_rt.tune.procedure.truth_of):
J1+J2 within 3 %, k within 5 %, the first resonance within 2 %, Coulomb friction within 10 %;
the tuned PID's margins on the identified model and the closed loop on the true plant; a limit
(window, velocity, torque) stops the excitation on the first tick beyond it, decided in C.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from servo_rt.daemon.state import TIMING_EMCY, TIMING_FAULTS
from servo_rt.plant import HdArmParams
from servo_rt.tune.design import closed_loop_poles, margins
from servo_rt.tune.model import TwoMass
from servo_rt.tune.procedure import truth_of

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "hil"))
from netns import NetNamespace, netns_available

from tests.e2e.daemon_helpers import (
    CHANNEL,
    PLANT_CFG,
    SERVO_RT,
    axis_config,
    toml_value,
)
from tests.tune.test_tune import random_arm

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

SEEDS = (31, 32)
# Lockstep, as tests/e2e/test_daemon_netns.py: a tick waits for the TPDO of the last SYNC and
# late ticks run (the simulated drive steps once per SYNC); a stall of this shared VM is a late
# tick, not a fault. The following-error guard is above the soft holding loop's lag (2.5 rad
# measured offline under the multisine) so that it does not end the run.
AXIS: dict[str, dict[str, Any]] = {"loop": {"tpdo_wait": 16.0, "overrun": "catch-up", "overrun_fault_after": 0},
        "axes": {"heartbeat_timeout_s": 1.0, "sync_timeout_s": 1.0},
        "axes.limits": {"following_error_rad": 10.0}}
# a shorter procedure than the defaults (3 periods per pass, 6 friction speeds): ~45 s
TUNE: dict[str, Any] = {"periods_per_pass": 3, "friction_speeds_rad_s": [0.5, 1.2, 2.5, 4.0, 7.0, 12.0],
        "friction_hold_s": 1.0}
# what a VM stall ends a run with: this process or the servo thread late, or a timing FAULT
STALLS = ("this process stalled", "reached the servo thread after", "did not arrive",
          *(f"FAULT: {r}" for r in TIMING_FAULTS), *TIMING_EMCY)


def plant_toml(p: HdArmParams) -> str:
    """The shipped plant file with the random arm's values under [plant.params]."""
    d = HdArmParams()
    keys = [k for k in ("K1", "K2", "K3", "J_l", "tc_m", "b_m") if getattr(p, k) != getattr(d, k)]
    text = PLANT_CFG.read_text().rstrip("\n")
    headers = [ln for ln in text.splitlines() if ln.startswith("[")]
    assert headers[-1].startswith("[plant.params]")       # the values go in that table
    return text + "\n" + "".join(f"{k} = {toml_value(float(getattr(p, k)))}\n" for k in keys)


def tune_toml(values: dict[str, Any]) -> str:
    return "[tune]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in values.items())


def in_namespace(tmp: Path, plant: str, argv: list[str], timeout: float = 900.0) -> \
        subprocess.CompletedProcess[str]:
    """Start the drive (plant file text) in a fresh namespace, run argv there, stop the drive."""
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "plant.toml").write_text(plant)
    with NetNamespace() as ns, open(tmp / "plant.out", "wb") as out:
        drive = ns.popen([SERVO_RT, "plant", "--interface", "udp_multicast", "--channel",
                          CHANNEL, "--config", str(tmp / "plant.toml"), "--rt-priority", "70"],
                         stdout=out, stderr=subprocess.STDOUT)
        try:
            time.sleep(1.0)
            return ns.run(argv, timeout=timeout, capture_output=True, text=True)
        finally:
            ns.stop(drive)


def run_retrying(make: Any, attempts: int = 3) -> tuple[subprocess.CompletedProcess[str], int]:
    """``make(attempt)`` until it does not end on a VM stall (STALLS); skip when all did.
    The result and its attempt."""
    notes = []
    for attempt in range(1, attempts + 1):
        r = make(attempt)
        if r.returncode == 0 or not any(s in r.stderr for s in STALLS):
            return r, attempt
        notes.append(r.stderr.strip().splitlines()[-1])
    pytest.skip(f"VM stalls in {attempts} attempts: {notes}")


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory) -> dict[int, tuple[HdArmParams, Any, str, Path | None]]:
    out = {}
    for seed in SEEDS:
        p = random_arm(seed)
        tmp = tmp_path_factory.mktemp(f"tune-can-{seed}")
        (tmp / "axis.toml").write_text(axis_config(AXIS))
        (tmp / "tune.toml").write_text(tune_toml(TUNE))

        # the first arm: the PNG and --write too (a copy of the configuration it ran with)
        extra = ["--write", str(tmp / "written.toml")] if seed == SEEDS[0] else ["--no-plot"]

        def make(attempt: int, tmp: Path = tmp, p: HdArmParams = p,
                 extra: list[str] = extra) -> Any:
            (tmp / "written.toml").write_text((tmp / "axis.toml").read_text())
            return in_namespace(tmp / f"try{attempt}", plant_toml(p), [
                SERVO_RT, "tune", "--config", str(tmp / "axis.toml"), "--tune",
                str(tmp / "tune.toml"), "--out", str(tmp / f"try{attempt}" / "out"),
                "--boot-timeout", "30", *extra])

        r, attempt = run_retrying(make)
        assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
        assert "tune: back at the working position" in r.stderr, r.stderr
        out_dir = tmp / f"try{attempt}" / "out"
        wrote = None
        if seed == SEEDS[0]:
            assert (out_dir / "tune.png").stat().st_size > 10_000
            wrote = tmp / "written.toml"
        out[seed] = (p, json.loads((out_dir / "tune.json").read_text()), r.stderr, wrote)
    return out


def test_write_updates_the_daemon_configuration_over_can(tuned) -> None:
    """--write: the configuration the daemon runs with now holds the tuned PID and the
    identified feed-forward, and still loads."""
    from servo_rt.daemon.config import load_config

    _, doc, _, wrote = tuned[SEEDS[0]]
    assert wrote is not None
    ax = load_config(wrote).axes[0]
    pid, ff = doc["design"]["pid"], doc["design"]["feedforward"]
    assert ax.pid is not None
    assert (ax.pid.kp, ax.pid.ki, ax.pid.kd) == (pid["kp"], pid["ki"], pid["kd"])
    assert (ax.feedforward.J1, ax.feedforward.J2, ax.feedforward.k) == (ff["J1"], ff["J2"],
                                                                         ff["k"])


def test_identifies_random_arms_over_can(tuned) -> None:
    print()
    for seed, (p, doc, log, _) in tuned.items():
        truth = truth_of(p)
        ident = doc["identified"]
        tm = truth["two_mass_motor_side"]
        e_J = ident["derived"]["J_total"]["value"] / truth["J_total"] - 1
        e_k = ident["two_mass"]["k"]["value"] / tm["k"] - 1
        e_r = ident["derived"]["resonance_hz"]["value"] / truth["resonance_hz"] - 1
        e_c = ident["friction"]["tau_c_nm"]["value"] / truth["tau_c"] - 1
        d = HdArmParams()
        print(f"over CAN, seed {seed}: arm K x{p.K1 / d.K1:.3f}, J_l x{p.J_l / d.J_l:.3f}, "
              f"tc_m x{p.tc_m / d.tc_m:.3f}, b_m x{p.b_m / d.b_m:.3f} of the defaults")
        print(f"over CAN, seed {seed}: J1+J2 {100 * e_J:+.2f} %, k {100 * e_k:+.2f} %, "
              f"resonance {ident['derived']['resonance_hz']['value']:.4g} Hz "
              f"({100 * e_r:+.3f} %), Coulomb {100 * e_c:+.2f} % "
              f"({doc['measurement']['duration_s']:.1f} s of excitation, "
              f"{ident['fit']['lines']} lines, channels {ident['fit']['channels']})")
        assert abs(e_J) < 0.03 and abs(e_k) < 0.05 and abs(e_r) < 0.02 and abs(e_c) < 0.10
        # progress was shown while it ran, phase by phase
        assert "tune: friction test" in log and "tune:   multisine" in log


def test_tuned_pid_margins_and_the_true_plant_stable_over_can(tuned) -> None:
    from servo_rt.core import PidParams

    print()
    for seed, (p, doc, _, _) in tuned.items():
        des = doc["design"]
        pid = PidParams(**des["pid"])
        m = des["margins"]
        truth = TwoMass.from_hd_arm(p)
        mt = margins(truth, pid)
        r_true = float(np.max(np.abs(closed_loop_poles(truth, pid))))
        ident = TwoMass(**{k: doc["identified"]["two_mass"][k]["value"]
                           for k in ("J1", "J2", "k", "b1", "b2", "c")})
        mi = margins(ident, pid)      # recomputed from the file: the same figures
        print(f"over CAN, seed {seed}: PID {des['bandwidth_hz']:.3g} Hz, identified PM "
              f"{m['phase_margin_deg']:.1f} deg GM {m['gain_margin_db']:.1f} dB; true plant PM "
              f"{mt.phase_margin_deg:.1f} deg GM {mt.gain_margin_db:.1f} dB, pole radius "
              f"{r_true:.5f}")
        assert abs(mi.phase_margin_deg - m["phase_margin_deg"]) < 1e-6
        assert m["phase_margin_deg"] >= 45.0 and m["gain_margin_db"] >= 6.0
        assert r_true < 1.0


def test_a_limit_stops_within_one_tick_over_can(tmp_path: Path) -> None:
    """Window, velocity, torque: the C cycle ends the excitation on the first tick beyond the
    budget, sends no torque on it, and holds the measured position from the next tick."""
    (tmp_path / "axis.toml").write_text(axis_config(AXIS))
    probe = Path(__file__).with_name("can_probe.py")

    def make(attempt: int) -> Any:
        d = tmp_path / f"try{attempt}"
        return in_namespace(d, PLANT_CFG.read_text(), [
            sys.executable, str(probe), "--config", str(tmp_path / "axis.toml"), "--out",
            str(d / "probe.json")], timeout=600.0)

    r, attempt = run_retrying(make)
    assert r.returncode == 0, f"{r.stdout}\n{r.stderr}"
    res = json.loads((tmp_path / f"try{attempt}" / "probe.json").read_text())
    print()
    from servo_rt.core.ffi import lib

    for limit, d in res.items():
        hit, rec, lim, after = d["hit"], d["record"], d["limits"], d["after"]
        assert hit is not None and hit["limit"] == limit, (limit, hit)
        print(f"over CAN: {hit['message']}")
        assert limit in hit["message"]
        i = hit["tick"]
        q, v, r_exc = (np.array(rec[k]) for k in ("q", "v", "r"))
        assert q.size == i + 1                      # the record ends on the stop tick
        measured = {"position window": np.abs(q - lim["center"]) - lim["window"],
                    "velocity budget": np.abs(v) - lim["velocity"]}
        if limit in measured:                       # the first tick beyond the bound
            over = measured[limit]
            assert over[i] > 0 and np.all(over[:i] <= 0)
        else:                                       # loop + excitation: only C knows it
            assert abs(hit["value"]) > lim["torque"]
        assert r_exc[i] == 0.0                      # its excitation was not sent
        # the stop tick (after[0]) sends zero torque and no excitation; from the next tick
        # the reference holds the position measured on the stop tick
        assert after["index"][0] == round(rec["t"][-1] / 0.0005)
        assert after["torque_permille"][0] == 0 and after["tau_exc"][0] == 0.0
        assert after["exc_state"][0] == lib.SRT_EXC_STOPPED
        assert all(x == 0.0 for x in after["tau_exc"])
        np.testing.assert_allclose(after["ref_q"][1:], after["meas"][0], atol=1e-12)
        assert np.all(np.array(after["ref_v"][1:]) == 0.0)
        assert d["back_hit"] is None and d["back_error"] < 0.05


def test_cli_stopped_by_the_torque_budget_over_can(tmp_path: Path) -> None:
    (tmp_path / "axis.toml").write_text(axis_config(AXIS))
    (tmp_path / "tune.toml").write_text(tune_toml({**TUNE, "torque_nm": 0.015}))

    def make(attempt: int) -> Any:
        d = tmp_path / f"try{attempt}"
        return in_namespace(d, PLANT_CFG.read_text(), [
            SERVO_RT, "tune", "--config", str(tmp_path / "axis.toml"), "--tune",
            str(tmp_path / "tune.toml"), "--out", str(d / "out"), "--no-plot",
            "--boot-timeout", "30"], timeout=600.0)

    r, _ = run_retrying(make)
    print(f"\n{r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 1, r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith("servo-rt tune: stopped by the torque budget in phase 'friction")
    assert "tune: back at the working position" in r.stderr
    assert "Traceback" not in r.stderr
