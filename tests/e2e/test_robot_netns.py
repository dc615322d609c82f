"""A robot end to end over two CAN buses (root): python-can udp_multicast on two groups in one
private network namespace (hil/netns.py), two `servo-rt plant` processes (one per bus, the
multi-node plant file: bus 0 hosts nodes 1 and 2, bus 1 node 1, each the example's
harmonic-drive joint, the cyclic path in C), and `servo-rt run` with a [[buses]] configuration
of three joints. Checked through `servo-rt ctl`: one enable for the robot; a joint-space move
(`--joints`) ends every joint at its target, the references exactly; killing the plant of bus
1 faults the robot with feedback lost on j3, and every joint of the group stops in the same
cycle, torque zero."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import time
import tomllib
from pathlib import Path
from typing import Any

import pytest
from netns import NetNamespace, netns_available

from .daemon_helpers import EXAMPLE, PLANT_CFG, SERVO_RT, toml_value, wait_for

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

GROUPS = ("239.74.163.2", "239.74.163.3")
# a udp_multicast socket receives every group joined on its port (Linux IP_MULTICAST_ALL):
# one port per bus, as a real machine has one CAN controller per bus
PORTS = (43113, 43114)
PERIOD = 0.001       # two joints on one bus fit 1 ms at 1 Mbit/s (servo_rt.bus.plan)
# PID for 1 ms with one period of transport delay: rigid-body pole placement at 8 Hz,
# zeta 0.7, on J = J1 + J2 of the example joint (motor side, kg*m^2)
_J = 9.21e-6 + 2.56921875e-5
_W = 2 * math.pi * 8.0


def _toml(doc: dict[str, Any]) -> str:
    """TOML of a configuration document (tables, arrays of tables, scalars, inline arrays)."""
    out: list[str] = []

    def table(prefix: str, t: dict[str, Any], array: bool = False) -> None:
        out.append(f"[[{prefix}]]" if array else f"[{prefix}]")
        subs = []
        for k, v in t.items():
            if isinstance(v, dict):
                subs.append((k, v))
            else:
                out.append(f"{k} = {toml_value(v)}")
        for k, v in subs:
            table(f"{prefix}.{k}", v)

    for k, v in doc.items():
        if isinstance(v, list) and v and isinstance(v[0], dict):
            for item in v:
                table(k, item, array=True)
        elif isinstance(v, dict):
            table(k, v)
        else:
            out.insert(0, f"{k} = {toml_value(v)}")
    return "\n".join(out) + "\n"


def _configs(tmp: Path) -> tuple[Path, Path]:
    plant = tomllib.loads(PLANT_CFG.read_text())
    plant["nodes"] = [{"node_id": 1, "name": "j1", "bus": 0},
                      {"node_id": 2, "name": "j2", "bus": 0},
                      {"node_id": 1, "name": "j3", "bus": 1}]
    plant.setdefault("drive", {})["period_us"] = round(PERIOD * 1e6)
    plant["drive"]["sync_timeout_us"] = 1_000_000      # a VM stall is a late cycle, not a fault
    plant_path = tmp / "robot-plant.toml"
    plant_path.write_text(_toml(plant))
    doc = tomllib.loads(EXAMPLE.read_text())
    bus = doc.pop("bus")
    doc["buses"] = [{**bus, "name": f"can{b}", "channel": GROUPS[b],
                     "options": {"port": PORTS[b]}} for b in (0, 1)]
    doc["loop"].update(period_s=PERIOD, tpdo_wait=8.0, overrun="catch-up", overrun_fault_after=0,
                       feedback_timeout_ticks=20)
    ax0 = doc["axes"][0]
    ax0["heartbeat_timeout_s"] = 1.0
    ax0["sync_timeout_s"] = 1.0
    ax0["pid"].update(kp=_J * _W**2, ki=_J * _W**3 / 10, kd=2 * 0.7 * _J * _W, d_tau=PERIOD)
    doc["axes"] = [{**json.loads(json.dumps(ax0)), "name": n, "node_id": nid, "bus": b}
                   for n, nid, b in (("j1", 1, "can0"), ("j2", 2, "can0"), ("j3", 1, "can1"))]
    doc["control"]["socket"] = str(tmp / "ctl.sock")
    doc["telemetry"]["file"] = ""
    cfg_path = tmp / "robot.toml"
    cfg_path.write_text(_toml(doc))
    return plant_path, cfg_path


def test_a_robot_over_two_buses(tmp_path: Path) -> None:
    plant_cfg, cfg = _configs(tmp_path)
    sock = tmp_path / "ctl.sock"

    def ctl(*args: str) -> dict[str, Any]:
        # the control socket is a Unix socket: reachable from outside the namespace
        p = subprocess.run([SERVO_RT, "ctl", "--socket", str(sock), "--timeout", "20", *args],
                           capture_output=True, text=True, timeout=60, check=False)
        assert p.returncode == 0, p.stderr + p.stdout
        return json.loads(p.stdout)

    with NetNamespace() as ns:
        logs = [open(tmp_path / f"plant{b}.out", "wb") for b in (0, 1)]  # noqa: SIM115
        plants = [ns.popen([SERVO_RT, "plant", "--interface", "udp_multicast", "--channel",
                            GROUPS[b], "--port", str(PORTS[b]), "--config", str(plant_cfg),
                            "--bus", str(b), "--rt-priority", "70"], stdout=logs[b],
                           stderr=subprocess.STDOUT)
                  for b in (0, 1)]
        dlog = open(tmp_path / "daemon.out", "wb")  # noqa: SIM115
        daemon = ns.popen([SERVO_RT, "run", "--config", str(cfg), "--boot-timeout", "30"],
                          stdout=dlog, stderr=subprocess.STDOUT)
        out = tmp_path / "daemon.out"
        try:
            def up() -> bool:
                if daemon.poll() is not None:
                    raise RuntimeError(out.read_text(errors="replace"))
                return "servo-rt: ready" in out.read_text(errors="replace")

            wait_for(up, 60.0, what="the daemon's ready line")
            log = out.read_text()
            assert log.count("servo thread on: C on the udp_multicast socket") == 2, log
            ctl("enable")
            st = ctl("status", "--json")
            q0 = {n: a["position"] for n, a in st["axes"].items()}
            assert {n: a["bus"] for n, a in st["axes"].items()} == \
                {"j1": "can0", "j2": "can0", "j3": "can1"}
            target = {"j1": q0["j1"] + 2.0, "j2": q0["j2"] - 1.0, "j3": q0["j3"] + 0.5}
            names = ["j1", "j2", "j3"]
            reply = ctl("move", "--joints", ",".join(names),
                        ",".join(repr(target[n]) for n in names) + ":0.8")
            assert reply["joints"] == names

            def settled() -> dict[str, Any] | None:
                s = ctl("status", "--json")
                if s["state"] == "FAULT":
                    raise AssertionError(s)
                ok = s["state"] == "ENABLED" and all(
                    abs(s["axes"][n]["position"] - target[n]) < 0.05 for n in names)
                return s if ok else None

            st = wait_for(settled, 30.0, step=0.1, what="every joint at its target")
            for n in names:
                assert st["axes"][n]["reference"] == pytest.approx(target[n], abs=1e-9)
            # bus 1 falls silent: j3 loses its feedback, the robot stops
            plants[1].send_signal(signal.SIGKILL)
            plants[1].wait(10)
            st = wait_for(lambda: (s := ctl("status", "--json"))["state"] == "FAULT" and s,
                          30.0, step=0.1, what="FAULT")
            assert st["fault"]["reason"] == "feedback-lost", st
            assert st["fault"]["detail"].startswith("joint j3: no TPDO for 20 ticks"), st
            assert [st["axes"][n]["fault"] for n in names] == ["group", "group",
                                                               "feedback-lost"]
            assert all(st["axes"][n]["torque"] == 0.0 for n in names)
        finally:
            for p in (daemon, *plants):
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
                    try:
                        p.wait(20)
                    except subprocess.TimeoutExpired:
                        p.kill()
            for f in (*logs, dlog):
                f.close()
        time.sleep(0.1)
