"""End to end over udp_multicast inside a private network namespace (needs root): the
master boots the `servo-rt plant` process, configures it by SDO, brings it to Operation
enabled, runs a rest-to-rest CST move, and the drive's --log shows the move done."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from servo_rt.drive.process import read_step_log

SCRIPT = Path(__file__).with_name("netns_e2e.py")


@pytest.mark.netns
@pytest.mark.slow
def test_cst_move_over_udp_multicast(netns_run, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    tq, half = 200, 400
    r = netns_run([sys.executable, str(SCRIPT), "--out", str(tmp_path),
                   "--torque-permille", str(tq), "--half-cycles", str(half)], timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads((tmp_path / "summary.json").read_text())
    plant_err = (tmp_path / "plant.stderr").read_text()[-2000:]
    assert summary["phase"] == "done" and summary["plant_exit"] == 0, (summary, plant_err)
    assert summary["final_state"] == "State.READY_TO_SWITCH_ON"
    assert summary["heartbeat_lost"] == [] and "0x8250" not in summary["emcy"]
    rows = read_step_log(tmp_path / "drive.csv")
    enabled = [x for x in rows if x["state"] == "OPERATION_ENABLED"]
    assert enabled and all(x["mode"] == 10 for x in enabled)
    # Reference, independent of the CAN path: 0.2 N*m on J = 1e-4 kg*m^2 for T = 0.2 s, then
    # -0.2 N*m for 0.2 s: rest to rest over tau/J * T^2 = 80 rad (motor side). A lost RPDO
    # (UDP) holds the previous torque one period longer: allow a few periods' worth.
    tau, J, T = tq / 1000 * 1.0, 1e-4, half * 500e-6
    target = tau / J * T * T
    last = rows[-1]
    assert last["motor_q"] == pytest.approx(target, abs=tau / J * T * 5 * 500e-6)
    assert abs(last["motor_v"]) < tau / J * 5 * 500e-6
    assert last["position_counts"] == round(last["motor_q"] / (2 * math.pi) * 16384)
    assert max(x["motor_v"] for x in rows) == pytest.approx(tau / J * T, rel=0.02)
