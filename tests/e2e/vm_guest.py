"""Guest side of tests/e2e/test_vcan_vm.py: runs INSIDE the virtme-ng VM over SocketCAN.

One plant process (``servo-rt plant --interface socketcan --channel vcan0 --log ...``) serves
two masters in turn:

1. ours: the shared CST scenario (:func:`servo_rt.drive.scenario.run_cst_move`): boot by NMT,
   configure by SDO, Operation enabled, rest-to-rest CST move with SYNC, shutdown;
2. not ours: the python ``canopen`` library with the shipped EDS resets the node by NMT,
   reads identity 0x1018 and the statusword by SDO, sets the mode of operation, starts the
   node and sees its heartbeat.

Writes ``OUT/result.json`` (``scenario``, ``interop``, ``plant_exit``, ``errors``; guest
``time.time()`` stamps that split the candump log by phase), ``OUT/drive.csv`` (the drive's
true state) and ``OUT/plant.stderr``. Exit status 0 if both phases ran without an exception.
Not a test module (it needs vcan0).
"""
from __future__ import annotations

import json
import sys
import threading
import time
import traceback
from importlib.resources import files
from pathlib import Path
from typing import Any

import canopen

import servo_rt
from servo_rt.bus import BusConfig
from servo_rt.drive.scenario import (
    PlantProcess,
    build_parser,
    move_from_args,
    plant_argv,
    run_cst_move,
)

EDS = str(files("servo_rt.data") / "servo_rt_drive.eds")


def canopen_interop(channel: str, node_id: int, sdo_timeout: float, timeout: float,
                    heartbeat_ms: int) -> dict[str, Any]:
    """Only the canopen library's API (and our EDS file) from here on."""
    res: dict[str, Any] = {"wall_start": time.time()}
    net = canopen.Network()
    net.connect(interface="socketcan", channel=channel)
    try:
        node = net.add_node(node_id, EDS)
        node.sdo.RESPONSE_TIMEOUT = sdo_timeout
        states: list[int] = []
        booted = threading.Event()

        def on_state(state: int) -> None:
            states.append(state)
            if state == 0:
                booted.set()

        node.nmt.add_heartbeat_callback(on_state)
        node.nmt.state = "RESET"
        res["bootup"] = booted.wait(timeout)
        res["identity"] = [int(node.sdo[0x1018][i].raw) for i in (1, 2, 3, 4)]
        res["device_name"] = node.sdo["Manufacturer device name"].raw
        res["statusword"] = int(node.sdo["Statusword"].raw)
        node.sdo["Modes of operation"].raw = 8
        res["mode_display"] = int(node.sdo["Modes of operation display"].raw)
        node.sdo["Producer heartbeat time"].raw = heartbeat_ms
        node.nmt.state = "OPERATIONAL"
        deadline = time.monotonic() + timeout
        seen = None
        while time.monotonic() < deadline:
            seen = node.nmt.wait_for_heartbeat(timeout=max(0.1, deadline - time.monotonic()))
            if seen == "OPERATIONAL":
                break
        res["heartbeat_state"] = seen
        res["statusword_operational"] = int(node.sdo["Statusword"].raw)
        res["heartbeat_states"] = sorted(set(states))
    finally:
        net.disconnect()
    res["wall_end"] = time.time()
    return res


def main() -> int:
    ap = build_parser("socketcan", "vcan0", prog="vm_guest.py")
    ap.add_argument("--interop-timeout", type=float, default=30.0, help="s per NMT wait")
    args = ap.parse_args()
    move = move_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {"errors": [], "wall_start": time.time(),
                              "servo_rt": servo_rt.__file__, "canopen": canopen.__version__}
    plant = PlantProcess(plant_argv(args.interface, args.channel, out / "drive.csv",
                                    move.node_id), out / "plant.stderr", grace=args.plant_grace)
    try:
        with plant:
            try:
                result["scenario"] = run_cst_move(BusConfig(args.interface, args.channel), move)
            except Exception:  # noqa: BLE001 -- reported to the host test
                result["errors"].append("scenario: " + traceback.format_exc())
            try:
                result["interop"] = canopen_interop(
                    args.channel, move.node_id, args.sdo_timeout or 0.3, args.interop_timeout,
                    move.heartbeat_ms)
            except Exception:  # noqa: BLE001
                result["errors"].append("interop: " + traceback.format_exc())
    finally:
        result["plant_exit"] = plant.returncode
        result["wall_end"] = time.time()
        (out / "result.json").write_text(json.dumps(result, indent=1, default=str))
    return 1 if result["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
