"""Runs INSIDE the virtme-ng VM (tests/e2e/test_eds_vm.py): a device described by its own EDS
over real SocketCAN vcan0. The simulated drive impersonates data/eds/csp-csv-cst.eds
(``servo-rt plant --eds``), ``servo-rt drive inspect`` reads it live by SDO, and ``servo-rt
run`` boots it from that EDS in CSP (the drive closes the loops, the feed-forward as torque
offset 0x60B2, the reference velocity as 0x60B1), enables it and moves it through
``servo-rt ctl``; then SIGTERM. At the VM's 10 ms period with its watchdogs
(daemon_helpers.VM_OVERRIDES) and drive-loop gains for that period. Writes out/result.json; the files of the run in out/run/."""
from __future__ import annotations

import argparse
import json
import math
import re
import signal
import subprocess
import sys
import tempfile
import tomllib
import traceback
from importlib.resources import files
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from daemon_helpers import (
    PLANT_CFG,
    SERVO_RT,
    VM_MOVE,
    VM_OVERRIDES,
    LocalProcesses,
    Rig,
    axis_config,
)

EDS = str(Path(str(files("servo_rt.data") / "eds")) / "csp-csv-cst.eds")
MODE = "csp"
# the drive's own loop at the VM's 10 ms period (its defaults are for 0.5 ms and would be
# unstable here: kd / J * dt = 5.7): PD by rigid-body pole placement at 5 Hz, zeta 0.7, on
# J = J1 + J2 of the example joint (motor side), and a velocity-loop integral for friction
_J = 9.21e-6 + 2.56921875e-5
_W = 2 * math.pi * 5.0
CSP_GAINS = {"csp_kp": _J * _W**2, "csp_kd": 2 * 0.7 * _J * _W, "csp_tn": 0.3}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True)
    out = Path(ap.parse_args().out)
    d = out / "run"
    d.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"errors": [], "eds": EDS, "mode": MODE}
    ns = LocalProcesses()
    r = Rig(ns=ns, tmp=d, config=d / "axis.toml",
            socket=Path(tempfile.mkdtemp(prefix="servo-rt-")) / "control.sock",
            drive_log=d / "drive.csv", record=d / "run.npz", interface="socketcan",
            channel="vcan0", boot_timeout=300.0)
    try:
        plant_toml = d / "plant.toml"
        # the EDS has no 0x2010, so the daemon cannot set the SYNC watchdog of the drive
        # that impersonates it: the plant gets the VM's value from its file (with the 50 ms
        # default, one CI run's VM stall faulted the move with EMCY 0x8700)
        drive = {**CSP_GAINS,
                 "sync_timeout_us": int(VM_OVERRIDES["axes"]["sync_timeout_s"] * 1e6)}
        plant_toml.write_text(re.sub(r"(?m)^\[drive\]$", "[drive]\n" + "\n".join(
            f"{k} = {v!r}" for k, v in drive.items()), PLANT_CFG.read_text(), count=1))
        res["csp_gains"] = CSP_GAINS
        plant_out = open(d / "plant.out", "wb")  # noqa: SIM115 (closed below)
        r.plant = ns.popen([SERVO_RT, "plant", "--interface", "socketcan", "--channel", "vcan0",
                            "--config", str(plant_toml), "--eds", EDS, "--log",
                            str(r.drive_log)], stdout=plant_out, stderr=subprocess.STDOUT)
        insp = subprocess.run([SERVO_RT, "drive", "inspect", "--eds", EDS, "--interface",
                               "socketcan", "--channel", "vcan0", "--node-id", "1",
                               "--timeout", "60"], capture_output=True, text=True,
                              timeout=600, check=False)
        res["inspect"] = insp.stdout + insp.stderr
        if insp.returncode != 0:
            raise RuntimeError(f"drive inspect: exit {insp.returncode}: {res['inspect']}")
        block = insp.stdout.partition("# --- a configuration to start from")[2]
        live = tomllib.loads(block.split("\n", 1)[1])["axes"][0]
        over = {k: dict(v) for k, v in VM_OVERRIDES.items()}
        over.pop("axes.pid")
        over["loop"]["exchange"] = "auto"          # the servo thread on the vcan socket
        over["loop"]["mlockall"] = False           # seconds to minutes in the emulated VM
        over["axes"].update(gear_ratio=live["gear_ratio"],
                            rated_torque_nm=live["rated_torque_nm"], mode=MODE)
        over["axes.encoder"] = {"counts_per_rev": live["encoder"]["counts_per_rev"]}
        text = axis_config(over)
        text = re.sub(r'(?m)^(mode = "[a-z]+".*)$', lambda m: f'eds = "{EDS}"\n{m.group(1)}',
                      text, count=1)
        text = re.sub(r"(?ms)^\[axes\.pid\].*?(?=^\[)", "", text)   # the drive's loops
        r.config.write_text(text)
        r.start_daemon()
        res["enable"] = r.ctl("enable", timeout=120).stdout
        q, T = VM_MOVE
        reply = json.loads(r.ctl("move", f"{q!r}:{T!r}", timeout=120).stdout)
        res["move"] = reply
        st = r.wait_state(("ENABLED", "FAULT"), timeout=300)
        if st["state"] == "ENABLED":
            r.wait_status(lambda s: s["t"] >= reply["t_end"] + 2.0, 300, "the hold")
        res["status"] = r.status()
        res["daemon_log"] = r.daemon_output()[-6000:]
        res["daemon_rc"] = r.signal_daemon(signal.SIGTERM, timeout=120)
        res["plant_rc"] = r.stop_plant(timeout=60)
        plant_out.close()
    except Exception:   # noqa: BLE001 -- reported to the host test
        res["errors"].append(traceback.format_exc())
        res["daemon_log"] = r.daemon_output()[-6000:]
    finally:
        for p in (r.daemon, r.plant):
            if p is not None and p.poll() is None:
                ns.stop(p)
        r.close()
    (out / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return 0 if not res["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())
