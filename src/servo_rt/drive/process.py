"""The simulated drive as a process on a python-can bus (``servo-rt plant``)."""
from __future__ import annotations

import csv
import dataclasses
import logging
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import can

from servo_rt.drive.config import DriveConfig, NodeConfig, PlantFile
from servo_rt.drive.plant_port import PlantPort, RigidInertia
from servo_rt.drive.sim import Frame, SimulatedDrive, StepRecord
from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key

log = logging.getLogger(__name__)

LOG_FIELDS = [f.name for f in dataclasses.fields(StepRecord)]


def make_plant(cfg: DriveConfig, where: str = "plant.toml", table: str = "plant") -> PlantPort:
    """The plant of ``[plant] model = ...``: the rigid stand-in, or a model of servo_rt.plant.
    ``where`` (the file) starts every error message, ``table`` names the table (``plant``, or
    ``nodes[2].plant`` for a node of a multi-node file)."""
    params = dict(cfg.plant)
    model = params.pop("model", "rigid")
    if model == "rigid":
        allowed = ("J", "b", "r_acc", "tau_max")
        for key, value in params.items():
            if key not in allowed:
                raise unknown_key(where, f"{table}.{key}", ("model", *allowed))
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where}: {table}.{key}: expected a number, got {value!r}")
        return RigidInertia(gear_ratio=cfg.gear_motor_revs / cfg.gear_shaft_revs,
                            **{k: float(v) for k, v in params.items()})
    try:
        from servo_rt.plant import drive_port  # type: ignore[attr-defined]
    except ImportError as exc:
        raise InputError(f"{where}: plant.model: {model!r} needs servo_rt.plant ({exc})") from exc
    return drive_port(model, params, cfg, where, table)  # type: ignore[no-any-return,return-value]


class CsvStepLog:
    """Writes one CSV row per SYNC with the drive's true state (``--log FILE``)."""

    def __init__(self, stream: IO[str]) -> None:
        self._stream = stream
        self._writer = csv.writer(stream)
        self._writer.writerow(LOG_FIELDS)

    def __call__(self, rec: StepRecord) -> None:
        self._writer.writerow(dataclasses.astuple(rec))

    def flush(self) -> None:
        self._stream.flush()


def read_step_log(path: str | Path) -> list[dict[str, Any]]:
    """Read a ``--log`` file back (numbers as int/float)."""
    rows = []
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            out: dict[str, Any] = {}
            for k, v in row.items():
                try:
                    out[k] = int(v)
                except ValueError:
                    try:
                        out[k] = float(v)
                    except ValueError:
                        out[k] = v
            rows.append(out)
    return rows


def _send(bus: can.BusABC, frames: list[Frame]) -> None:
    for cob, data in frames:
        try:
            bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        except can.CanError as exc:     # a full queue must not end the drive
            log.warning("send 0x%03X failed: %s", cob, exc)


def run_drive(bus: can.BusABC, drive: SimulatedDrive, stop: threading.Event,
              ready: threading.Event | None = None) -> None:
    """Receive loop: frames to the drive, its answers to the bus, until ``stop`` is set."""
    run_drives(bus, [drive], stop, ready)


def run_drives(bus: can.BusABC, drives: list[SimulatedDrive], stop: threading.Event,
               ready: threading.Event | None = None) -> None:
    """:func:`run_drive` for the nodes of one bus: every frame goes to every node (each takes
    what is addressed to it: NMT and SYNC to all, SDO and RPDOs by COB-ID), each node's
    answers to the bus at once, in node order."""
    clock = time.monotonic
    for drive in drives:
        _send(bus, drive.boot(clock()))
    if ready is not None:
        ready.set()
    while not stop.is_set():
        now = clock()
        deadline = min(d.next_deadline(now) for d in drives)
        timeout = max(0.0, min(deadline - now, 0.05))
        try:
            msg = bus.recv(timeout)
        except can.CanError as exc:
            log.warning("receive failed: %s", exc)
            msg = None
        # Everything already queued is handled before the watchdogs look at the clock: a
        # drive process that was not scheduled for a while must not see "SYNC loss" while
        # the SYNCs wait in its own receive queue.
        while msg is not None:
            good = not msg.is_error_frame and not msg.is_remote_frame and not msg.is_extended_id
            for drive in drives:
                if good:
                    _send(bus, drive.handle(msg.arbitration_id, bytes(msg.data), clock()))
                else:
                    drive.stats.frames_dropped += 1
                # a steady stream of frames must not starve the heartbeat (SYNC loss is
                # still judged only once the queue is empty, below)
                hb = drive.heartbeat_due(clock())
                if hb:
                    _send(bus, hb)
            try:
                msg = bus.recv(0.0)
            except can.CanError:
                msg = None
        for drive in drives:
            _send(bus, drive.poll(clock()))


@dataclass
class Node:
    """One node ``serve_nodes`` runs: its ID, drive objects, plant and name ('' for the
    one-node form)."""

    node_id: int
    cfg: DriveConfig
    plant: PlantPort
    name: str = ""


def make_node_plants(pf: PlantFile, nodes: tuple[NodeConfig, ...] | None = None) -> list[Node]:
    """The nodes of a plant file (or those given, e.g. ``pf.on_bus(1)``) with their plants;
    the shared [plant] of a [[nodes]] file is checked first, on its own."""
    if pf.defaults is not None:
        make_plant(pf.defaults, pf.where)
    return [Node(n.node_id, n.drive, make_plant(n.drive, pf.where, n.plant_table), n.name)
            for n in (pf.nodes if nodes is None else nodes)]


def node_log_path(log_path: str, name: str) -> str:
    """A node's step log in a multi-node run: ``plant.csv`` -> ``plant.<name>.csv``."""
    p = Path(log_path)
    return str(p.with_name(f"{p.stem}.{name}{p.suffix}"))


def serve(bus: can.BusABC, node_id: int, cfg: DriveConfig, log_path: str | None,
          plant: PlantPort | None = None, cycle: str = "auto", rt_priority: int = 0) -> int:
    """Run the drive on ``bus`` until SIGTERM/SIGINT; ``plant``: made from ``cfg`` if None.
    ``cycle``: "c" (the cyclic path in a C thread, servo_rt.drive.ccycle; the bus must have a
    socket: SocketCAN or udp_multicast), "python" (everything in this thread,
    SimulatedDrive), "auto" (C where possible)."""
    return serve_nodes(bus, [Node(node_id, cfg, plant or make_plant(cfg))], log_path, cycle,
                       rt_priority)


def serve_nodes(bus: can.BusABC, nodes: list[Node], log_path: str | None, cycle: str = "auto",
                rt_priority: int = 0) -> int:
    """:func:`serve` for several nodes on one bus (one process per bus). With the C cycle one
    C thread reads the bus for all of them (a DriveCycleGroup); one node alone runs exactly
    as :func:`serve` always did. ``log_path`` with several nodes: one file per node
    (:func:`node_log_path`)."""
    import sys

    if not nodes:
        raise InputError("no node to serve")
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    use_c, why = True, ""
    for n in nodes:
        use_c, why = choose_cycle(cycle, bus, n.plant)
        if not use_c:
            break
    if cycle == "c" and not use_c:
        raise InputError(f"--cycle c: {why}")
    label = ", ".join(f"{n.name or 'drive'} {n.node_id}" for n in nodes)
    files: list[IO[str]] = []
    logs: list[CsvStepLog | None] = []
    try:
        for n in nodes:
            if log_path:
                path = log_path if len(nodes) == 1 else node_log_path(log_path, n.name or
                                                                     str(n.node_id))
                stream = open(path, "w", newline="")  # noqa: SIM115 (closed below)
                files.append(stream)
                logs.append(CsvStepLog(stream))
            else:
                logs.append(None)
        if use_c:
            from servo_rt.bus.sockets import bus_socket
            from servo_rt.drive.ccycle import (
                CSimulatedDrive,
                DriveCycle,
                DriveCycleGroup,
                make_cycle,
                run_drives_c,
            )

            sock = bus_socket(bus)
            cycles: list[DriveCycle] = []
            group: DriveCycleGroup | None = None
            try:
                cycles = [make_cycle(sock, n.node_id, n.plant) for n in nodes]
                group = DriveCycleGroup(cycles) if len(nodes) > 1 else None
                drives: list[SimulatedDrive] = [
                    CSimulatedDrive(n.node_id, n.cfg, n.plant, on_step=lg, cycle=c)
                    for n, lg, c in zip(nodes, logs, cycles)]
                log.info("%s: cyclic path in C%s", label,
                         " (one thread for all nodes)" if group else "")
                run_drives_c(drives, stop, priority=rt_priority,  # type: ignore[arg-type]
                             warn=lambda w: print(f"servo-rt plant: warning: {w}",
                                                  file=sys.stderr), group=group)
            finally:
                if group is not None:
                    group.stop()
                for c in cycles:
                    c.close()
        else:
            if cycle == "auto":
                log.info("%s: cyclic path in Python (%s)", label, why)
            if rt_priority:
                import os

                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
                except (PermissionError, OSError, ValueError) as exc:
                    print(f"servo-rt plant: warning: SCHED_FIFO {rt_priority} not set: {exc}",
                          file=sys.stderr)
            drives = [SimulatedDrive(n.node_id, n.cfg, n.plant, on_step=lg)
                      for n, lg in zip(nodes, logs)]
            run_drives(bus, drives, stop)
    finally:
        for fh in files:
            fh.close()
        bus.shutdown()
    for n, d in zip(nodes, drives):
        log.info("%s %d stopped: %s", n.name or "drive", n.node_id, d.stats)
    return 0


def choose_cycle(cycle: str, bus: object, plant: PlantPort) -> tuple[bool, str]:
    """(use the C cycle, why not)."""
    if cycle == "python":
        return False, "--cycle python"
    if cycle not in ("c", "auto"):
        raise InputError(f"--cycle: {cycle!r} (c, python or auto)")
    from servo_rt.bus.sockets import bus_socket
    from servo_rt.drive.ccycle import c_plant_args

    sock = bus_socket(bus)
    if sock.fd is None:
        return False, sock.why_not
    if c_plant_args(plant) is None:
        return False, f"the plant {type(plant).__name__} has no C model"
    return True, ""
