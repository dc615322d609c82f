"""End-to-end scenario: our master against the simulated drive process (``servo-rt plant``).

Shared by the end-to-end tests over ``udp_multicast`` in a private network namespace
(``tests/canopen/netns_e2e.py``) and over real SocketCAN ``vcan0`` in the virtme-ng VM
(``tests/e2e/vm_guest.py``). The master

1. boots the drive: NMT reset node, resent every second until the plant process is up and
   answers with its boot-up message, then one more reset and boot-up;
2. configures it by SDO: heartbeat, watchdogs, mode of operation (CST), PDO mapping, 0x1006;
3. starts it by NMT and walks CiA 402 to Operation enabled through the RPDO controlword;
4. runs a rest-to-rest CST move: +torque for ``half_cycles`` SYNCs, -torque for as many, then
   zero torque for ``settle_cycles``; then shutdown (Ready to switch on).

The drive steps its physics exactly one period (0x1006) per SYNC, so the move's end state is
independent of scheduling: :meth:`CstMove.target_motor_q` is the analytic reference. Slow
machines (the VM runs code ~30x slower) use a long period and scaled timeouts, nothing else.

Library::

    move = CstMove(period=0.02, half_cycles=25, heartbeat_ms=200, heartbeat_timeout=3.0,
                   sync_timeout_us=1_000_000, sdo_timeout=5.0, plant_start_timeout=180)
    with PlantProcess(plant_argv("socketcan", "vcan0", out / "drive.csv"), out / "plant.stderr"):
        summary = run_cst_move(BusConfig("socketcan", "vcan0"), move)

CLI (``udp_multicast`` only inside a private namespace: :func:`servo_rt.bus.open_bus` refuses
it elsewhere)::

    python -m servo_rt.drive.scenario --interface socketcan --channel vcan0 --out DIR \\
        [--period 0.02] [--half-cycles 25] [--torque-permille 200] ...

writes ``DIR/summary.json``, ``DIR/drive.csv`` (the drive's ``--log``) and ``DIR/plant.stderr``.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import IO, Any, Self

from servo_rt.bus import BusConfig, open_bus
from servo_rt.canopen.master import Master
from servo_rt.cia402.drive_control import AxisSetup, Cia402Axis, CyclicStateWalker
from servo_rt.cia402.statemachine import State, state_from_statusword

CW_ENABLE_OPERATION = 0x000F
CW_SHUTDOWN = 0x0006


@dataclass(frozen=True)
class CstMove:
    """The move and the timing of one scenario run (defaults: the 2 kHz namespace run)."""

    torque_permille: int = 200        # per mille of rated torque (0x6076), +/- over the move
    half_cycles: int = 400            # SYNCs of +torque, then as many of -torque
    settle_cycles: int = 40           # SYNCs of zero torque after the move
    period: float = 0.0005            # s, SYNC period = 0x1006 = the drive's physics step
    heartbeat_ms: int = 50            # drive's producer heartbeat 0x1017
    heartbeat_timeout: float = 0.3    # s, master's heartbeat consumer
    rpdo_timeout_syncs: int = 20      # drive 0x2011
    sync_timeout_us: int = 50_000     # drive 0x2010 (wall time: scale it on slow machines)
    sdo_timeout: float | None = None  # s, canopen SDO response timeout; None: library default
    startup_delay: float = 0.5        # s before the first NMT reset
    plant_start_timeout: float = 6.0  # s for the first boot-up (reset resent every second)
    bootup_timeout: float = 6.0       # s for the boot-up after the second reset
    shutdown_cycles: int = 10         # SYNCs with controlword shutdown at the end
    node_id: int = 1

    def target_motor_q(self, inertia: float, rated_torque: float = 1.0) -> float:
        """Rest-to-rest end position (rad, motor side) of a rigid inertia (kg*m^2) under
        +tau for T = half_cycles * period, then -tau for T: tau / J * T^2 (exact for the
        drive's zero-order hold)."""
        tau = self.torque_permille / 1000 * rated_torque
        t = self.half_cycles * self.period
        return tau / inertia * t * t

    def peak_motor_v(self, inertia: float, rated_torque: float = 1.0) -> float:
        """Velocity (rad/s, motor side) at the torque reversal: tau / J * T."""
        return self.torque_permille / 1000 * rated_torque / inertia * self.half_cycles * self.period


def plant_argv(interface: str, channel: str, log: str | Path, node_id: int = 1,
               config: str | Path | None = None) -> list[str]:
    """``servo-rt plant ...`` with the console script beside this Python (a venv), else
    ``python -m servo_rt.cli.main plant ...`` (the same code); ``config`` None: the bare
    drive (data/drive-bare.toml: 16384 counts, 1:100, a rigid inertia), which this
    scenario's figures assume (``servo-rt plant`` alone runs the daemon example's drive)."""
    from servo_rt.drive.config import bare_drive_config_path

    script = Path(sys.executable).parent / "servo-rt"
    head = [str(script)] if script.is_file() else [sys.executable, "-m", "servo_rt.cli.main"]
    argv = [*head, "plant", "--interface", interface, "--channel", channel,
            "--node-id", str(node_id), "--log", str(log)]
    argv += ["--config", str(config if config is not None else bare_drive_config_path())]
    return argv


class PlantProcess:
    """The drive process for a ``with`` block: started on entry, SIGTERMed on exit (SIGKILL
    after ``grace`` s); :attr:`returncode` afterwards."""

    def __init__(self, argv: Sequence[str], stderr_path: str | Path, grace: float = 10.0) -> None:
        self.argv = list(argv)
        self.stderr_path = Path(stderr_path)
        self.grace = grace
        self.proc: subprocess.Popen[bytes] | None = None
        self.returncode: int | None = None
        self._err: IO[bytes] | None = None

    def __enter__(self) -> Self:
        self._err = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.DEVNULL, stderr=self._err)
        return self

    def stop(self) -> int | None:
        if self.proc is None:
            return self.returncode
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(self.grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.returncode = self.proc.returncode
        self.proc = None
        if self._err is not None:
            self._err.close()
            self._err = None
        return self.returncode

    def __exit__(self, *exc: object) -> None:
        self.stop()


def boot_drive(m: Master, move: CstMove) -> None:
    """NMT reset until the drive process answers (it may still be starting), then reset it
    once more and wait for that boot-up."""
    time.sleep(move.startup_delay)
    m.reset_and_wait_bootup(timeout=move.plant_start_timeout,
                            retries=max(1, math.ceil(move.plant_start_timeout)))
    m.reset_and_wait_bootup(timeout=move.bootup_timeout,
                            retries=max(1, math.ceil(move.bootup_timeout)))


def run_cst_move(bus_config: BusConfig, move: CstMove) -> dict[str, Any]:
    """Master side of the scenario on its own bus; returns a JSON-able summary."""
    summary: dict[str, Any] = {"move": asdict(move), "wall_start": time.time()}
    bus = open_bus(bus_config)
    try:
        m = Master(bus, move.node_id, heartbeat_timeout=move.heartbeat_timeout).open()
        if move.sdo_timeout is not None:
            m.node.sdo.RESPONSE_TIMEOUT = move.sdo_timeout
        boot_drive(m, move)
        summary["bootups"] = m.heartbeat.nodes[move.node_id].bootups
        axis = Cia402Axis(m, AxisSetup(period=move.period, heartbeat_ms=move.heartbeat_ms,
                                       rpdo_timeout_syncs=move.rpdo_timeout_syncs,
                                       sync_timeout_us=move.sync_timeout_us,
                                       bitrate=bus_config.bitrate or 1_000_000))
        scaling = axis.configure()
        axis.start()
        time.sleep(max(0.05, 2 * move.period))
        cx = m.start_cyclic()
        walker = CyclicStateWalker(State.OPERATION_ENABLED)
        period, n = move.period, move.half_cycles
        phase, k_move, enabled_at = "enable", 0, None
        syncs = rpdos = cycles = 0
        t_next = time.monotonic()
        while phase != "done" and cycles < 20 * n + 200:
            t_next += period
            cx.send_sync()
            syncs += 1
            cx.wait(t_next - 0.0001)
            sw = cx.feedback.statusword
            st = state_from_statusword(sw)
            if phase == "enable":
                cw, tq = walker.controlword(sw), 0
                if st == State.OPERATION_ENABLED:
                    phase, enabled_at = "move", cycles
            elif phase == "move":
                cw = CW_ENABLE_OPERATION
                tq = move.torque_permille if k_move < n else -move.torque_permille
                k_move += 1
                if k_move >= 2 * n:
                    phase, k_move = "settle", 0
            else:                                   # settle with zero torque
                cw, tq = CW_ENABLE_OPERATION, 0
                k_move += 1
                if k_move >= move.settle_cycles:
                    phase = "done"
            if st == State.FAULT:
                summary["fault_seen"] = True
                summary.setdefault("fault_cycle", cycles)
            cx.send_rpdo(1, cw, tq)
            rpdos += 1
            cycles += 1
            delay = t_next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                t_next = time.monotonic()          # overrun: restart the schedule
        cx.send_sync()
        syncs += 1
        cx.wait(time.monotonic() + max(0.01, period))
        cx.send_rpdo(1, CW_SHUTDOWN, 0)             # shutdown -> ready to switch on
        rpdos += 1
        for _ in range(move.shutdown_cycles):
            cx.send_sync()
            syncs += 1
            cx.wait(time.monotonic() + max(0.005, period / 2))
            cx.send_rpdo(1, CW_SHUTDOWN, 0)
            rpdos += 1
            time.sleep(period)
        m.stop_cyclic()
        summary.update(
            phase=phase, cycles=cycles, enabled_at=enabled_at, syncs_sent=syncs,
            rpdos_sent=rpdos, final_state=str(axis.state()), stats=vars(cx.stats),
            position_counts=int(m.read(0x6064)), scaling=vars(scaling),
            counts_per_rev=scaling.counts_per_rev, rated_torque=scaling.rated_torque,
            heartbeat_lost=m.check_heartbeat(),
            emcy=[hex(e.emcy.error_code) for e in m.emcy.history],
            bus_load=m.bus_load.load if m.bus_load else None, dropped=m.dropped,
        )
        m.close()
    finally:
        bus.shutdown()
    summary["wall_end"] = time.time()
    return summary


def run_scenario(bus_config: BusConfig, out: str | Path, move: CstMove,
                 plant: Sequence[str] | None = None, plant_grace: float = 10.0) -> dict[str, Any]:
    """Start the plant process (``plant``: its argv, default :func:`plant_argv` for the bus
    with ``--log OUT/drive.csv``), run :func:`run_cst_move`, stop the plant, write
    ``OUT/summary.json`` (also when the master failed: ``error`` names why) and return it."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if plant is None:
        plant = plant_argv(str(bus_config.interface), str(bus_config.channel),
                           out / "drive.csv", move.node_id)
    summary: dict[str, Any] = {}
    pp = PlantProcess(plant, out / "plant.stderr", grace=plant_grace)
    try:
        with pp:
            summary = run_cst_move(bus_config, move)
    except Exception as exc:  # reported in the summary, re-raised below
        summary["error"] = f"{type(exc).__name__}: {exc}"
        raise
    finally:
        summary["plant_exit"] = pp.returncode
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary


def build_parser(interface: str | None = None, channel: str | None = None,
                 prog: str = "python -m servo_rt.drive.scenario") -> argparse.ArgumentParser:
    """The scenario's options; ``interface``/``channel`` given: defaults, else required."""
    d = CstMove()
    ap = argparse.ArgumentParser(prog=prog,
                                 description="CST end-to-end scenario against `servo-rt plant`.")
    ap.add_argument("--interface", required=interface is None, default=interface,
                    help="python-can interface")
    ap.add_argument("--channel", required=channel is None, default=channel,
                    help="python-can channel")
    ap.add_argument("--out", required=True, help="folder for summary.json, drive.csv")
    ap.add_argument("--torque-permille", type=int, default=d.torque_permille)
    ap.add_argument("--half-cycles", type=int, default=d.half_cycles)
    ap.add_argument("--settle-cycles", type=int, default=d.settle_cycles)
    ap.add_argument("--period", type=float, default=d.period, help="SYNC period, s")
    ap.add_argument("--heartbeat-ms", type=int, default=d.heartbeat_ms)
    ap.add_argument("--heartbeat-timeout", type=float, default=d.heartbeat_timeout, help="s")
    ap.add_argument("--rpdo-timeout-syncs", type=int, default=d.rpdo_timeout_syncs)
    ap.add_argument("--sync-timeout-us", type=int, default=d.sync_timeout_us)
    ap.add_argument("--sdo-timeout", type=float, default=d.sdo_timeout, help="s")
    ap.add_argument("--plant-start-timeout", type=float, default=d.plant_start_timeout, help="s")
    ap.add_argument("--bootup-timeout", type=float, default=d.bootup_timeout, help="s")
    ap.add_argument("--plant-grace", type=float, default=10.0, help="s after SIGTERM")
    return ap


def move_from_args(args: argparse.Namespace) -> CstMove:
    return CstMove(torque_permille=args.torque_permille, half_cycles=args.half_cycles,
                   settle_cycles=args.settle_cycles, period=args.period,
                   heartbeat_ms=args.heartbeat_ms, heartbeat_timeout=args.heartbeat_timeout,
                   rpdo_timeout_syncs=args.rpdo_timeout_syncs,
                   sync_timeout_us=args.sync_timeout_us, sdo_timeout=args.sdo_timeout,
                   plant_start_timeout=args.plant_start_timeout,
                   bootup_timeout=args.bootup_timeout)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run_scenario(BusConfig(args.interface, args.channel), args.out, move_from_args(args),
                 plant_grace=args.plant_grace)
    return 0


if __name__ == "__main__":
    sys.exit(main())
