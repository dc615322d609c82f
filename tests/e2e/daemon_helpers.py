"""Shared helpers of the daemon end-to-end tests (test_daemon_netns.py, test_daemon_vm.py).

:func:`axis_config` writes a daemon configuration from the shipped example
(``servo_rt/data/axis-sim.toml``) with per-test overrides; :class:`Rig` is one simulated drive
(``servo-rt plant``) plus one daemon (``servo-rt run``) inside a private network namespace
(hil/netns.py), with ``servo-rt ctl`` and a raw-socket client for the control socket.

The figures the tests compare (docs/plant.md, src/servo_rt/data/plant-sim.toml):
motor encoder 65536 counts/rev (one count = 2*pi/65536 = 9.59e-5 rad, motor side), target
torque 0x6071 in per mille of the rated torque 0.318 N*m (one step = 3.18e-4 N*m).
"""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.daemon.state import timing_fault

REPO = Path(__file__).resolve().parents[2]
DATA = REPO / "src" / "servo_rt" / "data"
EXAMPLE = DATA / "axis-sim.toml"
PLANT_CFG = DATA / "plant-sim.toml"
SERVO_RT = str(Path(sys.executable).with_name("servo-rt"))
CHANNEL = "239.74.163.2"          # python-can's IPv4 group (hil/netns.py UDP_MULTICAST_CHANNEL)

COUNTS_PER_REV = 65536
RAD_PER_COUNT = 2 * math.pi / COUNTS_PER_REV      # motor side
RATED_TORQUE = 0.318                              # N*m, 0x6076 = 318 mN*m
TAU_QUANTUM = RATED_TORQUE / 1000.0               # N*m per per mille

STATE_NAMES = ("IDLE", "ENABLED", "MOVING", "STOPPING", "FAULT")  # servo_rt.daemon.state.State


# ------------------------------------------------------------------------------ configuration
def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML for {v!r}")


def axis_config(overrides: Mapping[str, Mapping[str, Any]], base: Path = EXAMPLE) -> str:
    """The example configuration with ``overrides[section][key] = value`` replaced in place
    (``section`` as written in the file's header, e.g. "loop", "axes.limits"). Every key must
    already exist in that section: a typo is an error here, not a silently unused key. A
    section the file does not have at all (e.g. "axes.friction") is appended as a new table
    (of the last [[axes]])."""
    lines = base.read_text().splitlines()
    section = ""
    seen: set[str] = set()
    todo = {(s, k): v for s, kv in overrides.items() for k, v in kv.items()}
    for i, ln in enumerate(lines):
        head = re.match(r"^\s*\[\[?([^\]]+)\]\]?", ln)
        if head:
            section = head.group(1).strip()
            seen.add(section)
            continue
        m = re.match(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)(.*)$", ln)
        if m and (section, m.group(2)) in todo:
            lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}" \
                       f"{toml_value(todo.pop((section, m.group(2))))}"
    missing = sorted(k for k in todo if k[0] in seen)
    if missing:
        raise KeyError(f"not in {base.name}: {missing}")
    for sec in dict.fromkeys(s for s, _ in todo):
        lines += ["", f"[{sec}]"] + [f"{k} = {toml_value(v)}" for (s, k), v in todo.items()
                                     if s == sec]
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------ control socket
def raw_exchange(path: Path | str, data: bytes, n_replies: int = 1,
                 timeout: float = 10.0) -> list[dict[str, Any]]:
    """Send raw bytes on a fresh connection, read ``n_replies`` JSON lines."""
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout)
    try:
        s.connect(str(path))
        s.sendall(data)
        f = s.makefile("rb")
        return [json.loads(f.readline()) for _ in range(n_replies)]
    finally:
        s.close()


def wait_for(pred: Callable[[], Any], timeout: float, step: float = 0.02,
             what: str = "condition") -> Any:
    """Poll ``pred`` until truthy. ``timeout`` is a bound against hangs, never an assert on
    how fast something happened (the tests must not flake on a slow VM)."""
    end = time.monotonic() + timeout
    while True:
        v = pred()
        if v:
            return v
        if time.monotonic() > end:
            raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(step)


# ------------------------------------------------------------------------------ the rig
@dataclass
class Rig:
    """One plant + one daemon in one namespace. Files under ``tmp``."""

    ns: Any                       # hil/netns.py NetNamespace
    tmp: Path
    config: Path
    socket: Path
    drive_log: Path
    record: Path
    interface: str = "udp_multicast"
    channel: str = CHANNEL
    boot_timeout: float = 60.0    # s, bound on the daemon's start (the VM is ~30x slower)
    plant: subprocess.Popen[Any] | None = None
    daemon: subprocess.Popen[Any] | None = None
    daemon_rc: int | None = None
    plant_rc: int | None = None
    _files: list[Any] = field(default_factory=list)

    # ---- processes
    def start_plant(self) -> None:
        out = open(self.tmp / "plant.out", "wb")  # noqa: SIM115 (closed in close())
        self._files.append(out)
        self.plant = self.ns.popen([SERVO_RT, "plant", "--interface", self.interface,
                                    "--channel", self.channel, "--config", str(PLANT_CFG),
                                    "--log", str(self.drive_log), "--rt-priority", "70",
                                    "--verbose"],   # plant.out: its counters at the end
                                   stdout=out, stderr=subprocess.STDOUT)

    def start_daemon(self) -> None:
        out = open(self.tmp / "daemon.out", "wb")  # noqa: SIM115 (closed in close())
        self._files.append(out)
        self.daemon = self.ns.popen([SERVO_RT, "run", "--config", str(self.config),
                                     "--socket", str(self.socket), "--record", str(self.record),
                                     "--boot-timeout", str(self.boot_timeout / 2)],
                                    stdout=out, stderr=subprocess.STDOUT)
        boot_timeout = self.boot_timeout

        def up() -> bool:
            if self.daemon is not None and self.daemon.poll() is not None:
                raise RuntimeError(f"servo-rt run exited ({self.daemon.returncode}):\n"
                                   f"{self.daemon_output()}")
            return "servo-rt: ready" in self.daemon_output()

        wait_for(up, boot_timeout, what="the daemon's ready line")

    def daemon_output(self) -> str:
        p = self.tmp / "daemon.out"
        return p.read_text(errors="replace") if p.exists() else ""

    def plant_output(self) -> str:
        p = self.tmp / "plant.out"
        return p.read_text(errors="replace") if p.exists() else ""

    def signal_daemon(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        assert self.daemon is not None
        if self.daemon.poll() is None:
            os.kill(self.daemon.pid, sig)
        self.daemon_rc = self.daemon.wait(timeout)
        self.ns.forget(self.daemon)
        return self.daemon_rc

    def stop_plant(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int:
        assert self.plant is not None
        if self.plant.poll() is None:
            os.kill(self.plant.pid, sig)
        self.plant_rc = self.plant.wait(timeout)
        self.ns.forget(self.plant)
        return self.plant_rc

    # ---- control
    def ctl(self, *args: str, check: bool = True, timeout: float = 60.0) -> \
            subprocess.CompletedProcess[str]:
        """``servo-rt ctl --socket S ARGS`` (the command-line client, as a user runs it)."""
        r = subprocess.run([SERVO_RT, "ctl", "--socket", str(self.socket), *args],
                           capture_output=True, text=True, timeout=timeout, check=False)
        if check and r.returncode:
            why = timing_fault(self.status()) if self.daemon and self.daemon.poll() is None \
                else None
            if why:
                raise Stalled(f"servo-rt ctl {args[0]}: {why}")
            raise AssertionError(f"servo-rt ctl {' '.join(args)} -> {r.returncode}:\n"
                                 f"{r.stdout}{r.stderr}\n--- daemon:\n{self.daemon_output()}")
        return r

    def request(self, doc: Mapping[str, Any]) -> dict[str, Any]:
        (reply,) = raw_exchange(self.socket, (json.dumps(doc) + "\n").encode())
        return reply

    def status(self) -> dict[str, Any]:
        r = self.request({"cmd": "status"})
        assert r["ok"], r
        return r["result"]

    def wait_status(self, pred: Callable[[dict[str, Any]], bool], timeout: float = 60.0,
                    what: str = "status", stalls: bool = True) -> dict[str, Any]:
        """Poll status until ``pred(status)``; that status. With ``stalls``, a timing FAULT
        (timing_fault) on the way raises Stalled."""
        def probe() -> dict[str, Any] | None:
            st = self.status()
            if pred(st):
                return st
            if stalls and st["state"] == "FAULT":
                why = timing_fault(st)
                if why:
                    raise Stalled(f"waiting for {what}: {why}")
                raise AssertionError(f"FAULT waiting for {what}: {st}\n{self.daemon_output()}")
            return None

        return wait_for(probe, timeout, step=0.02, what=what)

    def wait_state(self, states: tuple[str, ...], timeout: float = 60.0,
                   stalls: bool = True) -> dict[str, Any]:
        return self.wait_status(lambda st: st["state"] in states, timeout, f"state in {states}",
                                stalls)

    # ---- results
    def drive_rows(self) -> dict[str, np.ndarray]:
        from servo_rt.drive.process import read_step_log

        rows = read_step_log(self.drive_log)
        keys = ("k", "t", "controlword", "statusword", "torque_cmd", "motor_q", "motor_v",
                "link_q", "position_counts")
        out = {k: np.array([r[k] for r in rows]) for k in keys}
        out["state"] = np.array([r["state"] for r in rows])
        return out

    def recording(self) -> dict[str, np.ndarray]:
        from servo_rt.daemon.recorder import load

        return load(self.record)

    def close(self) -> None:
        for f in self._files:
            f.close()


class LocalProcesses:
    """The NetNamespace process interface without a namespace (for SocketCAN in the VM)."""

    def popen(self, argv: list[str], **kwargs: Any) -> subprocess.Popen[Any]:
        kwargs.setdefault("start_new_session", True)
        return subprocess.Popen(argv, **kwargs)

    def forget(self, proc: subprocess.Popen[Any]) -> None:
        pass

    def stop(self, proc: subprocess.Popen[Any], grace: float = 5.0) -> int | None:
        if proc.poll() is None:
            proc.terminate()
            try:
                return proc.wait(grace)
            except subprocess.TimeoutExpired:
                proc.kill()
        return proc.wait()


@contextmanager
def rig(ns: Any, tmp: Path, overrides: Mapping[str, Mapping[str, Any]],
        name: str = "run", *, socket_path: Path | None = None, **rig_args: Any) -> Iterator[Rig]:
    """Plant + daemon with the example configuration plus ``overrides``, in ``ns``
    (a NetNamespace, or LocalProcesses). The plant is started first (the daemon resets it by
    NMT and waits for its boot-up)."""
    d = tmp / name
    d.mkdir(parents=True, exist_ok=True)
    cfg = d / "axis.toml"
    cfg.write_text(axis_config(overrides))
    r = Rig(ns=ns, tmp=d, config=cfg, socket=socket_path or d / "control.sock",
            drive_log=d / "drive.csv", record=d / "run.npz", **rig_args)
    try:
        r.start_plant()
        r.start_daemon()
        yield r
    finally:
        for p in (r.daemon, r.plant):
            if p is not None and p.poll() is None:
                ns.stop(p)
        r.close()


#: FAULT reasons that come from the machine's scheduling, not from the behaviour under test: a
#: scenario that meets one before its check is retried (see retry_stalls).


class Stalled(Exception):
    """The run hit a timing fault (VM stall) before what the scenario checks."""


def retry_stalls(scenario: Callable[[int], Any], attempts: int = 3) -> tuple[Any, list[str]]:
    """Run ``scenario(attempt)`` until it does not raise Stalled (at most ``attempts``);
    its result and the notes of the stalled attempts. All stalled: pytest.skip with them."""
    import pytest

    notes: list[str] = []
    for attempt in range(1, attempts + 1):
        try:
            return scenario(attempt), notes
        except Stalled as exc:
            notes.append(f"attempt {attempt}: {exc}")
    pytest.skip(f"timing faults (VM stalls) in {attempts} attempts: " + "; ".join(notes))


def state_code(name: str) -> int:
    return STATE_NAMES.index(name)


def check_state_names() -> None:
    """The recording stores states as indices of servo_rt.daemon.state.State."""
    from servo_rt.daemon.state import State

    assert tuple(s.value for s in State) == STATE_NAMES, [s.value for s in State]


# ------------------------------------------------------------------------------ offline reference
def planned_move(t_start: float, q0: float, waypoints: list[tuple[float, float]]) -> Any:
    """The segments the daemon plans for ``move`` (septic, from rest at q0, starting at
    t_start = the reply's t_start): servo_rt.daemon.runtime.Daemon._plan with a fresh
    OnlinePlanner, each waypoint's v, a, j unknown, then finish()."""
    from servo_rt.planner import OnlinePlanner, SegmentTable
    from servo_rt.planner import Waypoint as PWaypoint

    pl = OnlinePlanner(PWaypoint(q0, 0.0, 0.0, 0.0, T=None), t_start, source="stream waypoint")
    parts = [pl.push(PWaypoint(q, None, None, None, None), after=T) for q, T in waypoints]
    parts.append(pl.finish())
    return SegmentTable.concat(parts)


def offline_run(config: Path, table: Any, k_first: int, n: int, *, tau_quantum: float,
                ff_enabled: bool = True) -> Any:
    """servo_rt.sim.simulate() of the daemon's axis (same configuration, same C tick) against
    the drive's plant (plant-sim.toml through servo_rt.plant.drive.drive_port, at rest at 0),
    aligned with the CAN cycle:

    master tick k reads the TPDO answering SYNC_{k-1} (the state the drive sampled at SYNC_{k-1},
    before stepping), computes tau_k, sends RPDO_k + SYNC_k; the drive applies tau_k from SYNC_k
    over one period. That is the simulator's ``delay=1`` (measure at t_i, apply from t_{i+1})
    with sim period i = master tick k_first + i (reference time k*period) and sim plant step i =
    drive step k_first - 1 + i (the drive counts SYNCs from 0 like the master's ticks, so its
    log row of SYNC_k is row k). Start where everything is at rest and exactly zero (before the
    move: reference 0, PID state 0, tau_pending 0)."""
    from servo_rt.core import Axis
    from servo_rt.daemon.config import load_config
    from servo_rt.daemon.runtime import feedforward_of
    from servo_rt.drive.config import DriveConfig
    from servo_rt.plant.drive import drive_port
    from servo_rt.sim.closedloop import simulate

    cfg = load_config(config)
    ax = cfg.axes[0]
    period = cfg.loop.period_s
    axis = Axis(ax.pid_params(period), feedforward_of(ax), ff_enabled=ff_enabled,
                ref_mode="motor" if ax.feedforward.reference == "motor" else "load")
    dc = DriveConfig.load(PLANT_CFG)
    params = dict(dc.plant)
    model = params.pop("model")
    plant = drive_port(model, params, dc).plant
    plant.set_state([0.0, 0.0, 0.0, 0.0], 0.0)
    return simulate(plant, axis, table, n * period, dt=period, delay=1, feedback="motor",
                    t0=k_first * period, tau_quantum=tau_quantum)


def run_guest_in_vm(guest: Path, tmp_path: Path, name: str, timeout: float,
                    args: Sequence[str] = (), ifaces: Sequence[str] = ("vcan0",)
                    ) -> tuple[Any, Path, str]:
    """Run a guest script (``guest --out DIR *args``) in one VM with vcan0 and candump, with
    this checkout's servo_rt on its path; keep its files in out/hil/<name>/ and the candump
    log in out/hil/candump-<name>.log (copied before any assert, so they survive a failure).
    Returns (VMResult, the guest's out dir, output)."""
    from vm import run_in_vm  # hil/ (tests/e2e/conftest.py puts it on sys.path)

    import servo_rt

    out = tmp_path / "guest"
    env = {
        "PATH": f"{Path(sys.executable).parent}:/usr/sbin:/usr/bin:/sbin:/bin",
        "PYTHONPATH": str(Path(servo_rt.__file__).resolve().parents[1]),
        "PYTHONDONTWRITEBYTECODE": "1",
        "PYTHONUNBUFFERED": "1",
    }
    r = run_in_vm([sys.executable, str(guest), "--out", str(out), *args], rwdir=tmp_path,
                  timeout=timeout, env=env, cwd=tmp_path, ifaces=ifaces)
    output = f"exit {r.returncode} after {r.duration:.1f} s\n--- stdout\n{r.stdout}\n" \
             f"--- stderr\n{r.stderr}"
    keep_root = REPO / "out" / "hil"
    keep = keep_root / name
    shutil.rmtree(keep, ignore_errors=True)
    keep.mkdir(parents=True, exist_ok=True)
    if (tmp_path / "candump.log").exists():
        shutil.copyfile(tmp_path / "candump.log", keep_root / f"candump-{name}.log")
    for p in out.rglob("*"):
        if p.is_file():
            shutil.copyfile(p, keep / p.name)
    (keep / "guest-output.txt").write_text(output)
    return r, out, output


#: One line of ``candump -L``-style output: (time) interface COB#DATA.
CANDUMP_LINE = re.compile(r"^\((\d+\.\d+)\) (\S+) ([0-9A-F]{3})#([0-9A-F]*)$")


def candump_frames(lines: list[str], channel: str | None = None) -> list[tuple[float, int,
                                                                              bytes]]:
    """(time s, COB-ID, data) of every candump line; each line must parse (and be on
    ``channel`` if given)."""
    out = []
    for ln in lines:
        m = CANDUMP_LINE.match(ln.strip())
        assert m, f"unexpected candump line {ln!r}"
        if channel is not None:
            assert m.group(2) == channel, ln
        out.append((float(m.group(1)), int(m.group(3), 16), bytes.fromhex(m.group(4))))
    return out


def check_vm_daemon_run(r: Any, out: Path, output: str) -> tuple[dict[str, Any], str,
                                                                 list[dict[str, Any]], float]:
    """The checks every daemon run of a VM guest (vm_guest, fastpath_guest.py) shares: its
    result.json written without errors, the move completed (ENABLED, no fault, held for
    VM_HOLD_S of control time), daemon and plant exited 0, the drive disabled at the end.
    Returns (result, the daemon's output, the drive log's rows, the final position error in
    rad motor side: the mean over the last VM_SETTLE_ROWS enabled drive steps of the position
    minus the target. Not the last step's: at this period and these gains the arm hunts
    around the target in a friction limit cycle of a few hundredths of a rad (one run:
    -0.057 .. +0.019 rad over the last second, mean -0.022), so one sample of it says little).
    Asserted here: the arm is at rest over that second (peak to peak <= VM_POS_TOL_RAD; the
    torque-saturated limit cycle these gains can fall into swings by tens of rad)."""
    from servo_rt.drive.process import read_step_log

    res_file = out / "result.json"
    assert res_file.exists(), output[-4000:]
    res: dict[str, Any] = json.loads(res_file.read_text())
    dpath = out / "run" / "daemon.out"
    daemon_out = dpath.read_text() if dpath.exists() else ""
    assert res["errors"] == [] and r.returncode == 0, (res["errors"], daemon_out[-3000:])
    assert res["after_move"]["state"] == "ENABLED", res["after_move"]
    st = res["status"]
    assert st["state"] == "ENABLED" and st["fault"] is None, st
    assert st["t"] >= res["move"]["t_end"] + VM_HOLD_S
    assert res["daemon_rc"] == 0 and res["plant_rc"] == 0
    rows = read_step_log(out / "run" / "drive.csv")
    enabled = [i for i, x in enumerate(rows) if x["state"] == "OPERATION_ENABLED"]
    assert enabled and rows[-1]["state"] != "OPERATION_ENABLED"      # disabled at the end
    last = [rows[i]["motor_q"] for i in enabled[-VM_SETTLE_ROWS:]]
    assert np.ptp(last) <= VM_POS_TOL_RAD, (min(last), max(last))
    return res, daemon_out, rows, float(np.mean(last)) - VM_MOVE[0]


def designed_pid(period: float) -> dict[str, float]:
    """[axes.pid] for the example joint (plant-sim.toml: the HdArmParams defaults) at
    ``period``: the rule of ``servo-rt tune`` (servo_rt.tune.design.design_pid: rigid-body pole
    placement, lowered until PM >= 45 deg and GM >= 6 dB on the sampled two-mass loop with the
    drive's one-period delay)."""
    from servo_rt.plant import HdArmParams
    from servo_rt.tune.design import design_pid_at
    from servo_rt.tune.model import TwoMass

    pid = design_pid_at(TwoMass.from_hd_arm(HdArmParams()), period).pid
    return {"kp": pid.kp, "ki": pid.ki, "kd": pid.kd, "d_tau": pid.d_tau}


# ------------------------------------------------------------------------------ VM guest
#: The VM variant (test_daemon_vm.py): SocketCAN vcan0, a 10 ms period (the VM runs code ~30x
#: slower), wall-time watchdogs scaled up, PID gains for a 10 ms loop (the example's 20 Hz
#: gains of the 0.5 ms loop are unstable at 10 ms with one period of delay: rigid-body pole
#: placement at 5 Hz, zeta 0.7, on J = J1 + J2 = 3.49e-5 kg*m^2, ki = kp * w / 10).
#: These 5 Hz gains are not linearly stable on the two-mass model either (servo_rt.tune.design:
#: a closed-loop pole at radius 1.025); the Coulomb friction damps small motion, so an
#: undisturbed move settles, and a large disturbance can start a torque-saturated limit cycle.
#: The rule of `servo-rt tune` at 10 ms (1.44 Hz, PM 46 deg) is stable but leaves the arm
#: stuck about 2 rad short 4 s after the move (the friction against a weak integral; closed-loop
#: simulation at 10 ms, docs/faults.md). So: the 5 Hz gains, and a band for "settled on the
#: target" that a working loop meets and a broken one (not moving, limit cycle) does not.
VM_PERIOD = 0.01
VM_POS_TOL_RAD = 0.5           # rad motor side (1.25 % of the move): mean and peak to peak
_J = 9.21e-6 + 2.56921875e-5
_W = 2 * math.pi * 5.0
VM_OVERRIDES: dict[str, dict[str, Any]] = {
    "bus": {"interface": "socketcan", "channel": "vcan0"},
    # lockstep (tpdo_wait 16 periods, the example's catch-up): every tick waits for the
    # answer to its SYNC, so the control result does not depend on the emulated VM's
    # scheduling (with 0.5 periods, one CI run saw stale positions under load grow into a
    # saturated limit cycle of +-15 rad in the hold)
    # mlockall off: locking the memory takes seconds to minutes in the emulated VM (the
    # daemon gives its servo thread 60 s to start)
    "loop": {"period_s": VM_PERIOD, "overrun_fault_after": 0, "feedback_timeout_ticks": 50,
             "tpdo_wait": 16.0, "switch_interval_s": 0.0, "mlockall": False,
             # the Python exchange here; test_fastpath_vm.py runs the C one (SERVO_RT_CAN_FAST=1)
             "exchange": "python"},
    # emulated VM: long stalls (one run on a loaded host: no heartbeat for 3 s)
    "axes": {"heartbeat_timeout_s": 10.0, "sync_timeout_s": 5.0},
    "axes.pid": {"kp": _J * _W**2, "ki": _J * _W**3 / 10, "kd": 2 * 0.7 * _J * _W,
                 "d_tau": VM_PERIOD},
    "axes.limits": {"following_error_rad": 30.0, "torque_saturation_s": 2.0},
}
VM_MOVE = (40.0, 2.0)          # rad motor side, s
VM_HOLD_S = 4.0                # s of control time held after the move
VM_SETTLE_ROWS = 100           # drive steps (1 s at VM_PERIOD) the final position is averaged on


def vm_guest(out: Path) -> int:
    """Inside the VM: plant + daemon on vcan0, ``ctl enable``, ``ctl move``, hold, SIGTERM.
    Writes out/result.json and keeps the files of the run in out/run/."""
    import tempfile
    import traceback

    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, Any] = {"errors": []}
    sock_dir = Path(tempfile.mkdtemp(prefix="servo-rt-"))   # a Unix socket needs a local fs
    try:
        with rig(LocalProcesses(), out, VM_OVERRIDES, socket_path=sock_dir / "control.sock",
                 interface="socketcan", channel="vcan0", boot_timeout=300.0) as r:
            res["enable"] = r.ctl("enable", timeout=120).stdout
            q, T = VM_MOVE
            reply = json.loads(r.ctl("move", f"{q!r}:{T!r}", timeout=120).stdout)
            res["move"] = reply
            st = r.wait_state(("ENABLED", "FAULT"), timeout=300)
            res["after_move"] = st
            if st["state"] == "ENABLED":
                r.wait_status(lambda s: s["t"] >= reply["t_end"] + VM_HOLD_S, 300, "the hold")
            res["status"] = r.status()
            res["daemon_rc"] = r.signal_daemon(signal.SIGTERM, timeout=120)
            res["plant_rc"] = r.stop_plant(timeout=60)
    except Exception:   # noqa: BLE001 -- reported to the host test
        res["errors"].append(traceback.format_exc())
    (out / "result.json").write_text(json.dumps(res, indent=1, default=str))
    return 0 if not res["errors"] else 1


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="guest side of tests/e2e/test_daemon_vm.py")
    ap.add_argument("--out", required=True)
    sys.exit(vm_guest(Path(ap.parse_args().out)))
