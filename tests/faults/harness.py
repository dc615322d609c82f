"""Shared harness of the bus fault scenarios: the daemon and the simulated drive on two
udp_multicast buses in one private network namespace, with ``servo-rt inject`` between them.

    daemon (port DAEMON_PORT) <-> servo-rt inject --schedule S <-> servo-rt plant (DRIVE_PORT)

The loop runs at PERIOD = 2 ms (the injector is Python: bench/test_inject_latency.py measures
what it adds), in lockstep (tpdo_wait 0.9 periods: a TPDO that comes later than that is stale
for this tick, which is what the injector's faults are about), with the PID of the tune rule for 2 ms
and one period of transport delay (servo_rt.tune.design: 1.6 Hz, PM 62 deg, GM 7.8 dB) and
the plant's friction as friction feed-forward. The drive's SYNC watchdog and the heartbeat timeout are wide (1 s), so only the faults
the scenario injects trip the loop; feedback_timeout_ticks is the scenario's.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import tomllib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from servo_rt.plant import HdArmParams
from tests.e2e.daemon_helpers import (
    CHANNEL,
    PLANT_CFG,
    SERVO_RT,
    Rig,
    axis_config,
    designed_pid,
    wait_for,
)

PERIOD = 0.002                       # s
DAEMON_PORT, DRIVE_PORT = 43213, 43214   # tests/e2e/test_robot_netns.py uses 43113/43114
MOVE = (40.0, 1.0)                   # rad motor side, s

BASE: dict[str, dict[str, Any]] = {
    "loop": {"period_s": PERIOD, "tpdo_wait": 0.9, "overrun": "catch-up",
             "overrun_fault_after": 0, "feedback_timeout_ticks": 5, "switch_interval_s": 0.0},
    "axes": {"heartbeat_timeout_s": 1.0, "sync_timeout_s": 1.0},
    "axes.pid": designed_pid(PERIOD),
    # the example plant's own Coulomb friction (HdArmParams tc_m, w_c; its viscous b_m is the
    # feed-forward's b1): without it these low-bandwidth gains leave the arm stuck short
    "axes.friction": {"tau_c": HdArmParams().tc_m, "v_eps": HdArmParams().w_c, "b": 0.0},
    "axes.limits": {"following_error_rad": 30.0},
}


def merged(*parts: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for p in parts:
        for sec, kv in p.items():
            out.setdefault(sec, {}).update(kv)
    return out


def schedule_toml(doc: Mapping[str, Any]) -> str:
    """TOML of a schedule: top-level scalars, then [[rule]] and [[inject]] tables."""
    from tests.e2e.daemon_helpers import toml_value

    lines = [f"{k} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, list)
             or not v or not isinstance(v[0], dict)]
    for key in ("rule", "inject"):
        for t in doc.get(key, []):
            lines.append(f"[[{key}]]")
            lines += [f"{k} = {toml_value(v)}" for k, v in t.items()]
    return "\n".join(lines) + "\n"


@dataclass
class FaultRig(Rig):
    """A Rig whose plant listens on the drive side; the injector sits between."""

    plant_config: Path = PLANT_CFG
    injector: subprocess.Popen[Any] | None = None
    summary_path: Path | None = None

    def start_plant(self) -> None:
        out = open(self.tmp / "plant.out", "wb")  # noqa: SIM115 (closed in close())
        self._files.append(out)
        self.plant = self.ns.popen([SERVO_RT, "plant", "--interface", "udp_multicast",
                                    "--channel", CHANNEL, "--port", str(DRIVE_PORT),
                                    "--config", str(self.plant_config), "--log",
                                    str(self.drive_log), "--rt-priority", "70"],
                                   stdout=out, stderr=subprocess.STDOUT)

    def start_injector(self, schedule: Path) -> None:
        out = open(self.tmp / "inject.out", "wb")  # noqa: SIM115 (closed in close())
        self._files.append(out)
        self.summary_path = self.tmp / "inject.json"
        self.injector = self.ns.popen([SERVO_RT, "inject", "--schedule", str(schedule),
                                       "--daemon-side", f"{CHANNEL}:{DAEMON_PORT}",
                                       "--drive-side", f"{CHANNEL}:{DRIVE_PORT}",
                                       "--summary", str(self.summary_path),
                                       "--rt-priority", "60"],
                                      stdout=out, stderr=subprocess.STDOUT)

        def up() -> bool:
            if self.injector is not None and self.injector.poll() is not None:
                raise RuntimeError(f"servo-rt inject exited: {self.injector_output()}")
            return "servo-rt inject: ready" in self.injector_output()

        wait_for(up, 30.0, what="the injector's ready line")

    def injector_output(self) -> str:
        p = self.tmp / "inject.out"
        return p.read_text(errors="replace") if p.exists() else ""

    def arm(self) -> None:
        assert self.injector is not None
        os.kill(self.injector.pid, signal.SIGUSR1)

    def stop_injector(self, timeout: float = 30.0) -> dict[str, Any]:
        """SIGTERM; the injector's JSON summary."""
        assert self.injector is not None and self.summary_path is not None
        if self.injector.poll() is None:
            os.kill(self.injector.pid, signal.SIGTERM)
        rc = self.injector.wait(timeout)
        self.ns.forget(self.injector)
        assert rc == 0, self.injector_output()
        return json.loads(self.summary_path.read_text())

    def fault_events(self) -> list[str]:
        """The daemon's FAULT log lines (one per fault it reported)."""
        return [ln for ln in self.daemon_output().splitlines() if re.search(r"\bFAULT ", ln)]


def plant_config(tmp: Path) -> Path:
    """The example plant at PERIOD, its SYNC watchdog wide (a VM stall is no fault)."""
    from tests.e2e.test_robot_netns import _toml

    doc = tomllib.loads(PLANT_CFG.read_text())
    doc.setdefault("drive", {})["period_us"] = round(PERIOD * 1e6)
    doc["drive"]["sync_timeout_us"] = 1_000_000
    p = tmp / "plant.toml"
    p.write_text(_toml(doc))
    return p


@contextmanager
def fault_rig(ns: Any, tmp: Path, schedule: Mapping[str, Any],
              overrides: Mapping[str, Mapping[str, Any]] | None = None,
              name: str = "run") -> Iterator[FaultRig]:
    """Injector, plant, daemon (in that order) in ``ns``; the daemon's bus on DAEMON_PORT."""
    d = tmp / name
    d.mkdir(parents=True, exist_ok=True)
    text = axis_config(merged(BASE, overrides or {}))
    text = re.sub(r"(?m)^(channel = .*)$", rf"\1\noptions = {{ port = {DAEMON_PORT} }}", text,
                  count=1)
    cfg = d / "axis.toml"
    cfg.write_text(text)
    sched = d / "schedule.toml"
    sched.write_text(schedule_toml({"period_s": PERIOD, **schedule}))
    r = FaultRig(ns=ns, tmp=d, config=cfg, socket=d / "control.sock", drive_log=d / "drive.csv",
                 record=d / "run.npz", plant_config=plant_config(d))
    try:
        r.start_injector(sched)
        r.start_plant()
        r.start_daemon()
        yield r
    finally:
        for p in (r.daemon, r.plant, r.injector):
            if p is not None and p.poll() is None:
                ns.stop(p)
        r.close()
