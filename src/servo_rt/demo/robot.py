"""``servo-rt demo --robot``: the simulated 6-joint arm over three CAN buses.

Three ``servo-rt plant`` processes (one per bus, two joints each, ``data/robot6-plant.toml``)
and one ``servo-rt run`` (``data/robot6-sim.toml``: six joints, three buses, 1 ms) in one
private network namespace (three udp_multicast groups on three ports) or on vcan0..vcan2.
Two joint-space moves through the control socket, every joint the same knot times:

1. out: a coordinated trapezoid + PID (every joint the same 20 ms ramps), no feed-forward;
2. back: the septic + fourth-order feed-forward + PID.

Per joint, from the drives' true state (their step logs): residual vibration (link-tip
acceleration RMS after the move), tracking error, peak torque; the tick on which each joint's
reference starts and arrives (spread across the joints: goal 0) and when its link settles;
beside each, the offline simulation of that joint alone (same PID/FF/plant, CAN loop timing).
Per bus: the load of the cyclic traffic at the period, and one SYNC per cycle on every drive
of the bus (the step logs count SYNCs).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from servo_rt.demo.analysis import (
    DriveLog,
    Trace,
    can_trace,
    move_metrics,
    move_start_row,
    residual_ratio,
    sync_offset,
)
from servo_rt.demo.moves import MoveSpec
from servo_rt.demo.robot_config import GROUPS, PERIOD, Timeouts, config_text, shipped_paths
from servo_rt.demo.session import DemoSession
from servo_rt.demo.stage import ATTEMPTS, Progress, print_notes, stage
from servo_rt.jsonreport import write_json

#: the joint-space path, link side (rad): the out move's distance per joint
LINK_PATH = {"base": 0.6, "shoulder": -0.4, "elbow": 0.5, "wrist1": 0.8, "wrist2": -0.6,
             "wrist3": 1.0}
MOVE_T = 1.0        # s, every joint
RAMP = 0.02         # s, the trapezoid's acceleration time (every joint)
SETTLE = 1.5        # s after the move's end: the residual window
SETTLE_TOL = 1e-3   # of the distance: a link within it has settled (and stays)


@dataclass(frozen=True)
class RobotMove:
    key: str
    label: str
    profile: str
    sign: float                      # +1: out along LINK_PATH, -1: back
    feedforward: bool | None         # None: as configured (on)
    ramp: float | None = None

    def spec(self, distance: float) -> MoveSpec:
        """One joint's part of the move (rad, motor side) as the single-axis tools see it."""
        return MoveSpec(self.key, self.label, self.label, self.profile, distance, T=MOVE_T,
                        feedforward=self.feedforward, ramp=self.ramp)

    def request(self, q0: Mapping[str, float], dist: Mapping[str, float]) -> dict[str, Any]:
        names = list(dist)
        req: dict[str, Any] = {"cmd": "move", "joints": names,
                               "waypoints": [{"q": [q0[n] + dist[n] for n in names],
                                              "T": MOVE_T}]}
        if self.profile != "septic":
            req["profile"] = self.profile
        if self.ramp is not None:
            req["ramp"] = self.ramp
        if self.feedforward is not None:
            req["feedforward"] = self.feedforward
        return req


MOVES = (RobotMove("trapezoid_pid", "trapezoid + PID", "trapezoid", 1.0, False, RAMP),
         RobotMove("septic_ff_pid", "septic + 4th-order FF + PID", "septic", -1.0, None))


@dataclass
class RobotRun:
    move: RobotMove
    q0: dict[str, float]
    dist: dict[str, float]           # rad, motor side
    t_start: float
    t_end: float
    wall_s: float
    notes: list[str] = field(default_factory=list)


class RobotSession(DemoSession):
    """The drives of three buses and the daemon of the 6-joint arm."""

    def __init__(self, out: Path, work: Path, interface: str, channels: Sequence[str],
                 ports: Sequence[int | None], progress: Callable[[str], None], *,
                 rt_priority: int = 70, boot_timeout: float = 40.0,
                 period: float | None = None, timeouts: Timeouts | None = None,
                 mlockall: bool = True) -> None:
        self.channels = list(channels)
        self.ports = list(ports)
        self.period_override = period
        self.timeouts = timeouts
        self.mlockall = mlockall
        super().__init__(out, work, interface, channels[0], progress, rt_priority=rt_priority,
                         boot_timeout=boot_timeout)
        self.plant_toml, _ = shipped_paths()
        self.record = out / "robot-run.npz"
        self.daemon_out = out / "robot-daemon.log"
        self.settle_s = SETTLE

    def _axis_config(self) -> Path:
        """The shipped configuration, or one generated the same way for other buses, another
        period or other watchdogs (a VM)."""
        from servo_rt.drive.config import PlantFile

        plant, shipped = shipped_paths()
        if (self.interface == "udp_multicast" and self.period_override is None
                and self.timeouts is None and self.channels == list(GROUPS) and self.mlockall):
            return shipped
        path = self.work / "robot6.toml"
        path.write_text(config_text(PlantFile.load(plant), self.period_override or PERIOD,
                                    interface=self.interface, channels=self.channels,
                                    timeouts=self.timeouts or Timeouts(),
                                    mlockall=self.mlockall))
        return path

    def drive_log_of(self, bus: int, joint: str) -> Path:
        from servo_rt.drive.process import node_log_path

        return Path(node_log_path(str(self.out / f"drive-bus{bus}.csv"), joint))

    def _launch_plants(self) -> None:
        self.plants = []
        for b, ch in enumerate(self.channels):
            port = ["--port", str(self.ports[b])] if self.ports[b] is not None else []
            log = self.out / f"drive-bus{b}.csv"
            out = self.out / f"robot-plant-bus{b}.log"
            self.progress(f"booting the drives of bus {b}: servo-rt plant --config "
                          f"{self.plant_toml.name} --bus {b} --interface {self.interface} "
                          f"--channel {ch} {' '.join(port)} --log {log}")
            p = self._spawn(self._cli("plant", "--config", str(self.plant_toml), "--bus", str(b),
                                      "--interface", self.interface, "--channel", ch, *port,
                                      "--log", str(log), "--rt-priority",
                                      str(self.rt_priority)), out)
            self.plants.append((p, out))
        self.plant, self.plant_out = self.plants[0]

    def run_robot_moves(self, moves: Sequence[RobotMove] = MOVES) -> list[RobotRun]:
        from servo_rt.daemon.config import load_config

        cfg = load_config(self.axis_toml)
        gear = {a.name: a.gear_ratio for a in cfg.axes}
        q = self.enable_all()
        runs = []
        for n, mv in enumerate(moves, 1):
            dist = {j: mv.sign * LINK_PATH[j] * gear[j] for j in self.joints}
            req = mv.request(q, dist)
            targets = {j: q[j] + dist[j] for j in self.joints}
            self.progress(f"move {n}/{len(moves)}: {mv.label}, {len(dist)} joints, link side "
                          + ", ".join(f"{j} {mv.sign * LINK_PATH[j]:+g}" for j in dist)
                          + f" rad in {MOVE_T:g} s")
            t0, t1, wall, notes = self.run_request(req, targets, f"{n}/{len(moves)} "
                                                   f"({mv.label})")
            runs.append(RobotRun(mv, dict(q), dist, t0, t1, wall, notes))
            q = targets
        self.final_status = self._c().status()
        self.progress("disabling the drives")
        self._c().disable()
        return runs


# ---- analysis -------------------------------------------------------------------------------
def _arrival_row(q_ref: np.ndarray, row: int, end: int, target: float) -> int:
    """First recording row in [row, end) after which the reference stays at the target."""
    off = np.abs(q_ref[row:end] - target) > 1e-9
    idx = np.flatnonzero(off)
    return row + (int(idx[-1]) + 1 if idx.size else 0)


def _start_row(q_ref: np.ndarray, row: int, q0: float) -> int:
    moved = np.flatnonzero(np.abs(q_ref[row:] - q0) > 1e-12)
    return row + int(moved[0]) if moved.size else -1


def _settle_time(tr: Trace, distance: float) -> float:
    """s from the move start until the link (N * link angle) stays within SETTLE_TOL of the
    distance around the target; inf if it is still outside at the window's last sample."""
    bad = np.flatnonzero(np.abs(tr.load - tr.target) > SETTLE_TOL * abs(distance))
    if bad.size and bad[-1] + 1 >= len(tr.t):
        return math.inf
    return float(tr.t[bad[-1] + 1]) if bad.size else 0.0


def analyse(session: RobotSession, runs: Sequence[RobotRun], progress: Callable[[str], None]
            ) -> dict[str, Any]:
    from servo_rt.bus.plan import fits
    from servo_rt.daemon.config import load_config
    from servo_rt.daemon.recorder import load_joints
    from servo_rt.demo.offline import setup_of, simulate_session
    from servo_rt.drive.config import PlantFile

    cfg = load_config(session.axis_toml)
    dt = cfg.loop.period_s
    pf = PlantFile.load(session.plant_toml)
    nodes = {n.name: n for n in pf.nodes}
    recs = load_joints(session.record)
    span = MOVE_T + SETTLE
    joints: dict[str, Any] = {}
    ticks: dict[str, dict[str, dict[str, int]]] = {mv.move.key: {} for mv in runs}
    syncs: dict[int, dict[str, Any]] = {}
    for ax in cfg.axes:
        node = nodes[ax.name]
        rec = recs[ax.name]
        drive = DriveLog.read(session.drive_log_of(node.bus, ax.name))
        setup = setup_of(ax, dt, node.drive, pf.where, node.plant_table)
        offset, worst = sync_offset(rec["tau"], drive.k, drive.torque_cmd, setup.tau_quantum)
        rows = [move_start_row(rec["t"], r.t_start) for r in runs]
        specs = [r.move.spec(r.dist[ax.name]) for r in runs]
        can = [can_trace(rec, drive, offset, row, ax.gear_ratio, dt,
                         r.q0[ax.name] + r.dist[ax.name], span)
               for r, row in zip(runs, rows, strict=True)]
        starts = [0.02 + (row - rows[0]) * dt for row in rows]
        off = simulate_session(setup, specs, starts, span, q0=runs[0].q0[ax.name])
        per: dict[str, Any] = {}
        for r, row, c, o in zip(runs, rows, can, off, strict=True):
            k = rec["k"]
            s_row = _start_row(rec["q_ref"], row, r.q0[ax.name])
            a_row = _arrival_row(rec["q_ref"], row, row + round(span / dt),
                                 r.q0[ax.name] + r.dist[ax.name])
            ticks[r.move.key][ax.name] = {"start": int(k[s_row]), "arrival": int(k[a_row])}
            per[r.move.key] = {"can": move_metrics(c, MOVE_T, span),
                               "offline": move_metrics(o, MOVE_T, span),
                               "settle_s": {"can": _settle_time(c, r.dist[ax.name]),
                                            "offline": _settle_time(o, r.dist[ax.name])},
                               "distance_rad": r.dist[ax.name]}
        dk = np.diff(drive.k)
        bus = syncs.setdefault(node.bus, {"joints": [], "first": [], "last": [], "gaps": 0,
                                          "repeats": 0})
        bus["joints"].append(ax.name)
        bus["first"].append(int(drive.k[0]))
        bus["last"].append(int(drive.k[-1]))
        bus["gaps"] += int(np.sum(dk > 1))
        bus["repeats"] += int(np.sum(dk < 1))
        joints[ax.name] = {"moves": per, "bus": ax.bus, "offset_syncs": offset,
                           "worst_torque_mismatch_Nm": worst, "drive_syncs": len(drive),
                           "record_ticks": len(rec["t"])}
        progress(f"analysed {ax.name}: drive log {len(drive)} SYNCs, recording "
                 f"{len(rec['t'])} ticks")
    spread = {}
    for key, by_joint in ticks.items():
        starts_ = [v["start"] for v in by_joint.values()]
        arr = [v["arrival"] for v in by_joint.values()]
        spread[key] = {"start_ticks": max(starts_) - min(starts_),
                       "arrival_ticks": max(arr) - min(arr), "per_joint": by_joint}
    load = [{"bus": f.name, "axes": list(f.axes), "bits_per_cycle": f.bits,
             "capacity_bits": f.capacity, "load": f.load} for f in fits(cfg)]
    return {"joints": joints, "spread": spread, "bus_load": load,
            "syncs": {f"can{b}": v for b, v in sorted(syncs.items())}, "dt": dt}


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "never"
    return f"{x:.3g}" if abs(x) >= 1e-3 else f"{x:.2e}"


def report(out: Path, bus: str, runs: Sequence[RobotRun], res: Mapping[str, Any],
           session: RobotSession, t_total: float, retried: Sequence[str]) -> Path:
    tr, se = MOVES[0].key, MOVES[1].key
    print()
    print(f"The 6-joint arm over 3 CAN buses ({bus}), {res['dt'] * 1e3:g} ms cycle: "
          f"joint-space move out ({MOVES[0].label}, {RAMP * 1e3:g} ms ramps) and back "
          f"({MOVES[1].label}), {MOVE_T:g} s each; residual window {MOVE_T:g} .. "
          f"{MOVE_T + SETTLE:g} s after the start; CAN = the drives' true state, offline = "
          "the joint alone in servo_rt.sim")
    head = ("| joint | residual RMS trapezoid, CAN / offline (m/s²) | residual RMS septic, "
            "CAN / offline (m/s²) | trapezoid / septic, CAN | tracking RMS septic, CAN / "
            "offline (rad, motor) | peak torque trapezoid / septic (N·m) | link settled "
            "(s after start) trapezoid / septic |")
    print(head)
    print("|" + " --- |" * 7)
    ratios = {}
    for name, j in res["joints"].items():
        m = j["moves"]
        ratios[name] = residual_ratio(m[tr]["can"], m[se]["can"])
        print(f"| {name} | {_fmt(m[tr]['can']['residual_accel_rms'])} / "
              f"{_fmt(m[tr]['offline']['residual_accel_rms'])} | "
              f"{_fmt(m[se]['can']['residual_accel_rms'])} / "
              f"{_fmt(m[se]['offline']['residual_accel_rms'])} | {ratios[name]:.0f}× | "
              f"{_fmt(m[se]['can']['tracking_rms'])} / {_fmt(m[se]['offline']['tracking_rms'])}"
              f" | {_fmt(m[tr]['can']['max_abs_torque'])} / "
              f"{_fmt(m[se]['can']['max_abs_torque'])} | {_fmt(m[tr]['settle_s']['can'])} / "
              f"{_fmt(m[se]['settle_s']['can'])} |")
    for key, sp in res["spread"].items():
        label = next(r.move.label for r in runs if r.move.key == key)
        arr = {v["arrival"] for v in sp["per_joint"].values()}
        print(f"  {label}: every joint's reference started within {sp['start_ticks']} and "
              f"arrived within {sp['arrival_ticks']} ticks of the others (goal 0; arrival "
              f"tick {min(arr)})")
    for b in res["bus_load"]:
        s = res["syncs"].get(b["bus"], {})
        same = len(set(s.get("first", []))) == 1 and len(set(s.get("last", []))) == 1
        print(f"  bus {b['bus']} ({', '.join(b['axes'])}): {b['bits_per_cycle']:.0f} of "
              f"{b['capacity_bits']:.0f} bits per cycle ({100 * b['load']:.0f} % load); drive "
              f"logs: one SYNC per cycle on every node ({s.get('gaps', '?')} gaps, "
              f"{s.get('repeats', '?')} repeats{', the same SYNCs on both nodes' if same else ''})")
    stale = {n: sum(int(j["moves"][k]["can"]["stale_feedback"]) for k in j["moves"])
             for n, j in res["joints"].items()}
    print("  stale ticks (TPDO late) during the moves: "
          + ", ".join(f"{n} {v}" for n, v in stale.items()))
    print_notes([(r.move.label, n) for r in runs for n in r.notes], retried)
    files: dict[str, Path] = {}
    try:
        files["tip_acc_png"] = plot_joints(res, session, out / "robot-tip-acc.png")
        from servo_rt.daemon.recorder import load_joints
        from servo_rt.plotting import plot_recording_joints

        by_joint = load_joints(session.record)
        files["recording_png"] = plot_recording_joints(
            [("run", by_joint)], list(by_joint), out / "robot-run.png",
            title=f"daemon recording {session.record.name} (servo-rt plot)")
    except Exception as exc:  # noqa: BLE001 - plots are optional (matplotlib)
        print(f"  (no plots: {exc})")
    files.update({"recording": session.record, "daemon_log": session.daemon_out})
    data = {"bus": bus, "moves": {r.move.key: {"label": r.move.label, "request":
                                               r.move.request(r.q0, r.dist),
                                               "t_start": r.t_start, "t_end": r.t_end,
                                               "notes": r.notes} for r in runs},
            **res, "residual_ratio_can": ratios, "loop": session.final_status.get("loop"),
            "files": files, "run_time_s": t_total, "attempts_cut_short": list(retried)}
    data.pop("traces", None)
    path = write_json(out / "robot.json", data)
    print("  wrote: " + ", ".join(str(v) for k, v in files.items() if k.endswith("png"))
          + f", {path}")
    return path


def plot_joints(res: Mapping[str, Any], session: RobotSession, path: Path) -> Path:
    """Link-tip acceleration of every joint over both moves (the CAN run)."""
    from servo_rt.daemon.recorder import load_joints
    from servo_rt.plotting import pyplot

    plt = pyplot()
    recs = load_joints(session.record)
    names = list(res["joints"])
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 1.6 * len(names) + 0.8), sharex=True)
    for ax, n in zip(np.atleast_1d(axes), names, strict=True):
        d = recs[n]
        ax.plot(d["t"] - d["t"][0], d["link_acc"], lw=0.6)
        ax.set_ylabel(f"{n}\n(m/s²)", fontsize=8)
        ax.grid(True, alpha=0.3)
    np.atleast_1d(axes)[-1].set_xlabel("control time (s): trapezoid out, then septic back")
    fig.suptitle("link-tip acceleration per joint (the drives' accelerometer TPDO)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def run_robot_stage(out: Path, interface: str, channels: Sequence[str],
                    ports: Sequence[int | None], bus: str, *, rt_priority: int = 70,
                    progress: Progress | None = None, attempts: int = ATTEMPTS) -> int:
    say = progress or Progress()
    return stage(out, interface,
                 lambda work: RobotSession(out, work, interface, channels, ports, say,
                                           rt_priority=rt_priority),
                 lambda s: s.run_robot_moves(), analyse,
                 lambda s, runs, res, t, retried: report(out, bus, runs, res, s, t, retried),
                 say, attempts)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m servo_rt.demo.robot",
                                 description="The bus part of servo-rt demo --robot.")
    ap.add_argument("--out", required=True)
    ap.add_argument("--interface", required=True)
    ap.add_argument("--channels", required=True, help="comma-separated, one per bus")
    ap.add_argument("--ports", default="", help="comma-separated UDP ports (udp_multicast)")
    ap.add_argument("--bus", default="")
    ap.add_argument("--rt-priority", type=int, default=70)
    ap.add_argument("--t0-offset", type=float, default=0.0)
    a = ap.parse_args(argv)
    channels = a.channels.split(",")
    ports: list[int | None] = [int(p) for p in a.ports.split(",")] if a.ports else \
        [None] * len(channels)
    progress = Progress(time.monotonic() - a.t0_offset)
    return run_robot_stage(Path(a.out), a.interface, channels, ports, a.bus or a.interface,
                           rt_priority=a.rt_priority, progress=progress)


if __name__ == "__main__":
    sys.exit(main())
