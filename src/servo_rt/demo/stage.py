"""The bus part of ``servo-rt demo``: processes, moves, analysis, table, plots, JSON.

Run in-process by ``servo-rt demo`` on SocketCAN, or as its own process inside a private
network namespace for udp_multicast::

    unshare --net sh -c '<lo set-up>; exec "$@"' sh python -m servo_rt.demo.stage --out DIR \\
        --interface udp_multicast --channel 239.74.163.2

Exit status: 0 on success, 1 when the session failed (the message says why), 2 on a refused
set-up (udp_multicast outside a private namespace).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from servo_rt.demo.analysis import (
    METRIC_UNITS,
    AlignmentError,
    DriveLog,
    Trace,
    can_trace,
    move_metrics,
    move_start_row,
    residual_ratio,
    state_during,
    sync_offset,
)
from servo_rt.demo.moves import MOVE_TIME, SESSION, WINDOW_END, MoveSpec
from servo_rt.demo.offline import setup_from_files, simulate_session
from servo_rt.demo.report import plot_latency, plot_moves, plot_tip_acc, table_lines
from servo_rt.demo.session import DemoFailure, DemoSession, MoveRun, data_file
from servo_rt.jsonreport import write_json

LEAD_S = 0.02     # s: the offline session starts its first move this long after t = 0
ATTEMPTS = 3      # sessions at most when one ends in a timing FAULT (a stall of this machine)
R = TypeVar("R")
A = TypeVar("A")
S = TypeVar("S", bound=DemoSession)


class Progress:
    """``[  1.2 s] message`` lines on stdout, flushed at once."""

    def __init__(self, t0: float | None = None) -> None:
        self.t0 = time.monotonic() if t0 is None else t0

    def __call__(self, msg: str) -> None:
        print(f"[{time.monotonic() - self.t0:5.1f} s] {msg}", flush=True)


def paper_fig9_metrics() -> dict[str, dict[str, float]]:
    """``servo-rt paper fig9``'s two rows (no transport delay, ideal torque), for reference."""
    from servo_rt.paper import fig9
    from servo_rt.plant import HdArmParams

    params = HdArmParams()
    pid = fig9.pid_gains(params)
    ms = {m.name: m for m in fig9.methods(params, pid)}
    out = {}
    for key in ("trapezoid_pid", "septic_ff_pid"):
        _, met = fig9.run_method(ms[key], params, pid)
        out[key] = {k: v for k, v in met.items() if isinstance(v, float)}
    return out


def offline_only(specs: Sequence[MoveSpec] = SESSION, gap: float = WINDOW_END + 0.05
                 ) -> tuple[dict[str, Trace], dict[str, dict[str, float]]]:
    """The session in the offline simulator alone (when no bus is available)."""
    setup = setup_from_files(data_file("axis-sim.toml"), data_file("plant-sim.toml"))
    starts = [LEAD_S + i * gap for i in range(len(specs))]
    traces = simulate_session(setup, specs, starts, WINDOW_END)
    tr = {s.key: t for s, t in zip(specs, traces, strict=True)}
    return tr, {k: move_metrics(t) for k, t in tr.items()}


def analyse(session: DemoSession, runs: Sequence[MoveRun], progress: Callable[[str], None]
            ) -> dict[str, Any]:
    from servo_rt.daemon.config import load_config
    from servo_rt.daemon.recorder import load

    cfg = load_config(session.axis_toml)
    ax = cfg.axes[0]
    dt = cfg.loop.period_s
    rec = load(session.record)
    drive = DriveLog.read(session.drive_log)
    setup = setup_from_files(session.axis_toml, session.plant_toml)
    progress(f"analysing: drive log {len(drive)} SYNCs, daemon recording {len(rec['t'])} ticks")
    offset, worst = sync_offset(rec["tau"], drive.k, drive.torque_cmd, setup.tau_quantum)
    rows = [move_start_row(rec["t"], r.t_start) for r in runs]
    can = {}
    for r, row in zip(runs, rows, strict=True):
        can[r.spec.key] = can_trace(rec, drive, offset, row, ax.gear_ratio, dt, r.target)
        states = state_during(rec, row, r.t_end)
        other = {k: v for k, v in states.items() if k != "MOVING"}
        if other:
            r.notes.append("the daemon's state was not MOVING during the move: "
                           + ", ".join(f"{k} for {v} ticks" for k, v in other.items())
                           + " (status may say ENABLED before the move has ended)")
    # the offline session: the same moves, the same gap between their starts (in SYNCs)
    starts = [LEAD_S + (row - rows[0]) * dt for row in rows]
    off_traces = simulate_session(setup, [r.spec for r in runs], starts, WINDOW_END,
                                  q0=runs[0].q0)
    offline = {r.spec.key: t for r, t in zip(runs, off_traces, strict=True)}
    return {"can": can, "offline": offline, "offset": offset, "worst_torque_mismatch": worst,
            "quantum": setup.tau_quantum, "dt": dt, "rows": rows, "drive_syncs": len(drive),
            "record_ticks": len(rec["t"]), "record": rec}


def _loop_line(loop: dict[str, Any]) -> str:
    def q(name: str) -> str:
        s = loop.get(name) or {}
        return "/".join(f"{s.get(k, float('nan')):.0f}" for k in ("p50", "p99", "p999", "max"))

    ex = str(loop.get("exchange") or "exchange ?")
    return (f"  daemon loop: {ex}, {loop.get('ticks')} ticks at "
            f"{loop.get('period_s', 0) * 1e6:g} us, "
            f"{loop.get('overruns')} overruns, {loop.get('missed')} deadlines skipped; "
            f"p50/p99/p99.9/max in us: wake latency {q('wake_latency_us')}, SYNC out "
            f"{q('sync_out_us')}, work {q('work_us')}, cycle {q('cycle_us')}")


def report(out: Path, bus: str, runs: Sequence[MoveRun], res: dict[str, Any],
           session: DemoSession, t_total: float, retried: Sequence[str] = ()) -> Path:
    labels = {r.spec.key: r.spec.label for r in runs}
    short = {r.spec.key: r.spec.short for r in runs}
    can: dict[str, Trace] = res["can"]
    offline: dict[str, Trace] = res["offline"]
    results = {k: {"can": move_metrics(can[k]), "offline": move_metrics(offline[k])}
               for k in can}
    paper = paper_fig9_metrics()
    keys = list(can)
    print()
    print(f"Residual vibration, paper Fig. 9 (162 rad motor side = 2.025 rad link side in "
          f"{MOVE_TIME:g} s; window {MOVE_TIME:g} .. {WINDOW_END:g} s after the move start, "
          f"plant time)")
    print(f"  CAN: the drive's true state (drive.csv) over {bus}; offline: servo_rt.sim, same "
          f"PID/FF/plant files and CAN loop timing")
    for line in table_lines(results, short):
        print(line)
    ratios: dict[str, float] = {}
    if "trapezoid_pid" in results and "septic_ff_pid" in results:
        for col in ("can", "offline"):
            ratios[col] = residual_ratio(results["trapezoid_pid"][col],
                                         results["septic_ff_pid"][col])
        ratios["paper_fig9"] = residual_ratio(paper["trapezoid_pid"], paper["septic_ff_pid"])
        print(f"  residual ratio trapezoid/septic (tip acc. RMS): CAN {ratios['can']:.0f}x, "
              f"offline {ratios['offline']:.0f}x; servo-rt paper fig9 (no transport delay, "
              f"ideal torque) {ratios['paper_fig9']:.0f}x")
    stale = sum(int(can[k].stale) for k in keys)
    skipped = sum(int(can[k].skipped) for k in keys)
    print(f"  CAN vs offline: {stale} ticks ran on a stale position (TPDO late) and "
          f"{skipped} deadlines were skipped in the 2 x 2 s; the offline loop has neither")
    for k in keys:
        g = int(results[k]["can"]["glitches_in_window"])
        if g:
            print(f"  note ({labels[k]}): {g} stale ticks / skipped deadlines fell inside the "
                  f"residual window: its CAN residual includes their disturbance")
    print(f"  alignment: recording row i = drive SYNC i{res['offset']:+d}; their torques agree "
          f"to {res['worst_torque_mismatch'] * 1e3:.3f} mN*m (per mille step "
          f"{res['quantum'] * 1e3:.3f} mN*m)")
    loop = session.final_status.get("loop") or {}
    if loop:
        print(_loop_line(loop))
    print_notes([(r.spec.label, n) for r in runs for n in r.notes], retried)
    files: dict[str, Path] = {}
    try:
        files["tip_acc_png"] = plot_tip_acc(can, offline, labels, out / "demo-tip-acc.png")
        files["moves_png"] = plot_moves(can, offline, labels, out / "demo-moves.png")
        if loop:
            files["latency_png"] = plot_latency(loop, out / "demo-latency.png")
        from servo_rt.plotting import plot_recordings

        files["recording_png"] = plot_recordings(
            [("run", res["record"])], out / "run.png",
            title=f"daemon recording {session.record.name} (servo-rt plot)")
    except Exception as exc:  # noqa: BLE001 - plots are optional (matplotlib)
        print(f"  (no plots: {exc})")
    files.update({"recording": session.record, "drive_log": session.drive_log,
                  "daemon_log": session.daemon_out, "plant_log": session.plant_out})
    data = {
        "bus": bus,
        "moves": {r.spec.key: {
            "label": r.spec.label, "request": r.spec.request(r.q0), "q0": r.q0,
            "target": r.target, "t_start": r.t_start, "t_end": r.t_end,
            "record_row": row, "can": results[r.spec.key]["can"],
            "offline": results[r.spec.key]["offline"],
            "paper_fig9": paper.get(r.spec.key, {}), "notes": r.notes}
            for r, row in zip(runs, res["rows"], strict=True)},
        "residual_ratio": ratios,
        "alignment": {"offset_syncs": res["offset"],
                      "max_torque_mismatch_Nm": res["worst_torque_mismatch"],
                      "torque_quantum_Nm": res["quantum"], "drive_syncs": res["drive_syncs"],
                      "record_ticks": res["record_ticks"]},
        "loop": loop,
        "counters": session.final_status.get("counters"),
        "bus_stats": session.final_status.get("bus"),
        "units": METRIC_UNITS,
        "files": files,
        "run_time_s": t_total,
        "attempts_cut_short": list(retried),
    }
    path = write_json(out / "demo.json", data)
    print("  wrote: " + ", ".join(str(files[k]) for k in ("tip_acc_png", "moves_png",
                                                           "latency_png", "recording_png")
                                  if k in files) + f", {path}")
    print(f"  logs: {session.drive_log} (drive, per SYNC), {session.record} (daemon, per "
          f"tick), {session.daemon_out}, {session.plant_out}")
    return path


def print_notes(notes: Sequence[tuple[str, str]], retried: Sequence[str]) -> None:
    """The report's notes: (move label, note) of each move, then the attempts cut short."""
    for label, note in notes:
        print(f"  note ({label}): {note}")
    for note in retried:
        print(f"  note: {note}; these figures are from the session that ran to the end")


def run_stage(out: Path, interface: str, channel: str, bus: str, *, rt_priority: int = 70,
              progress: Progress | None = None, attempts: int = ATTEMPTS) -> int:
    """The bus part of the demo. A session that ends in a timing FAULT (a stall of this
    machine, see servo_rt.daemon.state.timing_fault) runs again, up to ``attempts`` sessions
    in all; the report names the attempts that were cut short. Any other failure ends it."""
    progress = progress or Progress()
    return stage(out, interface,
                 lambda work: DemoSession(out, work, interface, channel, progress,
                                          rt_priority=rt_priority),
                 lambda session: session.run_moves(SESSION), analyse,
                 lambda session, runs, res, t, retried: report(out, bus, runs, res, session, t,
                                                               retried),
                 progress, attempts)


def stage(out: Path, interface: str, make: Callable[[Path], S], body: Callable[[S], R],
          analyse_fn: Callable[[S, R, Callable[[str], None]], A],
          report_fn: Callable[[S, R, A, float, list[str]], Any],
          progress: Callable[[str], None], attempts: int = ATTEMPTS) -> int:
    """A demo's bus part: the sessions (:func:`run_sessions`), the checks of what the daemon
    left, the analysis and the report; the exit status."""
    from servo_rt.bus import netns_is_private

    if interface == "udp_multicast" and not netns_is_private():
        print("servo-rt demo: error: refusing udp_multicast outside a private network "
              "namespace (it would send multicast onto the network)", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    got = run_sessions(make, body, attempts, progress)
    if isinstance(got, int):
        return got
    session, runs, retried = got
    if session.daemon_rc != 0:
        print(f"servo-rt demo: error: the daemon exited with status {session.daemon_rc}; "
              f"see {session.daemon_out}", file=sys.stderr)
        return 1
    if not session.record.exists():
        print(f"servo-rt demo: error: the daemon wrote no recording ({session.record})",
              file=sys.stderr)
        return 1
    try:
        res = analyse_fn(session, runs, progress)
    except (AlignmentError, OSError) as exc:
        print(f"servo-rt demo: error: cannot line up the drive logs and the recording: {exc}",
              file=sys.stderr)
        return 1
    report_fn(session, runs, res, time.monotonic() - t0, retried)
    return 0


def run_sessions(make: Callable[[Path], S], body: Callable[[S], R],
                 attempts: int, progress: Callable[[str], None]
                 ) -> tuple[S, R, list[str]] | int:
    """Start a session (in a fresh work folder), run ``body`` on it, stop it. A session that
    ends in a timing FAULT (a stall of this machine, see servo_rt.daemon.state.timing_fault)
    runs again, up to ``attempts`` sessions in all. Returns (the session that ran to the end,
    what ``body`` returned, the notes of the attempts cut short), or the exit status."""
    retried: list[str] = []
    for attempt in range(1, attempts + 1):
        with tempfile.TemporaryDirectory(prefix="servo-rt-demo-") as work:
            session = make(Path(work))
            try:
                session.start()
                result = body(session)
                session.stop()
            except DemoFailure as exc:
                session.close()      # the drive and daemon stopped before anything is said
                if exc.timing is None or attempt == attempts:
                    for note in retried:
                        print(f"servo-rt demo: {note}", file=sys.stderr)
                    print(f"servo-rt demo: error: {exc}", file=sys.stderr, flush=True)
                    return 1
                retried.append(f"attempt {attempt} of {attempts} ended in a timing FAULT "
                               f"({exc.timing})")
                progress(f"{retried[-1]}: this machine stalled the loop or the drive process "
                         "longer than the watchdogs allow (a real-time PC does not); the "
                         "daemon faulted as it must. Starting the session again with new "
                         "drives and daemon")
                continue
            except KeyboardInterrupt:
                session.close()
                print("servo-rt demo: interrupted; drive and daemon stopped", file=sys.stderr)
                return 130
            finally:
                session.close()
        return session, result, retried
    return 1


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m servo_rt.demo.stage",
                                 description="The bus part of servo-rt demo.")
    ap.add_argument("--out", required=True)
    ap.add_argument("--interface", required=True)
    ap.add_argument("--channel", required=True)
    ap.add_argument("--bus", default="", help="description of the bus for the output")
    ap.add_argument("--rt-priority", type=int, default=70)
    ap.add_argument("--t0-offset", type=float, default=0.0,
                    help="s already spent by the caller (for the progress clock)")
    a = ap.parse_args(argv)
    progress = Progress(time.monotonic() - a.t0_offset)
    return run_stage(Path(a.out), a.interface, a.channel, a.bus or a.interface,
                     rt_priority=a.rt_priority, progress=progress)


if __name__ == "__main__":
    sys.exit(main())
