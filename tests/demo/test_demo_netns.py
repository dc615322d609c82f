"""``servo-rt demo`` end to end: drive + daemon over udp_multicast in a private network
namespace (the demo makes it itself; skipped unless root)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from servo_rt.bus.netns import netns_available

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def run_demo(out: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "servo_rt.cli.main", "demo", "--bus", "netns",
                           "--out", str(out)], capture_output=True, text=True, timeout=180,
                          check=False)


def test_demo_over_udp_multicast_in_a_namespace(tmp_path: Path) -> None:
    why = netns_available()
    if why is not None:
        pytest.skip(why)
    for attempt in range(3):
        out = tmp_path / f"demo{attempt}"
        r = run_demo(out)
        if not (r.returncode == 1 and "FAULT" in r.stderr):
            break
        # a stall of a loaded shared VM can trip a fault (following error when the loop skips
        # deadlines during the 10 ms trapezoid ramp, SYNC loss at the drive): the demo says
        # so and exits 1; that is the environment, not the pipeline under test
        print(f"attempt {attempt + 1} faulted: {r.stderr.strip()}")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    text = r.stdout
    assert text.index("Planner: the paper's nine points") < text.index("booting the simulated")
    for needle in ("move 1/2: trapezoid + PID", "move 2/2: septic", "tip acc. RMS 0.82-2 s",
                   "residual ratio trapezoid/septic", "alignment: recording row i"):
        assert needle in text
    rep = json.loads((out / "demo.json").read_text())
    assert rep["alignment"]["max_torque_mismatch_Nm"] <= rep["alignment"]["torque_quantum_Nm"]
    for key in ("trapezoid_pid", "septic_ff_pid"):
        can, off = rep["moves"][key]["can"], rep["moves"][key]["offline"]
        assert abs(can["final_link_error"]) < 0.05          # rad, motor side
        if can["glitches_in_window"] == 0 and can["stale_feedback"] == 0 and \
                can["skipped_deadlines"] == 0:
            # an undisturbed run: CAN equals the offline loop to the torque quantisation
            assert can["residual_accel_rms"] == pytest.approx(off["residual_accel_rms"],
                                                              rel=0.05)
    # the point of the paper: the septic + FF leaves far less residual vibration
    assert rep["residual_ratio"]["can"] > 10
    for name in ("demo-tip-acc.png", "demo-moves.png", "run.png", "drive.csv", "run.npz"):
        assert (out / name).stat().st_size > 0
