"""The simulated 6-joint arm end to end over three buses (root: a private network namespace,
three udp_multicast groups on three ports, three `servo-rt plant` processes of two joints
each, one `servo-rt run` of data/robot6-sim.toml).

* `servo-rt demo --robot`: a joint-space trapezoid out and septic + FF back; every joint's
  reference starts and arrives on the same tick, each joint's CAN run equals the offline
  simulation of that joint alone, the septic suppresses the residual vibration of every
  joint, every drive saw one SYNC per cycle, the recording holds every joint.
* A fault of joint 4 (wrist1) mid-move: the node is sent NMT Enter Pre-operational (any bus
  participant can), leaves Operational with its torque on and faults itself (EMCY 0x8100);
  all six joints stop on the same tick, torque zero, drives disabled, status names wrist1.
"""
from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from netns import NetNamespace, netns_available

from .daemon_helpers import SERVO_RT, wait_for

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]


def _timing_skip(text: str) -> None:
    if "timing FAULT" in text:
        pytest.skip("this machine stalled the loop in every attempt (a timing FAULT, see "
                    "servo_rt.daemon.state.timing_fault): not what this test checks")


def test_the_robot_demo_moves_six_joints_together_over_three_buses(tmp_path: Path) -> None:
    p = subprocess.run([SERVO_RT, "demo", "--robot", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, check=False)
    print(p.stdout[-4000:])
    if p.returncode != 0:
        _timing_skip(p.stderr)
    assert p.returncode == 0, p.stderr[-4000:]
    rep = json.loads((tmp_path / "robot.json").read_text())
    for key, sp in rep["spread"].items():
        assert sp["start_ticks"] == 0 and sp["arrival_ticks"] == 0, (key, sp)
    assert len(rep["joints"]) == 6
    ticks = {j["record_ticks"] for j in rep["joints"].values()}
    assert len(ticks) == 1                              # every joint recorded every tick
    for name, j in rep["joints"].items():
        m = j["moves"]
        tr, se = m["trapezoid_pid"], m["septic_ff_pid"]
        for mv in (tr, se):
            can, off = mv["can"], mv["offline"]
            if can["glitches_in_window"] or can["skipped_deadlines"]:
                print(f"{name}: {can['glitches_in_window']:.0f} late ticks in the window; "
                      "CAN vs offline not compared")
                continue
            assert can["residual_accel_rms"] == pytest.approx(off["residual_accel_rms"],
                                                              rel=0.15), name
            assert can["tracking_rms"] == pytest.approx(off["tracking_rms"], rel=0.05), name
        assert tr["can"]["residual_accel_rms"] > 10 * se["can"]["residual_accel_rms"], name
        assert abs(se["can"]["final_link_error"]) < 1e-3 * abs(se["distance_rad"]) * 20, name
    for bus, s in rep["syncs"].items():
        assert s["gaps"] == 0 and s["repeats"] == 0, (bus, s)
        assert len(set(s["first"])) == 1 and len(set(s["last"])) == 1, (bus, s)
    assert all(b["load"] <= 1.0 for b in rep["bus_load"])
    assert (tmp_path / "robot-run.npz").exists()


def test_a_fault_of_joint_4_stops_all_six_on_the_same_tick(tmp_path: Path) -> None:
    import can

    from servo_rt.canopen.frames import NmtCommand, encode_nmt
    from servo_rt.demo.analysis import DriveLog
    from servo_rt.demo.robot import RobotSession
    from servo_rt.demo.robot_config import GROUPS, PORTS
    from servo_rt.demo.session import DemoFailure

    out = tmp_path
    lines: list[str] = []
    with NetNamespace() as ns, ns.inside(), tempfile.TemporaryDirectory() as work:
        # children started from this thread are in the namespace too
        s = RobotSession(out, Path(work), "udp_multicast", GROUPS, PORTS, lines.append)
        try:
            try:
                s.start()
            except DemoFailure as exc:
                _timing_skip(str(exc))
                raise
            c = s._c()
            q0 = s.enable_all()
            names = list(q0)
            c.request("move", joints=names,
                      waypoints=[{"q": [q0[n] + (20.0 if i % 2 else -20.0)
                                        for i, n in enumerate(names)], "T": 3.0}])
            time.sleep(0.6)
            st = c.status()
            if st["state"] != "MOVING":
                _timing_skip(json.dumps(st.get("fault")))
            assert st["state"] == "MOVING", st
            with can.Bus(interface="udp_multicast", channel=GROUPS[1], port=PORTS[1]) as bus:
                bus.send(can.Message(arbitration_id=0, is_extended_id=False,
                                     data=encode_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, 4)))
            st = wait_for(lambda: (x := c.status())["state"] == "FAULT" and x, 20.0,
                          step=0.05, what="FAULT")
            time.sleep(0.3)
            st = c.status()
            print(json.dumps(st["fault"]), {n: a["fault"] for n, a in st["axes"].items()})
            assert "wrist1" in st["fault"]["detail"], st["fault"]
            assert st["axes"]["wrist1"]["fault"] != "group"
            assert [st["axes"][n]["fault"] for n in names if n != "wrist1"] == ["group"] * 5
            assert all(a["torque"] == 0.0 for a in st["axes"].values())
        finally:
            s.stop()
            s.close()
    # the drives' own logs (one row per SYNC, the same SYNC count on every bus): every node's
    # applied torque is zero from the same SYNC on, and 10 SYNCs later no drive is enabled
    zero_from: dict[str, int] = {}
    logs = {}
    for b, pair in enumerate((("base", "shoulder"), ("elbow", "wrist1"), ("wrist2", "wrist3"))):
        for n in pair:
            d = logs[n] = DriveLog.read(s.drive_log_of(b, n))
            nz = np.flatnonzero(d.torque_cmd != 0.0)
            assert nz.size and nz[-1] + 1 < len(d), n
            zero_from[n] = int(d.k[nz[-1] + 1])
    print("first SYNC of zero torque for good:", zero_from)
    # wrist1's drive took its own torque off at its fault and stopped its TPDOs (Pre-
    # operational); the servo thread stopped the other five on the SYNC of the cycle that read
    # the drive's EMCY (the simulated drive sends it from its Python side: a few ms on a
    # loaded VM), at the latest when feedback_timeout_ticks had passed without a TPDO
    k_stop = zero_from["base"]
    assert {v for n, v in zero_from.items() if n != "wrist1"} == {k_stop}, zero_from
    assert 0 <= k_stop - zero_from["wrist1"] <= 21, zero_from
    for n, d in logs.items():
        i = int(np.searchsorted(d.k, k_stop + 10))
        assert d.state[i] != "OPERATION_ENABLED", (n, d.k[i], d.state[i])
