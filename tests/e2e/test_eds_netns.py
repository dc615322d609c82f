"""Each of the three test EDS files end to end over udp_multicast in a private network
namespace (needs root): the simulated drive impersonates the device (``servo-rt plant
--eds``), ``servo-rt drive inspect`` reads it live by SDO, ``servo-rt run`` boots it from that
EDS in the device's mode, maps its PDOs, enables it and moves it through ``servo-rt ctl``.

* csp-csv-cst.eds in CSP: the drive closes the loops, the feed-forward goes as torque offset
  0x60B2 and the reference velocity as velocity offset 0x60B1;
* pp-pv-ip.eds in IP: 0x60C1:1 every cycle, 0x60C2 = the period;
* four-pdo-noscale.eds in CST: no 0x608F/0x6091 (the configuration's scaling is used).

The scaling of the daemon's configuration is what the live node reports (0x608F, 0x6091,
0x6076, by ``drive inspect``): a mismatch would be refused at boot. The final position is
checked in the drive's own log (not the daemon's view)."""
from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

import pytest
from netns import NetNamespace, netns_available

from servo_rt.canopen.description import DriveDescription
from servo_rt.daemon.state import timing_fault

from .daemon_helpers import (
    CHANNEL,
    PLANT_CFG,
    SERVO_RT,
    Rig,
    Stalled,
    axis_config,
    retry_stalls,
    wait_for,
)
from .test_daemon_netns import LOCKSTEP  # in lockstep: a VM stall is a late tick, no fault

_ok, _why = netns_available()
pytestmark = [pytest.mark.netns, pytest.mark.skipif(not _ok, reason=_why)]

EDS_DIR = Path(str(files("servo_rt.data") / "eds"))
MOVE_Q, MOVE_T = 20.0, 1.0          # rad (motor side), s
HOLD_S = 0.6                        # s held after the move before the check
POS_TOL_COUNTS = 5                  # final position, drive log (measured: within 1 count)


@dataclass
class EdsRig(Rig):
    eds: str = ""

    def start_plant(self) -> None:
        out = open(self.tmp / "plant.out", "wb")  # noqa: SIM115 (closed in close())
        self._files.append(out)
        self.plant = self.ns.popen([SERVO_RT, "plant", "--interface", self.interface,
                                    "--channel", self.channel, "--config", str(PLANT_CFG),
                                    "--eds", self.eds, "--log", str(self.drive_log),
                                    "--rt-priority", "70"],
                                   stdout=out, stderr=subprocess.STDOUT)


def run_inspect(ns: Any, eds: str, *extra: str) -> str:
    """``servo-rt drive inspect`` against the running plant (node 1): its output."""
    r = ns.run([SERVO_RT, "drive", "inspect", "--eds", eds, "--interface", "udp_multicast",
                "--channel", CHANNEL, "--node-id", "1", "--timeout", "6", *extra],
               capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return str(r.stdout)


def inspect_live(ns: Any, eds: str) -> tuple[str, dict[str, Any]]:
    """The inspector's text and its TOML block, read from the live node."""
    text, _, block = run_inspect(ns, eds).partition("# --- a configuration to start from")
    return text, tomllib.loads(block.split("\n", 1)[1])


def daemon_config(eds: str, mode: str, live: dict[str, Any]) -> str:
    """The example configuration (its feed-forward and, in CST, its PID) with the device's
    EDS, mode and the scaling the live node reported."""
    ax = live["axes"][0]
    over = {k: dict(v) for k, v in LOCKSTEP.items()}
    over["axes"].update(gear_ratio=ax["gear_ratio"], rated_torque_nm=ax["rated_torque_nm"],
                        mode=mode)
    over["axes.encoder"] = {"counts_per_rev": ax["encoder"]["counts_per_rev"]}
    text = axis_config(over)
    text = re.sub(r'(?m)^(mode = "[a-z]+".*)$', lambda m: f'eds = "{eds}"\n{m.group(1)}', text,
                  count=1)
    if mode != "cst":                  # the drive closes the loops: no PID
        text = re.sub(r"(?ms)^\[axes\.pid\].*?(?=^\[)", "", text)
    return text


@contextmanager
def plant_rig(tmp: Path, eds: str) -> Iterator[tuple[Any, EdsRig]]:
    """A namespace with the plant impersonating ``eds`` running; the daemon is the test's."""
    tmp.mkdir(parents=True, exist_ok=True)
    with NetNamespace() as ns:
        r = EdsRig(ns=ns, tmp=tmp, config=tmp / "axis.toml", socket=tmp / "control.sock",
                   drive_log=tmp / "drive.csv", record=tmp / "run.npz", eds=eds)
        try:
            r.start_plant()
            yield ns, r
        finally:
            for p in (r.daemon, r.plant):
                if p is not None and p.poll() is None:
                    ns.stop(p)
            r.close()


@pytest.mark.parametrize(("name", "mode", "expect"), [
    ("csp-csv-cst", "csp", ["RPDO1 0x6040+0x607A+0x60B2", "RPDO2 0x60B1"]),
    ("csp-csv-cst", "csv", ["RPDO1 0x6040+0x60FF+0x60B2"]),
    ("pp-pv-ip", "ip", ["RPDO1 0x6040+0x60C1:1"]),
    ("four-pdo-noscale", "cst", ["RPDO1 0x6040+0x6071"]),
])
def test_boot_configure_and_move(tmp_path: Path, name: str, mode: str,
                                 expect: list[str]) -> None:
    eds = str(EDS_DIR / f"{name}.eds")

    def scenario(attempt: int) -> dict[str, Any]:
        with plant_rig(tmp_path / f"try{attempt}", eds) as (ns, r):
            text, live = inspect_live(ns, eds)
            layout = next(ln for ln in text.splitlines() if ln.startswith(f"  {mode} "))
            assert "fits:" in layout and all(e in layout for e in expect), layout
            r.config.write_text(daemon_config(eds, mode, live))
            r.start_daemon()
            r.ctl("enable")
            reply = json.loads(r.ctl("move", f"{MOVE_Q!r}:{MOVE_T!r}").stdout)
            assert reply["state"] == "MOVING", reply
            r.wait_state(("ENABLED",))
            r.wait_status(lambda st: st["t"] >= reply["t_end"] + HOLD_S, 60.0, "the hold")
            status = r.status()
            if timing_fault(status):
                raise Stalled(timing_fault(status))
            assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
            assert r.stop_plant() == 0, r.plant_output()
            return {"status": status, "drive": r.drive_rows(), "reply": reply,
                    "daemon": r.daemon_output(), "live": live}

    data, notes = retry_stalls(scenario)
    drv, st = data["drive"], data["status"]
    assert st["state"] == "ENABLED" and st["fault"] is None, st
    enabled = [i for i, s in enumerate(drv["state"]) if s == "OPERATION_ENABLED"]
    assert enabled, "the drive was never enabled"
    k_last = enabled[-1]
    err = drv["motor_q"][k_last] - MOVE_Q
    err_counts = err / (2 * math.pi / data["live"]["axes"][0]["encoder"]["counts_per_rev"])
    print(f"\n{name} in {mode}: {'; '.join(notes) or 'no retries'}; final motor position "
          f"error {err:+.3g} rad ({err_counts:+.1f} counts) {HOLD_S} s after the move; "
          f"daemon following error {st['axes']['joint1']['following_error']:.3g} rad")
    # the daemon booted the device from its EDS, in its mode
    assert f"booted in {mode} ({DriveDescription(eds).name})" in data["daemon"], data["daemon"]
    assert abs(err_counts) <= POS_TOL_COUNTS, err_counts
    assert drv["state"][-1] in ("READY_TO_SWITCH_ON", "SWITCH_ON_DISABLED", "SWITCHED_ON")


@pytest.mark.parametrize("name", ["csp-csv-cst", "pp-pv-ip", "four-pdo-noscale"])
def test_the_inspected_block_runs_as_is(tmp_path: Path, name: str) -> None:
    """``servo-rt drive inspect --toml`` against the live node, then ``servo-rt run --config``
    on that output unchanged: it boots, enables and holds, and stops on SIGTERM."""
    eds = str(EDS_DIR / f"{name}.eds")

    def scenario(attempt: int) -> dict[str, Any]:
        with plant_rig(tmp_path / f"try{attempt}", eds) as (ns, r):
            block = run_inspect(ns, eds, "--toml")
            r.config.write_text(block)
            r.socket = Path(tomllib.loads(block)["control"]["socket"])
            d_out = open(r.tmp / "daemon.out", "wb")  # noqa: SIM115 (closed in close())
            r._files.append(d_out)
            r.daemon = ns.popen([SERVO_RT, "run", "--config", str(r.config)],
                                stdout=d_out, stderr=subprocess.STDOUT)
            def up() -> bool:
                if r.daemon is not None and r.daemon.poll() is not None:
                    raise AssertionError(f"servo-rt run exited ({r.daemon.returncode}):\n"
                                         f"{r.daemon_output()}")
                return "servo-rt: ready" in r.daemon_output()

            wait_for(up, 60.0, what="the daemon's ready line")
            r.ctl("enable")
            st = r.wait_state(("ENABLED",))
            if timing_fault(st):
                raise Stalled(timing_fault(st))
            assert r.signal_daemon(signal.SIGTERM) == 0, r.daemon_output()
            return {"status": st, "config": block}

    data, _ = retry_stalls(scenario)
    assert data["status"]["state"] == "ENABLED" and data["status"]["fault"] is None
    assert f'eds = "{eds}"' in data["config"]
