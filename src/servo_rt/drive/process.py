"""The simulated drive as a process on a python-can bus (``servo-rt plant``)."""
from __future__ import annotations

import csv
import dataclasses
import logging
import signal
import threading
import time
from pathlib import Path
from typing import IO, Any

import can

from servo_rt.drive.config import DriveConfig
from servo_rt.drive.plant_port import PlantPort, RigidInertia
from servo_rt.drive.sim import Frame, SimulatedDrive, StepRecord
from servo_rt.errors import InputError
from servo_rt.inputs import unknown_key

log = logging.getLogger(__name__)

LOG_FIELDS = [f.name for f in dataclasses.fields(StepRecord)]


def make_plant(cfg: DriveConfig, where: str = "plant.toml") -> PlantPort:
    """The plant of ``[plant] model = ...``: the rigid stand-in, or a model of servo_rt.plant.
    ``where`` (the file) starts every error message."""
    params = dict(cfg.plant)
    model = params.pop("model", "rigid")
    if model == "rigid":
        allowed = ("J", "b", "r_acc", "tau_max")
        for key, value in params.items():
            if key not in allowed:
                raise unknown_key(where, f"plant.{key}", ("model", *allowed))
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where}: plant.{key}: expected a number, got {value!r}")
        return RigidInertia(gear_ratio=cfg.gear_motor_revs / cfg.gear_shaft_revs,
                            **{k: float(v) for k, v in params.items()})
    try:
        from servo_rt.plant import drive_port  # type: ignore[attr-defined]
    except ImportError as exc:
        raise InputError(f"{where}: plant.model: {model!r} needs servo_rt.plant ({exc})") from exc
    return drive_port(model, params, cfg, where)  # type: ignore[no-any-return,return-value]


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
    clock = time.monotonic
    _send(bus, drive.boot(clock()))
    if ready is not None:
        ready.set()
    while not stop.is_set():
        now = clock()
        timeout = max(0.0, min(drive.next_deadline(now) - now, 0.05))
        try:
            msg = bus.recv(timeout)
        except can.CanError as exc:
            log.warning("receive failed: %s", exc)
            msg = None
        # Everything already queued is handled before the watchdogs look at the clock: a
        # drive process that was not scheduled for a while must not see "SYNC loss" while
        # the SYNCs wait in its own receive queue.
        while msg is not None:
            if not msg.is_error_frame and not msg.is_remote_frame and not msg.is_extended_id:
                _send(bus, drive.handle(msg.arbitration_id, bytes(msg.data), clock()))
            else:
                drive.stats.frames_dropped += 1
            # a steady stream of frames must not starve the heartbeat (SYNC loss is still
            # judged only once the queue is empty, below)
            hb = drive.heartbeat_due(clock())
            if hb:
                _send(bus, hb)
            try:
                msg = bus.recv(0.0)
            except can.CanError:
                msg = None
        _send(bus, drive.poll(clock()))


def serve(bus: can.BusABC, node_id: int, cfg: DriveConfig, log_path: str | None,
          plant: PlantPort | None = None, cycle: str = "auto", rt_priority: int = 0) -> int:
    """Run the drive on ``bus`` until SIGTERM/SIGINT; ``plant``: made from ``cfg`` if None.
    ``cycle``: "c" (the cyclic path in a C thread, servo_rt.drive.ccycle; the bus must have a
    socket: SocketCAN or udp_multicast), "python" (everything in this thread,
    SimulatedDrive), "auto" (C where possible)."""
    import sys

    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    plant = plant or make_plant(cfg)
    use_c, why = choose_cycle(cycle, bus, plant)
    if cycle == "c" and not use_c:
        raise InputError(f"--cycle c: {why}")
    fh = open(log_path, "w", newline="") if log_path else None  # noqa: SIM115 (closed below)
    step_log = CsvStepLog(fh) if fh else None
    try:
        if use_c:
            from servo_rt.bus.sockets import bus_socket
            from servo_rt.drive.ccycle import CSimulatedDrive, make_cycle, run_drive_c

            dc = make_cycle(bus_socket(bus), node_id, plant)
            drive: SimulatedDrive = CSimulatedDrive(node_id, cfg, plant, on_step=step_log,
                                                    cycle=dc)
            log.info("drive %d: cyclic path in C", node_id)
            try:
                run_drive_c(drive, stop, priority=rt_priority,  # type: ignore[arg-type]
                            warn=lambda w: print(f"servo-rt plant: warning: {w}",
                                                 file=sys.stderr))
            finally:
                dc.close()
        else:
            if cycle == "auto":
                log.info("drive %d: cyclic path in Python (%s)", node_id, why)
            if rt_priority:
                import os

                try:
                    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(rt_priority))
                except (PermissionError, OSError, ValueError) as exc:
                    print(f"servo-rt plant: warning: SCHED_FIFO {rt_priority} not set: {exc}",
                          file=sys.stderr)
            drive = SimulatedDrive(node_id, cfg, plant, on_step=step_log)
            run_drive(bus, drive, stop)
    finally:
        if fh:
            fh.close()
        bus.shutdown()
    log.info("drive %d stopped: %s", node_id, drive.stats)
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
