"""The demo's processes: ``servo-rt plant`` (the simulated drive) and ``servo-rt run`` (the
daemon), the moves through the control socket, and a clean stop of both.

Both processes are children of this one, in their own sessions (a Ctrl-C of the demo does not
reach them directly; :meth:`DemoSession.close` stops them: SIGTERM, then SIGKILL). Their output
goes to ``plant.log`` and ``daemon.log`` in the output folder.
"""
from __future__ import annotations

import math
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from servo_rt.daemon.client import ControlClient, ControlError
from servo_rt.daemon.state import timing_fault
from servo_rt.demo.bus import axis_config_for
from servo_rt.demo.moves import MOVE_TIME, WINDOW_END, MoveSpec

READY_LINE = "servo-rt: ready"


class DemoFailure(RuntimeError):
    """Something in the session went wrong; the message says what (one or a few lines).
    ``timing``: the daemon's FAULT was a timing fault (servo_rt.daemon.state.timing_fault:
    the machine stalled the loop or the drive process), not a fault of the motion."""

    def __init__(self, message: str, timing: str | None = None) -> None:
        super().__init__(message)
        self.timing = timing


def data_file(name: str) -> Path:
    return Path(str(resources.files("servo_rt") / "data" / name))


@dataclass
class MoveRun:
    """One move as the daemon ran it (control time of the daemon's loop, s)."""

    spec: MoveSpec
    q0: float                 # rad, motor side
    target: float             # rad, motor side
    t_start: float
    t_end: float
    wall_s: float             # wall-clock seconds from the request to the end of the window
    notes: list[str] = field(default_factory=list)


def _tail(path: Path, n: int = 6) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no output)"
    return "\n".join("    " + x for x in lines[-n:]) if lines else "    (no output)"


def _error_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return []
    return [x.strip() for x in text.splitlines() if "error" in x.lower() or "FAULT" in x]


class DemoSession:
    """Start the drive and the daemon on one bus; run moves; stop."""

    def __init__(self, out: Path, work: Path, interface: str, channel: str,
                 progress: Callable[[str], None], *, rt_priority: int = 70,
                 boot_timeout: float = 20.0) -> None:
        self.out = out
        self.work = work
        self.interface = interface
        self.channel = channel
        self.progress = progress
        self.rt_priority = rt_priority
        self.boot_timeout = boot_timeout
        self.settle_s = WINDOW_END - MOVE_TIME     # s recorded after a move's end
        self.socket = work / "ctl.sock"
        self.drive_log = out / "drive.csv"
        self.record = out / "run.npz"
        self.plant_out = out / "plant.log"
        self.daemon_out = out / "daemon.log"
        self.plant_toml = data_file("plant-sim.toml")
        self.axis_toml = self._axis_config()
        self.plant: subprocess.Popen[bytes] | None = None
        self.plants: list[tuple[subprocess.Popen[bytes], Path]] = []   # (process, output)
        self.joints: list[str] = []
        self.daemon: subprocess.Popen[bytes] | None = None
        self.client: ControlClient | None = None
        self.axis_name = "joint1"
        self.period = 0.0005
        self.final_status: dict[str, Any] = {}
        self.daemon_rc: int | None = None
        self.plant_rc: int | None = None

    # ---- set-up ---------------------------------------------------------------------------
    def _axis_config(self) -> Path:
        shipped = data_file("axis-sim.toml")
        if self.interface == "udp_multicast":
            return shipped
        path = self.work / "axis.toml"
        path.write_text(axis_config_for(shipped.read_text(), self.interface, self.channel))
        return path

    def _cli(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "servo_rt.cli.main", *args]

    def start(self) -> None:
        from servo_rt.daemon.config import load_config

        cfg = load_config(self.axis_toml)
        self.axis_name = cfg.axes[0].name
        self.joints = [a.name for a in cfg.axes]
        self.period = cfg.loop.period_s
        self._launch_plants()
        self.progress(f"starting the daemon: servo-rt run --config {self.axis_toml} "
                      f"--record {self.record} (NMT reset, boot-up, SDO set-up, PDO mapping)")
        self.daemon = self._spawn(self._cli("run", "--config", str(self.axis_toml), "--socket",
                                            str(self.socket), "--record", str(self.record)),
                                  self.daemon_out)
        self._wait_ready()
        self.client = ControlClient(self.socket, timeout=5.0)
        st = self.client.status()
        drive_state = str(st["drive"]["state"]).removeprefix("State.")
        self.progress(f"daemon ready: drive {drive_state}, control socket {self.socket}")

    def _launch_plants(self) -> None:
        self.progress(f"booting the simulated drive: servo-rt plant --interface {self.interface} "
                      f"--channel {self.channel} --log {self.drive_log}")
        self.plant = self._spawn(
            self._cli("plant", "--interface", self.interface, "--channel", self.channel,
                      "--config", str(self.plant_toml), "--log", str(self.drive_log),
                      "--rt-priority", str(self.rt_priority)), self.plant_out)
        self.plants = [(self.plant, self.plant_out)]

    def _spawn(self, argv: list[str], out: Path) -> subprocess.Popen[bytes]:
        with open(out, "wb") as fh:
            return subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, start_new_session=True)

    def _wait_ready(self) -> None:
        assert self.daemon is not None
        t_end = time.monotonic() + self.boot_timeout
        while True:
            for p, out in self.plants:
                if p.poll() is not None:
                    raise DemoFailure(f"the simulated drive (servo-rt plant) exited with status "
                                      f"{p.returncode} before the daemon was ready; its "
                                      f"output ({out}):\n{_tail(out)}")
            if self.daemon.poll() is not None:
                errs = _error_lines(self.daemon_out)
                why = errs[-1] if errs else f"exit status {self.daemon.returncode}"
                raise DemoFailure(f"the drive did not boot: {why}\n  daemon output "
                                  f"({self.daemon_out}):\n{_tail(self.daemon_out)}")
            if READY_LINE in self.daemon_out.read_text(errors="replace"):
                return
            if time.monotonic() > t_end:
                raise DemoFailure(f"the daemon was not ready within {self.boot_timeout:g} s "
                                  f"(drive boot-up and SDO set-up); its output "
                                  f"({self.daemon_out}):\n{_tail(self.daemon_out)}")
            time.sleep(0.05)

    # ---- moves ----------------------------------------------------------------------------
    def _c(self) -> ControlClient:
        assert self.client is not None
        return self.client

    def _fault_text(self, st: dict[str, Any]) -> str:
        f = st.get("fault") or {}
        return explain_fault(str(f.get("reason", "?")), str(f.get("detail", "")))

    def enable(self) -> float:
        """Enable the drive; returns the position the moves start from (rad, motor side)."""
        return self.enable_all()[self.axis_name]

    def enable_all(self) -> dict[str, float]:
        """Enable every drive; the references the moves start from, per joint (rad, axis
        side)."""
        what = "the drive" if len(self.joints) < 2 else f"the {len(self.joints)} drives"
        self.progress(f"enabling {what} (CiA 402: shutdown, switch on, enable operation)")
        try:
            self._c().enable()
        except ControlError as exc:
            why = ""
            try:
                st = self._c().status()
            except ControlError:
                st = {}
            if st.get("state") == "FAULT":
                why = f"; the daemon is in FAULT: {self._fault_text(st)}"
            raise DemoFailure(f"enable failed: {exc.message}{why}\n  daemon output "
                              f"({self.daemon_out}):\n{_tail(self.daemon_out, 12)}") from None
        st = self._c().status()
        return {n: float(a["reference"]) for n, a in st["axes"].items()}

    def run_move(self, spec: MoveSpec, q0: float, n: int, total: int) -> MoveRun:
        req = spec.request(q0)
        target = float(req["waypoints"][0]["q"])
        self.progress(f"move {n}/{total}: {spec.label}, {q0:g} -> {target:g} rad (motor side) "
                      f"in {spec.T:g} s: {_json(req)}")
        t_start, t_end, wall, notes = self.run_request(req, {self.axis_name: target},
                                                       f"{n}/{total} ({spec.label})")
        return MoveRun(spec, q0, target, t_start, t_end, wall, notes)

    def run_request(self, req: dict[str, Any], targets: dict[str, float], what: str
                    ) -> tuple[float, float, float, list[str]]:
        """Send one move request and wait until the residual window after it is recorded:
        (t_start, t_end, wall-clock s, notes). ``targets``: each moving joint's end (rad)."""
        c = self._c()
        st0 = c.status()
        fields = {k: v for k, v in req.items() if k != "cmd"}
        n_total = what
        wall0 = time.monotonic()
        try:
            rep = c.request("move", **fields)
        except ControlError as exc:
            st = c.status()
            if st["state"] == "FAULT":
                raise DemoFailure(f"FAULT before move {n_total}: {self._fault_text(st)}",
                                  timing_fault(st)) from None
            raise DemoFailure(f"move {n_total} refused: {exc.message}") from None
        t_start, t_end = float(rep["t_start"]), float(rep["t_end"])
        # ticks run = recording rows: wait until the residual window (WINDOW_END s of plant
        # time, i.e. SYNCs, after the start) is in the recording, with a margin
        ticks0 = int(st0["loop"]["ticks"])
        window_end = max(WINDOW_END, t_end - t_start + self.settle_s)
        goal = ticks0 + math.ceil((t_start - float(st0["t"]) + window_end) / self.period) + 40
        budget = (goal - ticks0) * self.period * 3 + 5.0
        notes: list[str] = []
        done_reported = False
        stopped = False
        while True:
            st = c.status()
            state = st["state"]
            if state == "FAULT":
                raise DemoFailure(f"FAULT during move {n_total}: {self._fault_text(st)}",
                                  timing_fault(st))
            axes = {n: st["axes"][n] for n in targets}
            ended = float(st["t"]) >= t_end
            if ended and state == "ENABLED" and not done_reported:
                worst = max(abs(float(a["following_error"])) for a in axes.values())
                pos = ", ".join(f"{a['position']:.4f}" for a in axes.values())
                self.progress(f"move {n_total}: complete (ENABLED), position {pos} rad, "
                              f"following error <= {worst:.2e} rad; recording the residual "
                              f"vibration to {window_end:g} s after the start")
                done_reported = True
            window = int(st["loop"]["ticks"]) >= goal
            if (window and state == "MOVING" and ended and not stopped
                    and all(a["starved"] and a["queue_depth"] == 0
                            and abs(float(a["reference"]) - targets[n]) < 1e-6
                            for n, a in axes.items())):
                # the daemon keeps a finished trapezoid MOVING: its last segment ends at v = 0
                # with a = -accel, which the C queue reports as 'starved', not 'hold'
                notes.append("the daemon still reported MOVING (queue 'starved') "
                             f"{float(st['t']) - t_end:.2f} s after the trapezoid ended "
                             "(its last segment ends with a != 0); sent `stop` to "
                             "return to ENABLED")
                self.progress(f"move {n_total}: note: {notes[-1]}")
                c.stop()
                stopped = True
            if window and state == "ENABLED":
                break
            if time.monotonic() - wall0 > budget:
                a = next(iter(axes.values()))
                raise DemoFailure(f"move {n_total} did not complete within "
                                  f"{budget:.1f} s: daemon state {state}, queue "
                                  f"{a['queue_depth']}, starved {a['starved']}, control "
                                  f"time {float(st['t']):.3f} s (move ends at {t_end:.3f} s)")
            time.sleep(0.02)
        return t_start, t_end, time.monotonic() - wall0, notes

    def run_moves(self, specs: Sequence[MoveSpec]) -> list[MoveRun]:
        q = self.enable()
        runs = []
        for n, spec in enumerate(specs, 1):
            r = self.run_move(spec, q, n, len(specs))
            runs.append(r)
            q = r.target
        st = self._c().status()
        self.final_status = st
        self.progress("disabling the drive")
        try:
            self._c().disable()
        except ControlError as exc:
            raise DemoFailure(f"disable failed: {exc.message}") from None
        return runs

    # ---- shutdown -------------------------------------------------------------------------
    def stop(self) -> None:
        """SIGTERM to the daemon (controlled stop, recording written), then to the drive."""
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.daemon is not None and self.daemon.poll() is None:
            self.progress("stopping the daemon (SIGTERM: drive disabled, recording written)")
            self.daemon_rc = _terminate(self.daemon, 15.0)
        elif self.daemon is not None:
            self.daemon_rc = self.daemon.returncode
        rcs = [p.returncode if p.poll() is not None else _terminate(p, 5.0)
               for p, _ in self.plants]
        self.plant_rc = max(rcs, key=abs) if rcs else None

    def close(self) -> None:
        """Stop whatever still runs (idempotent; for errors and Ctrl-C)."""
        if self.client is not None:
            self.client.close()
            self.client = None
        for p in (self.daemon, *(p for p, _ in self.plants)):
            if p is not None and p.poll() is None:
                _terminate(p, 5.0)


def explain_fault(reason: str, detail: str) -> str:
    """``reason: detail``, EMCY codes named (servo_rt.canopen.frames EMCY_*)."""
    import re

    from servo_rt.canopen import frames

    names = {v: k.removeprefix("EMCY_").lower().replace("_", " ") for k, v in vars(frames).items()
             if k.startswith("EMCY_") and isinstance(v, int)}

    def name(m: re.Match[str]) -> str:
        code = int(m.group(1), 16)
        return f"{m.group(0)} ({names[code]})" if code in names else m.group(0)

    return f"{reason}: {re.sub(r'0x([0-9A-Fa-f]{4})', name, detail)}"


def _terminate(p: subprocess.Popen[bytes], grace: float) -> int:
    p.terminate()
    try:
        return p.wait(grace)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait()


def _json(obj: Any) -> str:
    import json

    return json.dumps(obj, separators=(",", ":"))
