"""python canopen's BaseNode402 drives the simulated drive impersonating each of the three
test devices (``servo-rt plant --eds``) over udp_multicast in a private network namespace:
its state machine walked as CiA 402 says, a position move ends where it was commanded."""
from __future__ import annotations

import json
import sys
from importlib.resources import files
from pathlib import Path

import pytest

from servo_rt.drive.process import read_step_log

SCRIPT = Path(__file__).with_name("netns_base402.py")
EDS = ("csp-csv-cst.eds", "pp-pv-ip.eds", "four-pdo-noscale.eds")

# CiA 402-2 table 30: (mask, value) of the statusword per state, written out here from the
# standard rather than taken from servo_rt.cia402
SW = {"SWITCH ON DISABLED": (0x4F, 0x40), "READY TO SWITCH ON": (0x6F, 0x21),
      "SWITCHED ON": (0x6F, 0x23), "OPERATION ENABLED": (0x6F, 0x27),
      "QUICK STOP ACTIVE": (0x6F, 0x07)}


def is_state(sw: int, name: str) -> bool:
    mask, value = SW[name]
    return sw & mask == value


@pytest.mark.netns
@pytest.mark.slow
@pytest.mark.parametrize("eds", EDS)
def test_base402_walks_and_moves_the_impersonated_drive(netns_run, tmp_path: Path,  # type: ignore[no-untyped-def]
                                                        eds: str) -> None:
    path = files("servo_rt.data") / "eds" / eds
    cfg = tmp_path / "plant.toml"
    # the bare drive's rigid inertia (J = 1e-4 kg*m^2, no friction); no wall-time watchdogs:
    # the master here is a Python library on a shared VM
    cfg.write_text("[drive]\nsync_timeout_us = 0\nrpdo_timeout_syncs = 0\ncsp_kp = 2.0\n"
                   "csp_kd = 0.02\n[plant]\nmodel = \"rigid\"\n")
    # four-pdo-noscale: its own TPDO mapping and transmission type 255 (event-driven)
    event = ["--event-tpdos"] if eds == "four-pdo-noscale.eds" else []
    r = netns_run([sys.executable, str(SCRIPT), "--eds", str(path), "--config", str(cfg),
                   "--out", str(tmp_path), *event], timeout=240)
    log = tmp_path / "plant.stderr"
    err = log.read_text()[-2000:] if log.exists() else ""
    assert r.returncode == 0, (r.stderr[-3000:], err)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["phase"] == "done" and s["plant_exit"] == 0, (s, err)
    assert s["abort_missing"] == 0x06020000
    assert set(s["tpdo_types"]) == ({255} if event else {1})
    csp = bool(s["supported_modes"] & (1 << 7))
    if csp:
        assert s["op_mode"] == "CYCLIC SYNCHRONOUS POSITION"
    else:
        assert s["op_mode"] == "INTERPOLATED POSITION"
        assert s["abort_csp"] == 0x06090030 and s["csp_refused_by_library"]
    assert s["abort_map_ro"] == 0x06040041     # the statusword is no RPDO object
    walk = {k: v for k, v in s["walk"]}
    assert is_state(walk["start"], "SWITCH ON DISABLED")
    for st in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
        assert is_state(walk[st], st), (st, hex(walk[st]))
    if not csp:
        assert walk["ip enabled"] & 0x1000            # bit 12: ip mode active
        assert not walk["OPERATION ENABLED"] & 0x1000
    assert is_state(walk["QUICK STOP ACTIVE"], "QUICK STOP ACTIVE")    # 0x605A = 6: stays
    assert is_state(walk["SWITCH ON DISABLED"], "SWITCH ON DISABLED")
    # physics: rigid inertia, no friction, the drive's P-into-P cascade has no steady-state
    # error, so the held target is reached to the encoder's rounding
    assert abs(s["final_position"] - s["target"]) <= 2, s
    rows = read_step_log(tmp_path / "drive.csv")
    enabled = [x for x in rows if x["state"] == "OPERATION_ENABLED"]
    assert enabled and {x["mode"] for x in enabled} == {8 if csp else 7}
    moved = max(x["position_counts"] for x in enabled) - s["pos0"]
    # a 0.7-damped loop overshoots a smooth move by far less than 5 %
    assert s["target"] - s["pos0"] <= moved <= 1.05 * (s["target"] - s["pos0"])
