"""A short ``servo-rt soak`` (40 s) end to end: the drive and the daemon in a private network
namespace, random moves, requests and all four fault kinds; its report checked against
itself (the counts must add up) and against the recording (rows = loop ticks)."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from servo_rt.bus.netns import netns_available

_why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(_why is not None, reason=str(_why))]
SERVO_RT = str(Path(sys.executable).with_name("servo-rt"))


def test_short_soak_detects_and_recovers_every_fault(tmp_path: Path) -> None:
    out = tmp_path / "soak"
    r = subprocess.run([SERVO_RT, "soak", "--duration", "40", "--fault-every", "2.5",
                        "--seed", "7", "--out", str(out), "--progress", "5"],
                       capture_output=True, text=True, timeout=600, check=False)
    print(r.stdout[-3000:])
    rep = json.loads((out / "soak.json").read_text())
    assert r.returncode == (0 if rep["ok"] else 1), r.stderr[-2000:]
    assert re.search(r"soak \d+/40 s: \d+ cycles", r.stdout) and "checks:" in r.stdout
    # a timing fault of this machine is reported, not failed; anything else must pass
    assert rep["failures"] == [], rep["failures"]
    injected = sum(k["injected"] for k in rep["faults"].values())
    assert injected >= 4
    for kind, k in rep["faults"].items():
        assert k["detected"] == k["injected"] == k["torque_zero"], (kind, k)
        assert k["recovered"] == k["injected"], (kind, k)
        if k["injected"]:
            assert 1 <= k["ticks_to_detect_p50"] <= k["ticks_to_detect_max"]
    # plant-stop: feedback lost after feedback_timeout_ticks (20) missing TPDOs, counted from
    # the status read before the stop (a few ticks earlier)
    ps = rep["faults"]["plant-stop"]
    if ps["injected"]:
        assert ps["reasons"] == ["feedback-lost"] and ps["ticks_to_detect_max"] >= 20
    # nmt-reset: the drive reboots; fault-reset configures it again (no daemon restart)
    nmt = rep["faults"]["nmt-reset"]
    assert nmt["recovered_by_restart"] == 0
    if nmt["injected"]:
        assert set(nmt["reasons"]) <= {"drive-rebooted", "feedback-lost", "heartbeat-lost"}
    b = rep["bad_requests"]
    assert b["sent"] > 20 and b["refused"] == b["sent"] and b["wrong"] == 0
    assert rep["moves"]["ok"] >= 5 and rep["moves"]["failed"] == 0
    assert rep["recording_complete"]
    segs = rep["segments"]
    assert rep["cycles"] == sum(s["ticks"] for s in segs) > 40 / 0.0005 * 0.5
    assert all(s["rows"] == s["ticks"] and s["daemon_rc"] == 0 for s in segs)
    assert len(segs) == 1                     # no restart: every fault recovered by reset
